"""The bridge's state machine against the in-process fake vehicle: sequence, frames, every timeout, loss, Ctrl-C.

Every flight here runs on a virtual-time loop (:class:`~mecflight.bridge.virtual.VirtualTimeLoop`): the mission
clock is the loop's time × ``SPEEDUP`` and the loop jumps to its next timer whenever nothing can run, so a flight
takes its CPU time, never sleeps, and does not depend on how loaded the machine is.
"""

import asyncio
import dataclasses
import json

import numpy as np
import pytest
from pymavlink import mavutil

from planner.errors import InputError
from planner.scenario import Scenario

from mecflight.planning import plan as plan_mission
from mecflight.bridge import Autopilot, Flight, FlightConfig, FlightError, MissionClock, PymavlinkBackend, Timeouts, parse_url
from tests.support.fake_vehicle import FakeNetwork, FakeVehicle
from mecflight.bridge.codec import mavlink
from mecflight.bridge.virtual import virtual_loop
from mecflight.flying import build_report
from mecflight.report import FlightReport
from mecflight.frames import Geodetic, VehicleFrame, geodetic_from_area

SPEEDUP = 25.0  # mission seconds per loop second: the vehicle clock check and the reports see a x25 flight
# In mission seconds; in virtual time a timeout costs no wall time, it is a jump of the loop's clock.
TIMEOUTS = Timeouts(heartbeat_s=10, command_s=6, streams_s=10, home_s=10, arm_s=10, offboard_s=10, link_loss_s=20, land_s=40)


@pytest.fixture(scope="module")
def plan():
    """A short mission (7 slots of 2 s, 20 m up) so a whole fake flight takes well under a second."""
    s = Scenario().replace(time={"n_slots": 8, "horizon_s": 16.0}, uav={"altitude_m": 20.0, "speed_min_m_s": 5.0},
                           flight={"takeoff_timeout_s": 20.0})
    return plan_mission(s, "local", 0)


def _home(plan, i, shift=(0.0, 0.0)) -> Geodetic:
    x, y = plan.scenario.uav.start_pos_m[i]
    lat, lon, alt = geodetic_from_area(Geodetic.from_origin(plan.scenario.origin), np.array([x + shift[0], y + shift[1], 0.0]))
    return Geodetic(float(lat), float(lon), float(alt))


def _fly(plan, tmp_path=None, faults=(set(), set()), autopilots=(Autopilot.PX4, Autopilot.ARDUPILOT), clock_rate=1.0,
         shifts=((0, 0), (0, 0)), home_local=((0, 0, 0), (0, 0, 0)), cancel_after_setpoints=None, timeouts=TIMEOUTS):
    async def main():
        clock = loop_clock()
        vehicles = {f"fake:{i}": FakeVehicle(i + 1, _home(plan, i, shifts[i]), clock, autopilot=autopilots[i],
                                             faults=faults[i], clock_rate=clock_rate, home_local_ned_m=home_local[i])
                    for i in range(2)}
        net = FakeNetwork(vehicles)
        backends = [PymavlinkBackend(f"uav{i}", f"fake:{i}", clock, factory=net.factory,
                                     tlog_path=str(tmp_path / f"uav{i}.tlog") if tmp_path else None) for i in range(2)]
        flight = Flight(plan, backends, clock, FlightConfig(speedup=SPEEDUP, timeouts=timeouts, clock_check_wall_s=0.2))
        try:
            if cancel_after_setpoints is None:
                return await asyncio.wait_for(flight.run(), 30), vehicles, flight
            task = asyncio.create_task(flight.run())
            while sum(r.sent for r in flight.result.vehicles) < cancel_after_setpoints:
                await asyncio.sleep(0.01)  # loop (virtual) seconds
                assert not task.done()
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await asyncio.wait_for(task, 10)
            return flight.result, vehicles, flight
        finally:
            await net.stop()

    return run_virtual(main())


def loop_clock() -> MissionClock:
    """The mission clock at ``SPEEDUP`` × the running loop's (virtual) time."""
    return MissionClock(SPEEDUP, timer=asyncio.get_running_loop().time)


def run_virtual(coro):
    """Run ``coro`` on a virtual-time loop."""
    with asyncio.Runner(loop_factory=virtual_loop) as runner:
        return runner.run(coro)


def _commands(vehicle: FakeVehicle) -> list[tuple[float, int, float]]:
    return [(t, m.command, m.param2) for t, m in vehicle.received if m.get_type() == "COMMAND_LONG"]


