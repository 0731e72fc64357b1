"""Where a resumed ``--mode mission`` vehicle is started from: the timeline's waypoint, with its speed item."""

import pytest

from mecflight.export import DO_CHANGE_SPEED, NAV_WAYPOINT, flight_missions
from mecflight.planning import plan as plan_mission
from mecflight.resume_mission import LEAD_S, resume_item
from planner.scenario import Scenario


@pytest.fixture(scope="module")
def mission():
    plan = plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}), "local", 0)
    return flight_missions(plan)[0]


def _waypoints(fm):
    items = fm.mission.mission
    return [i for i in range(fm.boundary_index[0], len(items)) if items[i].command == NAV_WAYPOINT][:len(fm.path_m)]


def test_before_slot_0_the_run_up_start(mission):
    assert resume_item(mission, -30.0, 2.0) == resume_item(mission, -LEAD_S, 2.0) == mission.start_index


@pytest.mark.parametrize("mission_s", [-0.5, 0.0, 0.3, 3.9, 17.0, 36.5])
def test_the_first_waypoint_at_least_the_lead_ahead_with_its_speed_item(mission, mission_s):
    items, leg_s = mission.mission.mission, 2.0 / mission.legs_per_slot
    k = resume_item(mission, mission_s, 2.0)
    assert items[k].command == DO_CHANGE_SPEED and items[k + 1].command == NAV_WAYPOINT
    j = _waypoints(mission).index(k + 1)
    assert j * leg_s >= mission_s + LEAD_S - 1e-9 > (j - 1) * leg_s  # the first one far enough ahead
    if j % mission.legs_per_slot == 0:
        assert k + 1 == mission.boundary_index[j // mission.legs_per_slot]


def test_past_the_last_boundary_its_waypoint(mission):
    k = resume_item(mission, 500.0, 2.0)
    assert k + 1 == mission.boundary_index[-1] == _waypoints(mission)[-1]


def _frames(signed: bool):
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    if signed:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.link_id, mav.signing.sign_outgoing, mav.signing.timestamp = 0, True, 1
    return [mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav),
            mav.local_position_ned_encode(1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(mav)]


@pytest.mark.parametrize("signed", [False, True])
def test_the_last_tlog_record_is_found_after_mavlink2_frames(signed):
    from mecflight.resume import _last_stamp_s

    frames = _frames(signed) * 50
    assert all(len(f) == 12 + f[1] + (13 if signed else 0) for f in frames)
    data = b"".join((1_000_000 + 10_000 * k).to_bytes(8, "big") + f for k, f in enumerate(frames))
    assert _last_stamp_s(data) == pytest.approx(1.0 + 0.01 * (len(frames) - 1))
    assert _last_stamp_s(data + (5_000_000).to_bytes(8, "big") + frames[0][:7]) == _last_stamp_s(data)  # torn tail
