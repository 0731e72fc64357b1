"""The link-loss policy: the pure state machines (:func:`link_step`, :class:`Follower` driven by hand with plain
mission times), and the bridge riding out an outage against the fake vehicle in virtual time."""

import asyncio
import dataclasses

import pytest
from hypothesis import given, strategies as st

from mecflight.bridge import Autopilot, Flight, FlightConfig, PymavlinkBackend, Timeouts
from mecflight.bridge.clock import STEP_WAIT_FLOOR_WALL_S
from mecflight.bridge.common import PX4_MAIN_AUTO, PX4_SUB_LOITER, px4_custom_mode
from tests.support.fake_vehicle import FakeNetwork, FakeVehicle
from mecflight.bridge.flight import LinkState, LinkWatch, link_step
from mecflight.bridge.follow import Follower, Heard, Verdict
from mecflight.flying import build_report

from tests.unit.test_bridge import SPEEDUP, TIMEOUTS, _home, loop_clock, plan, run_virtual  # noqa: F401 - the fixture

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


POLICY = Timeouts(link_loss_s=LOSS, give_up_s=GIVE_UP, offboard_s=5.0)
RATE_HZ = 20.0


class _Vehicle:
    """A hand-driven vehicle as the follow step sees it: what was heard when, its mode, its silences."""

    def __init__(self) -> None:
        self.last_message_s = self.last_heartbeat_s = 0.0
        self.mode, self.silences, self.statustext, self.resuming = "OFFBOARD", [], [], False

    def hear(self, t_s: float, heartbeat: bool = True, mode: str | None = None) -> None:
        if t_s - self.last_message_s > 0.5:
            self.silences.append((self.last_message_s, t_s))
        self.last_message_s = t_s
        if heartbeat:
            self.last_heartbeat_s = t_s
        if mode is not None:
            self.mode = mode

    def heard(self) -> Heard:
        return Heard(self.last_message_s, self.last_heartbeat_s, self.mode == "OFFBOARD", self.mode, self.silences,
                     self.statustext, self.resuming)


def _drive(follower: Follower, vehicle: _Vehicle, t0_s: float, t1_s: float, talks=lambda t: True, mode=None):
    """Step the follower at the setpoint rate over [t0_s, t1_s); the vehicle talks (a HEARTBEAT each step) when
    ``talks(t)``. Returns the steps (t_s, FollowStep), stopping at the first that is not FOLLOW."""
    out = []
    for k in range(int(round((t1_s - t0_s) * RATE_HZ))):
        t = t0_s + k / RATE_HZ
        if talks(t):
            vehicle.hear(t, mode=mode(t) if mode else None)
        step = follower.step(t, vehicle.heard())
        out.append((t, step))
        if step.verdict is not Verdict.FOLLOW:
            break
    return out


def _events(steps) -> list[str]:
    return [name for _, step in steps for name, _ in step.events]


def test_follower_rides_out_an_outage_and_asks_for_offboard_again():
    """Silent from 10 s to 14 s; the autopilot's failsafe parked it in AUTO.LOITER: down, back, one resume."""
    vehicle, follower = _Vehicle(), Follower(POLICY, 0.0)
    steps = _drive(follower, vehicle, 0.0, 20.0, talks=lambda t: not 10.0 < t < 14.0,
                   mode=lambda t: "AUTO.LOITER" if t >= 14.0 else "OFFBOARD")
    assert all(step.verdict is Verdict.FOLLOW for _, step in steps) and len(steps) == 400
    assert _events(steps) == ["link down", "link back", "failsafe"]
    t_down = next(t for t, step in steps if step.events and step.events[0][0] == "link down")
    assert t_down == pytest.approx(10.0 + LOSS, abs=1.5 / RATE_HZ)
    [gap] = follower.gaps
    assert gap.start_s == pytest.approx(10.0) and gap.end_s == pytest.approx(14.0) and gap.detected_s == t_down
    assert gap.mode_on_return == "AUTO.LOITER" and gap.heartbeat_gap_s == pytest.approx(4.0)
    resumes = [(t, step) for t, step in steps if step.resume]
    assert resumes[0][0] == pytest.approx(14.0) and resumes[0][1].gap is gap
    # Every step while it sits in hold and no request is in flight asks again, but says "failsafe" once.
    assert len(resumes) == len(steps) - round(14.0 * RATE_HZ)
    vehicle.hear(20.0, mode="OFFBOARD")  # the autopilot took OFFBOARD: back to following, nothing more to do
    step = follower.step(20.0, vehicle.heard())
    assert step == type(step)() and not follower.resume_requested and follower.offboard_seen_s == 20.0