def test_full_flight_both_dialects(plan, tmp_path):
    result, vehicles, _ = _fly(plan, tmp_path)
    assert result.error is None
    sp = result.setpoints
    for run, vehicle in zip(result.vehicles, vehicles.values()):
        assert run.landed and not run.lost and run.error is None
        assert run.sent == len(sp.t_s)
        assert len(vehicle.setpoints) == run.sent + run.prime_count
        assert not vehicle.armed  # landed and disarmed
        # Every setpoint carries position, velocity and acceleration in LOCAL_NED.
        msg = vehicle.setpoints[-1][1]
        assert msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
        assert msg.type_mask & 0x1FF == 0
        # The tlog parses and holds exactly the setpoints sent, and both directions.
        log = mavutil.mavlink_connection(str(tmp_path / f"{run.name}.tlog"))
        counts: dict[str, int] = {}
        while (m := log.recv_match()) is not None:
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        assert counts["SET_POSITION_TARGET_LOCAL_NED"] == run.sent + run.prime_count
        assert counts["HEARTBEAT"] > 2 and counts["LOCAL_POSITION_NED"] > 10 and counts["COMMAND_ACK"] >= 4
    report = build_report(result, "pymavlink", ["fake:0", "fake:1"])
    for u in report.uavs:
        assert u.slots_tracked == plan.scenario.time.n_slots
        assert u.tracking_rms_m < 0.5  # the fake jumps onto each setpoint
        assert u.setpoint_rate_hz == pytest.approx(20.0, rel=0.02)


def test_sequence_order_px4(plan):
    result, vehicles, _ = _fly(plan, autopilots=(Autopilot.PX4, Autopilot.PX4))
    v = vehicles["fake:0"]
    cmds = _commands(v)
    names = [c for _, c, _ in cmds]
    first = {c: names.index(c) for c in set(names)}
    assert first[mavlink.MAV_CMD_SET_MESSAGE_INTERVAL] < first[mavlink.MAV_CMD_REQUEST_MESSAGE] \
        < first[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] < first[mavlink.MAV_CMD_NAV_TAKEOFF] \
        < first[mavlink.MAV_CMD_DO_SET_MODE] < first[mavlink.MAV_CMD_NAV_LAND]
    t_offboard = next(t for t, c, p2 in cmds if c == mavlink.MAV_CMD_DO_SET_MODE and int(p2) == 6)
    t_first_setpoint = v.setpoints[0][0]
    assert t_offboard - t_first_setpoint >= 0.99  # setpoints streamed at least 1 s before OFFBOARD
    t_takeoff = next(t for t, c, _ in cmds if c == mavlink.MAV_CMD_NAV_TAKEOFF)
    assert t_first_setpoint > t_takeoff


def test_ardupilot_uses_guided_and_relative_takeoff(plan):
    _, vehicles, _ = _fly(plan, autopilots=(Autopilot.ARDUPILOT, Autopilot.ARDUPILOT))
    cmds = _commands(vehicles["fake:0"])
    modes = [int(p2) for _, c, p2 in cmds if c == mavlink.MAV_CMD_DO_SET_MODE]
    assert modes and set(modes) == {4}  # GUIDED, never PX4's OFFBOARD
    takeoff = next(m for _, m in vehicles["fake:0"].received if m.get_type() == "COMMAND_LONG"
                   and m.command == mavlink.MAV_CMD_NAV_TAKEOFF)
    assert takeoff.param7 == pytest.approx(10.0)


def test_displaced_home_and_local_origin(plan):
    shifts = ((30.0, -20.0), (-15.0, 40.0))
    offsets = ((5.0, -3.0, 0.0), (0.0, 0.0, 0.0))
    result, vehicles, _ = _fly(plan, shifts=shifts, home_local=offsets)
    assert result.error is None
    origin = Geodetic.from_origin(plan.scenario.origin)
    for i, (run, vehicle) in enumerate(zip(result.vehicles, vehicles.values())):
        assert np.allclose(run.frame.home_area_m[:2], np.array(plan.scenario.uav.start_pos_m[i]) + shifts[i], atol=0.05)
        # The first streamed setpoint is the take-off hover above the vehicle's own home, in its own frame.
        first = vehicle.setpoints[0][1]
        assert np.allclose([first.x, first.y, first.z], np.array(offsets[i]) + [0, 0, -10.0], atol=0.05)
        # At every slot boundary the vehicle was where the plan says, in the area frame: its last
        # setpoint before each boundary, read back through the vehicle's true frame, is the plan's point.
        frame = VehicleFrame.from_home(origin, vehicle.home, vehicle.home_local)
        sent = np.array([[m.x, m.y, m.z] for _, m in vehicle.setpoints[run.prime_count:]])
        assert len(sent) == run.sent == len(result.setpoints.t_s), run.telemetry.events
        idx = np.round(result.setpoints.slot_times_s() * result.setpoints.rate_hz).astype(int)
        assert np.abs(frame.to_area(sent[idx])[:, :2] - plan.decisions.pos_m[i]).max() < 0.05


