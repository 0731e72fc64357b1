"""Metronome: a fleet's setpoint streams stepped from one timer per sample send what one task per stream sends."""

from __future__ import annotations

import asyncio

import pytest

from mecflight.bridge.stream import Metronome
from mecflight.bridge.virtual import VirtualMissionClock, VirtualTimeLoop


class _Stream:
    """A stream of ``n`` samples every ``period_s`` from ``t0``; ``stop_at`` ends it at that sample's check."""

    def __init__(self, name: str, clock, t0: float, n: int, period_s: float = 0.05, stop_at: int | None = None,
                 fail_at: int | None = None) -> None:
        self.name, self.clock, self.t0, self.n, self.period_s = name, clock, t0, n, period_s
        self.stop_at, self.fail_at, self.k = stop_at, fail_at, 0

    def more(self) -> bool:
        return self.k < self.n

    def tail(self) -> bool:  # the real stream leaves its last sample to the vehicle's task; this one never does
        return False

    def due_s(self) -> float:
        return self.t0 + self.k * self.period_s

    def check(self) -> bool:
        if self.k == self.fail_at:
            raise RuntimeError(f"{self.name} failed")
        return self.k != self.stop_at

    def setpoint(self):
        return self.name, self.k

    def advance(self) -> None:
        self.k += 1


def _fly(streams_of, use_metronome: bool, joins_at=None):
    sent, outcome = [], {}

    async def main():
        clock = VirtualMissionClock()
        streams = streams_of(clock)
        metronome = Metronome(clock)

        def send(name, k):
            sent.append((round(clock.now(), 9), name, k))

        async def one(s, start_s):
            await clock.sleep_until(start_s)
            try:
                if use_metronome:
                    await metronome.join(s, send)
                else:
                    while s.more():
                        await clock.sleep_until(s.due_s())
                        if not s.check():
                            break
                        send(*s.setpoint())
                        s.advance()
                outcome[s.name] = "ended"
            except RuntimeError as exc:
                outcome[s.name] = str(exc)

        await asyncio.gather(*(one(s, (joins_at or {}).get(s.name, 0.0)) for s in streams))

    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        runner.run(main())
    return sent, outcome


def test_the_same_setpoints_at_the_same_times_as_a_task_per_stream():
    def streams(clock):
        return [_Stream("a", clock, 1.0, 40), _Stream("b", clock, 1.0, 25, stop_at=20), _Stream("c", clock, 1.02, 30),
                _Stream("d", clock, 1.0, 40, fail_at=7), _Stream("late", clock, 0.5, 40)]

    joins = {"late": 1.3}  # joins with its first samples already due: they go at once, in order
    ref, ref_outcome = _fly(streams, False, joins)
    got, outcome = _fly(streams, True, joins)
    assert outcome == ref_outcome == {"a": "ended", "b": "ended", "c": "ended", "d": "d failed", "late": "ended"}
    assert sorted(got) == sorted(ref) and len(got) == 40 + 20 + 30 + 7 + 40
    assert [g for g in got if g[1] == "late"][:17] == [(1.3, "late", k) for k in range(17)]


def test_a_cancelled_stream_leaves_the_others_streaming():
    sent = []

    async def main():
        clock = VirtualMissionClock()
        metronome = Metronome(clock)
        a, b = _Stream("a", clock, 1.0, 100), _Stream("b", clock, 1.0, 100)
        send = lambda name, k: sent.append((name, k))  # noqa: E731
        ta = asyncio.create_task(metronome.join(a, send))
        tb = asyncio.create_task(metronome.join(b, send))
        await clock.sleep_until(2.0)
        ta.cancel()
        with pytest.raises(asyncio.CancelledError):
            await ta
        await tb

    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        runner.run(main())
    assert sum(1 for n, _ in sent if n == "b") == 100 and 15 < sum(1 for n, _ in sent if n == "a") < 25