def test_follower_waits_while_a_resume_is_in_flight():
    vehicle, follower = _Vehicle(), Follower(POLICY, 0.0)
    _drive(follower, vehicle, 0.0, 10.0)
    _drive(follower, vehicle, 14.0, 14.05, mode=lambda t: "AUTO.LOITER")  # back from a 4 s silence, in hold
    vehicle.resuming = True
    steps = _drive(follower, vehicle, 14.05, 16.0)
    assert not any(step.resume or step.events for _, step in steps)


def test_follower_leaves_a_vehicle_an_operator_took_over():
    """A mode change with no outage, no silence and no failsafe text is the operator's: stop following."""
    vehicle, follower = _Vehicle(), Follower(POLICY, 0.0)
    steps = _drive(follower, vehicle, 0.0, 10.0, mode=lambda t: "POSCTL" if t >= 5.0 else "OFFBOARD")
    assert steps[-1][0] == pytest.approx(5.0) and steps[-1][1].verdict is Verdict.LEFT
    assert follower.gaps == []
    # The same hold mode after a "failsafe" STATUSTEXT is the autopilot's own: take it back.
    vehicle, follower = _Vehicle(), Follower(POLICY, 0.0)
    _drive(follower, vehicle, 0.0, 5.0)
    vehicle.statustext.append((5.0, 4, "Failsafe: offboard signal lost"))
    steps = _drive(follower, vehicle, 5.0, 6.0, mode=lambda t: "POSCTL")
    assert steps[0][1].resume and steps[0][1].gap is None and _events(steps[:1]) == ["failsafe"]


def test_follower_credits_a_short_silence_the_failsafe_caught():
    """1.5 s of silence (below link_loss_s), then hold: no outage declared, yet a gap without detected_s."""
    vehicle, follower = _Vehicle(), Follower(POLICY, 0.0)
    steps = _drive(follower, vehicle, 0.0, 12.0, talks=lambda t: not 10.0 < t < 11.5,
                   mode=lambda t: "AUTO.LOITER" if t >= 11.5 else "OFFBOARD")
    assert _events(steps) == ["failsafe"]
    [gap] = follower.gaps
    assert gap.detected_s is None and gap.start_s == pytest.approx(10.0) and gap.end_s == pytest.approx(11.5)


def test_follower_gives_up_and_too_late_is_left():
    vehicle, follower = _Vehicle(), Follower(POLICY, 0.0)
    steps = _drive(follower, vehicle, 0.0, 30.0, talks=lambda t: t <= 10.0)
    assert steps[-1][1].verdict is Verdict.LOST and _events(steps) == ["link down", "lost"]
    assert steps[-1][0] == pytest.approx(10.0 + GIVE_UP, abs=1.5 / RATE_HZ)
    [gap] = follower.gaps
    assert gap.gave_up and gap.end_s is None
    # Hold reported long after OFFBOARD was last seen (more than give_up_s + offboard_s): not ours to take back.
    vehicle, follower = _Vehicle(), Follower(POLICY, 0.0)
    vehicle.statustext.append((0.0, 4, "failsafe"))
    steps = _drive(follower, vehicle, 0.0, 1.0, mode=lambda t: "AUTO.LOITER")
    assert steps[0][1].resume  # just after entering OFFBOARD: take it back
    late = Follower(POLICY, 0.0)
    step = late.step(GIVE_UP + POLICY.offboard_s + 1.0, Heard(16.0, 16.0, False, "AUTO.LOITER",
                                                               statustext=[(0.0, 4, "failsafe")]))
    assert step.verdict is Verdict.LEFT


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
        clock = loop_clock()
        vehicles = {f"fake:{i}": FakeVehicle(i + 1, _home(plan, i), clock, autopilot=Autopilot.PX4) for i in range(2)}
        net = FakeNetwork(vehicles)
        blackout = _Blackout(net, vehicles["fake:1"], clock, 120, length_s)
        backends = [PymavlinkBackend(f"uav{i}", f"fake:{i}", clock, factory=blackout.factory) for i in range(2)]
        flight = Flight(plan, backends, clock, FlightConfig(speedup=SPEEDUP, timeouts=timeouts, clock_check_wall_s=0.2))
        try:
            return await asyncio.wait_for(flight.run(), 30), vehicles, blackout
        finally:
            await net.stop()

    return run_virtual(main())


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
    # dark past the timeline's end and past the last end-action attempt's wait, which lasts at least
    # STEP_WAIT_FLOOR_WALL_S (2 wall s: 50 mission s at x25) on this x25 wall clock
    result, _, _ = _fly_blackout(plan, 60.0 + STEP_WAIT_FLOOR_WALL_S * SPEEDUP, timeouts)
    assert result.error is None
    steady, hit = result.vehicles
    assert steady.landed and not steady.lost
    assert hit.lost and not hit.landed
    [gap] = hit.link_gaps
    assert gap.gave_up and gap.end_s is None
    lost_t = next(t for t, e in hit.telemetry.events if e.startswith("lost"))
    assert lost_t - gap.start_s == pytest.approx(3.0, abs=0.3)