@pytest.mark.parametrize("faults, autopilot, step", [
    ({"silent"}, Autopilot.PX4, "heartbeat"),
    ({"streams"}, Autopilot.PX4, "stream rates"),
    ({"no_position"}, Autopilot.PX4, "stream rates"),
    ({"home", "armed"}, Autopilot.PX4, "home"),
    ({"arm"}, Autopilot.PX4, "arm"),
    ({"arm_denied"}, Autopilot.ARDUPILOT, "arm"),
    ({"takeoff"}, Autopilot.PX4, "takeoff"),
    ({"offboard"}, Autopilot.PX4, "offboard"),
    ({"offboard"}, Autopilot.ARDUPILOT, "arm"),  # GUIDED is requested before arming
    ({"land"}, Autopilot.PX4, "land"),
])
def test_every_step_times_out_with_a_clear_error(plan, faults, autopilot, step):
    result, vehicles, _ = _fly(plan, faults=(set(), faults), autopilots=(Autopilot.PX4, autopilot))
    err = result.error
    assert isinstance(err, FlightError), err
    assert err.vehicle == "uav1" and err.step == step
    assert str(err).startswith(f"uav1: {step}: ")
    # A partial report (no setpoints before "home", no tracking before "follow") reads back as it was written.
    report = build_report(result, "pymavlink", ["fake:0", "fake:1"])
    assert report.error == str(err) and not report.ok
    assert FlightReport.from_json(json.loads(report.dumps())) == report
    healthy = result.vehicles[0]
    if healthy.armed_once and step != "land":
        # The other vehicle was airborne or arming: it was told to land on the way out.
        assert any(c == mavlink.MAV_CMD_NAV_LAND for _, c, _ in _commands(vehicles["fake:0"]))


def test_home_falls_back_to_position_before_arming(plan):
    result, vehicles, _ = _fly(plan, faults=(set(), {"home"}))
    assert result.error is None and all(r.landed for r in result.vehicles)
    x, y = plan.scenario.uav.start_pos_m[1]
    assert np.allclose(result.vehicles[1].frame.home_area_m[:2], [x, y], atol=0.05)


def test_clock_mismatch_is_refused(plan):
    with pytest.raises(InputError) as info:
        _fly(plan, clock_rate=0.5)
    assert str(info.value).startswith("speedup: 25: ")
    assert "clock (time_boot_ms)" in str(info.value)


def test_lost_vehicle_is_reported_and_the_rest_land(plan):
    result, _, _ = _fly(plan, faults=(set(), {"vanish"}), timeouts=dataclasses.replace(TIMEOUTS, link_loss_s=5))
    assert result.error is None
    assert result.vehicles[0].landed and not result.vehicles[0].lost
    assert result.vehicles[1].lost and not result.vehicles[1].landed
    report = build_report(result, "pymavlink", ["fake:0", "fake:1"])
    assert report.uavs[1].lost is True and report.uavs[1].slots_tracked < plan.scenario.time.n_slots


def test_cancel_lands_every_vehicle(plan):
    result, vehicles, _ = _fly(plan, cancel_after_setpoints=200)
    assert result.interrupted
    for vehicle in vehicles.values():
        assert vehicle.landing or not vehicle.armed
        assert any(c == mavlink.MAV_CMD_NAV_LAND for _, c, _ in _commands(vehicle))


def test_vehicle_count_must_match(plan):
    with pytest.raises(InputError, match="2 UAVs but 1 vehicles"):
        Flight(plan, [PymavlinkBackend("uav0", "fake:0", MissionClock())], MissionClock())


