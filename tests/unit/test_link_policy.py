"""The link-loss policy: the pure state machine, and the bridge riding out an outage against the fake vehicle."""

import asyncio
import dataclasses

import pytest
from hypothesis import given, strategies as st

from mecflight.bridge import Autopilot, Flight, FlightConfig, MissionClock, PymavlinkBackend
from mecflight.bridge.common import PX4_MAIN_AUTO, PX4_SUB_LOITER, px4_custom_mode
from tests.support.fake_vehicle import FakeNetwork, FakeVehicle
from mecflight.bridge.flight import LinkState, LinkWatch, link_step
from mecflight.flying import build_report

from tests.unit.test_bridge import SPEEDUP, TIMEOUTS, _home, plan  # noqa: F401 - the fixture

LOSS, GIVE_UP = 3.0, 10.0


def test_down_back_and_lost():
    w, change = link_step(LinkWatch(), 12.9, 10.0, LOSS, GIVE_UP)
    assert w.state is LinkState.UP and change is None
    w, change = link_step(w, 13.1, 10.0, LOSS, GIVE_UP)
    assert w.state is LinkState.DOWN and change == "down" and w.last_heard_s == 10.0 and w.detected_s == 13.1
    w2, change = link_step(w, 14.0, 13.9, LOSS, GIVE_UP)
    assert w2.state is LinkState.UP and change == "back" and w2.outage_since_offboard
    w3, change = link_step(w, 20.1, 10.0, LOSS, GIVE_UP)
    assert w3.state is LinkState.LOST and change == "lost"
    assert link_step(w3, 30.0, 29.9, LOSS, GIVE_UP) == (w3, None)  # given up is final


def test_give_up_never_before_link_loss():
    assert link_step(LinkWatch(), 13.9, 10.0, 4.0, 1.0)[1] is None  # give_up below link_loss counts as link_loss
    w, change = link_step(LinkWatch(), 14.1, 10.0, 4.0, 1.0)
    assert change == "lost" and w.state is LinkState.LOST


@given(st.lists(st.tuples(st.floats(0.01, 2.0), st.booleans()), min_size=1, max_size=60))
def test_lost_exactly_when_silent_past_give_up(steps):
    """Random arrival patterns: LOST iff some silence exceeded give_up; DOWN iff the current one exceeds link_loss."""
    w, t, heard, longest = LinkWatch(), 0.0, 0.0, 0.0
    for dt, arrives in steps:
        t += dt
        w, _ = link_step(w, t, heard, LOSS, GIVE_UP)
        longest = max(longest, t - heard)
        if w.state is LinkState.LOST:
            break
        assert (w.state is LinkState.DOWN) == (t - heard > LOSS)
        if arrives:
            heard = t
    assert (w.state is LinkState.LOST) == (longest > GIVE_UP)


class _Blackout:
    """A connection factory that drops everything both ways over a window, and parks the vehicle in Hold meanwhile
    (what the SITL's offboard-loss failsafe does)."""

    def __init__(self, net: FakeNetwork, vehicle: FakeVehicle, clock, start_after_setpoints: int, length_s: float):
        self.net, self.vehicle, self.clock = net, vehicle, clock
        self.start_after, self.length_s = start_after_setpoints, length_s
        self.window: tuple[float, float] | None = None

    def dark(self) -> bool:
        v = self.vehicle
        if self.window is None and v._following_since is not None and len(v.setpoints) >= self.start_after:
            now = self.clock.now()
            self.window = (now, now + self.length_s)
        return self.window is not None and self.window[0] <= self.clock.now() < self.window[1]

    async def factory(self, url, on_datagram):
        pipe = await self.net.factory(url, on_datagram)
        if self.net.vehicles[url] is not self.vehicle:
            return pipe
        send, deliver = pipe.send, pipe.deliver

        def send_(data):
            if not self.dark():
                send(data)
            elif self.vehicle._following():
                self.vehicle.mode = px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER)

        pipe.send = send_
        pipe.deliver = lambda data: None if self.dark() else deliver(data)
        return pipe


def _fly_blackout(plan, length_s, timeouts):
    async def main():
        clock = MissionClock(SPEEDUP)
        vehicles = {f"fake:{i}": FakeVehicle(i + 1, _home(plan, i), clock, autopilot=Autopilot.PX4) for i in range(2)}
        net = FakeNetwork(vehicles)
        blackout = _Blackout(net, vehicles["fake:1"], clock, 120, length_s)
        backends = [PymavlinkBackend(f"uav{i}", f"fake:{i}", clock, factory=blackout.factory) for i in range(2)]
        flight = Flight(plan, backends, clock, FlightConfig(speedup=SPEEDUP, timeouts=timeouts, clock_check_wall_s=0.2))
        try:
            return await asyncio.wait_for(flight.run(), 30), vehicles, blackout
        finally:
            await net.stop()

    return asyncio.run(main())


def test_outage_is_ridden_out_and_offboard_retaken(plan):  # noqa: F811
    timeouts = dataclasses.replace(TIMEOUTS, link_loss_s=1.5, give_up_s=6.0)
    result, vehicles, blackout = _fly_blackout(plan, 2.5, timeouts)
    assert result.error is None
    steady, hit = result.vehicles
    assert steady.landed and not steady.link_gaps
    assert hit.landed and not hit.lost and hit.resumes == 1
    assert hit.sent == len(result.setpoints.t_s)  # streamed on through the outage, on the clock
    [gap] = hit.link_gaps
    start, end = blackout.window
    assert gap.start_s == pytest.approx(start, abs=0.3) and gap.end_s == pytest.approx(end, abs=0.3)
    assert gap.mode_on_return == "AUTO.LOITER" and gap.resumed and not gap.gave_up
    # After the resume the fake follows the setpoint of the clock's time, not the one where it stopped.
    t_resume = gap.resumed_s
    after = [(t, m) for t, m in vehicles["fake:1"].setpoints if t > t_resume]
    assert after and abs(after[0][1].time_boot_ms / 1000 - (t_resume - result.t0_s)) < 0.5
    report = build_report(result, "pymavlink", ["fake:0", "fake:1"])
    assert report.uavs[1].link_gaps[0].resumed and report.uavs[1].resumes == 1


def test_outage_past_give_up_is_lost_and_the_other_lands(plan):  # noqa: F811
    timeouts = dataclasses.replace(TIMEOUTS, link_loss_s=1.5, give_up_s=3.0)
    result, _, _ = _fly_blackout(plan, 60.0, timeouts)
    assert result.error is None
    steady, hit = result.vehicles
    assert steady.landed and not steady.lost
    assert hit.lost and not hit.landed
    [gap] = hit.link_gaps
    assert gap.gave_up and gap.end_s is None
    lost_t = next(t for t, e in hit.telemetry.events if e.startswith("lost"))
    assert lost_t - gap.start_s == pytest.approx(3.0, abs=0.3)
