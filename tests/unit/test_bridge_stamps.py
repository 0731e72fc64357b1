"""A datagram's arrival stamps from one clock reading are the three readings a link would take."""

from mecflight.bridge.clock import MissionClock, arrival_stamps


class _Timer:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_stamps_are_now_wall_now_and_unix_us():
    timer = _Timer()
    clock = MissionClock(4.0, timer=timer)
    stamps = arrival_stamps(clock)
    assert stamps == clock.stamps
    for t in (100.0, 100.25, 100.25, 101.0):
        timer.t = t
        got = stamps()
        now = clock.now()
        assert got == (now, clock.wall_now(), clock.unix_us(now)) and got[0] == (t - 100.0) * 4.0


def test_a_clock_that_shifts_now_is_read_through_its_own_methods():
    class Late(MissionClock):
        def now(self):
            return super().now() + 26.0

    timer = _Timer()
    clock = Late(1.0, timer=timer)
    timer.t = 101.0
    t, wall, us = arrival_stamps(clock)()
    assert t == 27.0 and wall == 101.0 and us == clock.unix_us(27.0)

    class Bare:  # an injected clock with the three readings only
        def now(self):
            return 5.0

        def wall_now(self):
            return 6.0

        def unix_us(self, t=None):
            return int(t * 1e6)

    assert arrival_stamps(Bare())() == (5.0, 6.0, 5_000_000)