@pytest.mark.parametrize("url, expected", [
    ("udpin://127.0.0.1:14540", ("in", "127.0.0.1", 14540)),
    ("udpin:0.0.0.0:14541", ("in", "0.0.0.0", 14541)),
    ("udp://:14540", ("in", "0.0.0.0", 14540)),
    ("udpout://10.0.0.2:14550", ("out", "10.0.0.2", 14550)),
])
def test_parse_url(url, expected):
    assert parse_url(url) == expected


@pytest.mark.parametrize("url", ["serial:/dev/ttyUSB0", "udpin://127.0.0.1", "udpout://0.0.0.0:14550", "tcp://x:1"])
def test_bad_urls_are_input_errors(url):
    with pytest.raises(InputError, match="^connect: "):
        parse_url(url)


def test_only_the_bridge_imports_pymavlink_and_mavsdk():
    import ast
    from pathlib import Path

    import mecflight

    root = Path(mecflight.__file__).parent
    offenders = []
    for path in root.rglob("*.py"):
        if "bridge" in path.relative_to(root).parts:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            if any(n.split(".")[0] in ("pymavlink", "mavsdk") for n in names):
                offenders.append(str(path.relative_to(root)))
    assert offenders == []


def test_bridge_public_api():
    import mecflight.bridge as bridge

    assert sorted(bridge.__all__) == sorted([
        "Autopilot", "Flight", "FlightConfig", "FlightError", "FlightResult", "MissionClock", "ProgressEvent",
        "PymavlinkBackend", "Telemetry", "Timeouts", "TlogWriter", "VehicleBackend", "VehicleInfo", "VehicleRun",
        "fly_fleet", "parse_url", "udp_factory"])
    assert all(hasattr(bridge, name) for name in bridge.__all__)


def test_clock_rate_follows_the_least_delayed_messages_not_a_burst():
    """A stall then a burst of messages at one arrival time pulls a least-squares fit; the lower envelope holds."""
    import numpy as np

    from mecflight.bridge.flight import clock_rate

    rng = np.random.default_rng(0)
    wall = np.linspace(0.0, 2.0, 200)
    sent = 10.0 * wall  # a vehicle at x10
    arrival = wall + rng.exponential(0.004, wall.size)
    arrival[20:60] = arrival[60]  # nothing arrives for 0.4 s, then 40 messages at once
    rows = np.stack([arrival, sent], axis=1)
    assert clock_rate(rows, 10.0) == pytest.approx(10.0, rel=0.02)
    assert clock_rate(np.stack([wall, 1.0 * wall], axis=1), 10.0) == pytest.approx(1.0)  # a x1 vehicle is seen



class _GrowingLog(list):
    """A telemetry clock log that gains ``windows[k]`` when the check reads it the k-th time (no wall clock)."""

    def __init__(self, windows):
        super().__init__()
        self._windows = list(windows)

    def __getitem__(self, index):
        if isinstance(index, slice) and self._windows:
            self.extend(self._windows.pop(0))
        return super().__getitem__(index)


def _rows(rate: float, wall_s: tuple[float, float], sent0_s: float = 0.0, n: int = 50):
    """(arrival wall s, vehicle s) of a vehicle at ``rate`` over ``wall_s``, its clock at ``sent0_s`` at the start."""
    return [(w, sent0_s + rate * (w - wall_s[0])) for w in np.linspace(*wall_s, n)]


@pytest.mark.parametrize("windows,expected", [
    ([_rows(11.0, (0.0, 0.1))], 11.0),  # within the 20 % tolerance of x10: accepted from the first window
    ([_rows(20.0, (0.0, 0.1)), _rows(20.0, (0.1, 0.4), 2.0, 150)], None),  # x20 in both: refused
    # the physics catching up after a stall reads x14, then runs at x10: the longer window accepts it
    ([_rows(14.0, (0.0, 0.1)), _rows(10.0, (0.1, 0.4), 1.4, 150)], 10.0),
])
def test_the_clock_check_measures_a_mismatch_again_before_refusing(windows, expected):
    from types import SimpleNamespace

    from mecflight.bridge.flight import check_clock

    run = SimpleNamespace(name="uav0", telemetry=SimpleNamespace(clock=_GrowingLog(windows)))
    config = FlightConfig(speedup=10.0, clock_check_wall_s=0.001)
    if expected is None:
        with pytest.raises(InputError, match="runs at 20x"):
            asyncio.run(check_clock(run, None, config))
    else:
        assert asyncio.run(check_clock(run, None, config)) == pytest.approx(expected, rel=0.02)
    assert not run.telemetry.clock._windows  # each window was read
