"""The mission clock: mission seconds that run ``speedup`` times faster than the wall.

Every timeout and schedule in the bridge is in mission seconds, so a flight
(and a test) at speed-up K takes 1/K of the wall time. The clock is injected:
tests may pass their own clock with the same three methods.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable

__all__ = ["MissionClock", "STEP_WAIT_FLOOR_WALL_S", "arrival_stamps", "precise_loop", "step_wait_s"]

# A bridge step's wait (a COMMAND_ACK, the first HEARTBEAT, telemetry after SET_MESSAGE_INTERVAL, a mode in
# HEARTBEAT ...) lasts at least this many wall seconds: its limit is in mission seconds, and at --speedup 20 an
# ACK wait of 3 mission s is 0.15 wall s, shorter than a loaded machine's scheduling stall. Below ×1.5 no step's
# limit is under the floor, so real-time flights wait as before; in virtual time no wall time passes and the
# mission-second limit stays as it is (VirtualMissionClock's floor is 0).
STEP_WAIT_FLOOR_WALL_S = 2.0


def step_wait_s(clock, mission_s: float, floor_wall_s: float | None = None) -> float:
    """A step's wait limit in mission seconds: ``mission_s``, raised to the clock's wall floor.

    The floor is the clock's ``step_floor_wall_s`` wall seconds (:data:`STEP_WAIT_FLOOR_WALL_S` on a wall clock,
    0 on a virtual one; an injected clock without the attribute has none), i.e. ``floor × speedup`` mission
    seconds; ``floor_wall_s`` replaces a non-zero clock floor (a per-item protocol timer's smaller one).
    """
    floor = getattr(clock, "step_floor_wall_s", 0.0)
    if floor and floor_wall_s is not None:  # a clock without a floor (virtual time) keeps it off
        floor = floor_wall_s
    if not floor or not math.isfinite(mission_s):
        return mission_s
    return max(mission_s, floor * getattr(clock, "speedup", 1.0))


class MissionClock:
    """now() = speedup × (timer − epoch); also maps mission time to Unix time for logs.

    ``timer`` is ``time.perf_counter`` (``kind`` "wall"); a virtual-time flight passes its loop's
    ``time`` (:class:`~mecflight.bridge.virtual.VirtualMissionClock`, ``kind`` "virtual").
    """

    kind = "wall"
    step_floor_wall_s = STEP_WAIT_FLOOR_WALL_S  # see step_wait_s

    def __init__(self, speedup: float = 1.0, timer: Callable[[], float] = time.perf_counter) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.speedup = float(speedup)
        self._timer = timer
        self._epoch = timer()
        self._unix_epoch = time.time()
        self._unix_epoch_us = int(self._unix_epoch * 1e6)
        self._stamped_s, self._stamp_us = math.nan, 0  # unix_us's last answer

    def now(self) -> float:
        """Mission seconds since the clock was made."""
        return (self._timer() - self._epoch) * self.speedup

    def wall_s(self, mission_s: float) -> float:
        """A mission duration in wall seconds."""
        return mission_s / self.speedup

    def wall_now(self) -> float:
        """Timer seconds (perf_counter on the wall clock; loop time, i.e. mission time, when virtual) for jitter."""
        return self._timer()

    def unix_us(self, mission_s: float | None = None) -> int:
        """Unix microseconds for a mission time: logs replay in mission time."""
        t = self.now() if mission_s is None else mission_s
        if t == self._stamped_s:  # a fleet's links stamp each instant's datagrams alike (a virtual batch: all of them)
            return self._stamp_us
        us = self._stamp_us = self._unix_epoch_us + int(round(t * 1e6))  # epoch + mission µs: same mission stamps, any epoch
        self._stamped_s = t
        return us

    def stamps(self) -> tuple[float, float, int]:
        """``(now(), wall_now(), unix_us(now()))`` from one timer reading: a datagram's arrival, in one call."""
        w = self._timer()
        t = (w - self._epoch) * self.speedup
        if t == self._stamped_s:
            return t, w, self._stamp_us
        us = self._stamp_us = self._unix_epoch_us + int(round(t * 1e6))
        self._stamped_s = t
        return t, w, us

    async def sleep_until(self, mission_s: float) -> None:
        delay = (mission_s - self.now()) / self.speedup
        if delay > 0:
            await asyncio.sleep(delay)

    async def sleep(self, mission_s: float) -> None:
        if mission_s > 0:
            await asyncio.sleep(mission_s / self.speedup)


def arrival_stamps(clock) -> Callable[[], tuple[float, float, int]]:
    """``() -> (now(), wall_now(), unix_us(now()))`` of ``clock``: :meth:`MissionClock.stamps` when the clock's
    three readings are MissionClock's own, else the three calls (an injected clock, or one that shifts ``now``)."""
    kind = type(clock)
    if isinstance(clock, MissionClock) and (kind.now, kind.wall_now, kind.unix_us) == (
            MissionClock.now, MissionClock.wall_now, MissionClock.unix_us):
        return clock.stamps

    def stamps() -> tuple[float, float, int]:
        t = clock.now()
        return t, clock.wall_now(), clock.unix_us(t)

    return stamps


def precise_loop() -> asyncio.AbstractEventLoop:
    """An event loop whose timers wake on time to the microsecond.

    asyncio's default loop on Linux waits in ``epoll_wait``, which takes whole
    milliseconds: ``selectors`` rounds every timeout *up*, so each timed wake-up
    is 0-1 ms late (p50 inter-send jitter ≈ 0.5 ms). ``select()`` takes a
    microsecond timeout, which cuts the p50 to ≈ 0.05 ms; a bridge holds a few
    sockets per vehicle, far below select's descriptor limit.
    """
    import selectors

    return asyncio.SelectorEventLoop(selectors.SelectSelector())
