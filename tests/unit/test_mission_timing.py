"""The pieces behind `fly --mode mission`'s timing: the SITL's fly-through follower, the speed items, the run-up
prediction, the passing-time measure and the refusal of items no vehicle flies."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from planner.errors import InputError
from planner.plan import Plan
from planner.scenario import Scenario
from sitl import mission, model
from sitl.mission import Cmd, Item
from sitl.state import FlightParams, Mode, StepInputs, VehicleState

from mecflight.bridge.mission_mode import check_missions, predict_runup_s
from mecflight.export import MissionItem, flight_missions, slot_speeds, speed_deficit_m
from mecflight.mission_report import passing_times
from mecflight.planning import plan as plan_mission

INPUTS = StepInputs(params=FlightParams(xy_vel_max_m_s=60.0, acc_max_m_s2=6.0, jerk_max_m_s3=24.0))
ALT = 50.0


def _wp(seq, n, e, radius=2.0):
    return Item(seq, 6, Cmd.NAV_WAYPOINT, 0, 1, 0.0, radius, 0.0, 0.0, 1, 1, ALT)


def _fly(points_ne, speed, radius=2.0, t_max=120.0):
    """Fly waypoints (targets given directly) from rest at the origin; (reached times per seq, speeds, positions)."""
    items = [Item(0, 2, Cmd.DO_CHANGE_SPEED, 0, 1, 1.0, speed, -1.0, 0.0, 0, 0, 0.0)]
    items += [_wp(k + 1, n, e, radius) for k, (n, e) in enumerate(points_ne)]
    targets = (None, *((n, e, -ALT) for n, e in points_ne))
    run = mission.Run(targets, 0)
    state = VehicleState(armed=True, landed=False, mode=Mode.MISSION, pos_ned_m=(0.0, 0.0, -ALT),
                         hold_ned_m=(0.0, 0.0, -ALT))
    reached, track = {}, []
    while state.t_s < t_max and state.mode is Mode.MISSION:
        state, run, events = mission.follow(state, run, tuple(items), INPUTS)
        for kind, seq in events:
            if kind == "reached":
                reached[seq] = state.t_s
        state = model.step(state, INPUTS, 0.02)
        track.append((state.t_s, *state.pos_ned_m[:2], state.horizontal_speed_m_s))
    return reached, np.array(track)


def test_waypoints_with_more_to_come_are_flown_through_not_stopped_at():
    # a zig-zag of 80 m legs turning 30° each way at 20 m/s
    pts, n, e, heading = [], 0.0, 0.0, 0.0
    for k in range(8):
        heading = math.radians(15.0 if k % 2 else -15.0)
        n, e = n + 80.0 * math.cos(heading), e + 80.0 * math.sin(heading)
        pts.append((n, e))
    reached, track = _fly(pts, 20.0)
    assert sorted(reached) == list(range(9))  # the speed item, then every waypoint
    between = (track[:, 0] > reached[2]) & (track[:, 0] < reached[7])
    assert track[between, 3].min() > 0.9 * 20.0  # no slowing into a waypoint
    # each waypoint is passed within a few metres (the corner is cut, not overshot)
    for k in range(2, 8):
        i = np.searchsorted(track[:, 0], reached[k + 1])
        gap = np.hypot(track[:i, 1] - pts[k][0], track[:i, 2] - pts[k][1]).min()
        assert gap < 3.0
    assert track[-1, 3] < 0.2 * 20.0  # the last waypoint is a stop: braked into its radius


def test_a_corner_too_tight_for_the_radius_is_passed_on_its_bisector_not_circled():
    reached, track = _fly([(100.0, 0.0), (100.0, 100.0), (200.0, 100.0)], 25.0, radius=0.01)
    assert sorted(reached) == [0, 1, 2, 3]
    # a 90° corner at 25 m/s swings wide (the acceleration limit), but is passed, not circled for ever
    assert reached[2] - reached[1] < 3 * 100.0 / 25.0 and reached[3] < 60.0


def test_speed_items_make_up_for_the_speed_change():
    # a leg entered at 20 m/s that must cover 50 m in 2 s: the item asks for more than 25 m/s
    [v] = slot_speeds(np.array([50.0]), 2.0, 20.0, 6.0, 60.0)
    assert v > 26.0
    assert v * 2.0 - speed_deficit_m(v - 20.0, 6.0) == pytest.approx(50.0, abs=1e-6)
    # per-axis limits: the same change along a diagonal loses less
    assert speed_deficit_m(10.0, 6.0, (math.sqrt(0.5), math.sqrt(0.5))) < speed_deficit_m(10.0, 6.0, (1.0, 0.0))
    assert speed_deficit_m(-10.0, 6.0) == -speed_deficit_m(10.0, 6.0)


def test_run_up_prediction_matches_the_model_flight():
    d, v = 90.0, 20.0
    t = predict_runup_s(d, (1.0, 0.0), (1.0, 0.0), v, 6.0, 24.0, 72.0)
    reached, track = _fly([(0.0, d), (0.0, d + 100.0)], v, radius=1e-3)  # east = area x
    assert t == pytest.approx(reached[1], abs=0.03)
    assert d / v < t < d / v + v / 6.0 + 1.0  # slower than cruising all the way, not by more than the ramp


def test_passing_times_interpolate_the_bisector_crossing_and_skip_gaps():
    t = np.arange(0.0, 10.0, 0.05)
    xy = np.column_stack([10.0 * t, np.zeros_like(t)])  # 10 m/s east
    wps = np.array([[20.0, 0.0], [55.0, 0.0]])
    got = passing_times(t, xy, wps, wps - [[10.0, 0.0]], wps + [[10.0, 0.0]])
    assert got == pytest.approx([2.0, 5.5], abs=1e-9)
    holed = (t < 5.0) | (t > 7.0)  # no telemetry across the second crossing
    got = passing_times(t[holed], xy[holed], wps, wps - [[10.0, 0.0]], wps + [[10.0, 0.0]])
    assert got[0] == pytest.approx(2.0) and math.isnan(got[1])


@pytest.fixture(scope="module")
def plan() -> Plan:
    return plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 10}), "local", 0)


def test_flight_mission_layout(plan):
    fm = flight_missions(plan)[0]
    items = fm.mission.mission
    assert [items[k].command for k in (0, 1, fm.loiter_index)] == [22, 178, 17]
    assert fm.legs_per_slot == 4 and len(fm.path_m) == 9 * 4 + 1 and len(fm.boundary_index) == 10
    for n, k in enumerate(fm.boundary_index):  # the boundaries are the plan's own positions
        assert items[k].command == 16 and items[k - 1].command == 178
    assert np.allclose(np.asarray(fm.path_m)[::4], plan.decisions.pos_m[0])
    assert items[-1].command == 21


def test_an_item_no_vehicle_flies_is_refused_before_any_upload(plan):
    fm = flight_missions(plan)[0]
    bad = replace(fm, mission=replace(fm.mission, mission=(*fm.mission.mission[:5],
                                                           MissionItem(82, 3, lat_deg=47.4, lon_deg=8.5, alt_m=50.0))))
    with pytest.raises(InputError, match=r"UAV 1 mission item 5.*command 82 cannot be flown: unsupported command"):
        check_missions([bad])
    high = replace(fm, mission=replace(fm.mission, mission=(MissionItem(16, 3, lat_deg=47.4, lon_deg=8.5,
                                                                        alt_m=20_000.0),)))
    with pytest.raises(InputError, match="altitude out of range"):
        check_missions([high])
    check_missions(flight_missions(plan))  # the real ones pass


def test_a_landing_on_the_last_waypoint_stops_there():
    # the exported mission ends with NAV_LAND at the last boundary: no corner to fly through, brake and land on it
    items = (Item(0, 2, Cmd.DO_CHANGE_SPEED, 0, 1, 1.0, 20.0, -1.0, 0.0, 0, 0, 0.0), _wp(1, 0.0, 200.0),
             Item(2, 6, Cmd.NAV_LAND, 0, 1, 0.0, 0.0, 0.0, 0.0, 1, 1, 0.0))
    run = mission.Run((None, (0.0, 200.0, -ALT), (0.0, 200.0, 0.0)), 0)
    state = VehicleState(armed=True, landed=False, mode=Mode.MISSION, pos_ned_m=(0.0, 0.0, -ALT),
                         hold_ned_m=(0.0, 0.0, -ALT))
    while state.t_s < 200.0 and not state.landed:
        state, run, _ = mission.follow(state, run, items, INPUTS)
        state = model.step(state, INPUTS, 0.02)
    assert state.landed and math.hypot(state.pos_ned_m[0], state.pos_ned_m[1] - 200.0) < 2.5
