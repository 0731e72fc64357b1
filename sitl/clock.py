"""Sim clocks: wall time scaled by a speed-up, or advanced by hand in tests.

A clock has ``now() -> float`` (sim seconds since ``start()``), ``async
sleep(sim_s)`` and ``min_tick_s`` (the shortest sim interval worth waking
up for). The fleet never reads the wall clock itself.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import math
import time
from collections.abc import Callable

__all__ = ["ScaledClock", "ManualClock", "LoopClock"]


class ScaledClock:
    """Sim time = ``speedup`` × wall time (monotonic) since :meth:`start`."""

    def __init__(self, speedup: float = 1.0, min_wall_tick_s: float = 0.001) -> None:
        if not (isinstance(speedup, (int, float)) and math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup must be a positive number (got {speedup!r})")
        self.speedup = float(speedup)
        self.min_tick_s = min_wall_tick_s * self.speedup
        self._t0: float | None = None

    def start(self) -> None:
        if self._t0 is None:
            self._t0 = time.monotonic()

    def now(self) -> float:
        if self._t0 is None:
            return 0.0
        return (time.monotonic() - self._t0) * self.speedup

    async def sleep(self, sim_s: float) -> None:
        await asyncio.sleep(max(sim_s, 0.0) / self.speedup)


class LoopClock:
    """Sim time = the running event loop's ``time()`` since :meth:`start`, one sim second per loop second.

    On asyncio's own loop that is real time (speed-up 1); on a virtual-time loop (one whose ``time()``
    jumps to the next timer when nothing can run, as ``mecflight fly --speedup max`` uses) the fleet
    runs in lockstep with everything else on that loop, as fast as the CPU allows.
    """

    speedup = 1.0
    min_tick_s = 0.0

    def __init__(self) -> None:
        self._time: Callable[[], float] | None = None
        self._t0 = 0.0

    def start(self) -> None:
        if self._time is None:
            self._time = asyncio.get_running_loop().time
            self._t0 = self._time()

    def now(self) -> float:
        return 0.0 if self._time is None else self._time() - self._t0

    async def sleep(self, sim_s: float) -> None:
        await asyncio.sleep(max(sim_s, 0.0))


class ManualClock:
    """A clock that only moves when told: ``await clock.advance(dt_s)``."""

    min_tick_s = 0.0

    def __init__(self, t_s: float = 0.0) -> None:
        self._t = float(t_s)
        self._waiters: list[tuple[float, int, asyncio.Future]] = []
        self._seq = itertools.count()

    def start(self) -> None:
        pass

    def now(self) -> float:
        return self._t

    async def sleep(self, sim_s: float) -> None:
        if sim_s <= 0.0:
            await asyncio.sleep(0)
            return
        fut = asyncio.get_running_loop().create_future()
        heapq.heappush(self._waiters, (self._t + sim_s, next(self._seq), fut))
        await fut

    def _wake(self) -> None:
        while self._waiters and self._waiters[0][0] <= self._t + 1e-12:
            _t, _n, fut = heapq.heappop(self._waiters)
            if not fut.done():
                fut.set_result(None)

    async def advance(self, dt_s: float, step_s: float = 0.02) -> None:
        """Move time forward by ``dt_s`` in steps of ``step_s``, letting sleepers run."""
        end = self._t + dt_s
        while self._t < end - 1e-12:
            self._t = min(self._t + step_s, end)
            self._wake()
            for _ in range(3):
                await asyncio.sleep(0)
