"""`fly --mode mission` in virtual time: upload, verify, start on the mission clock, fly, land, and report lateness."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from planner.errors import InputError
from planner.plan import write_plan
from planner.scenario import Scenario

from mecflight.export import ExclusionZone
from mecflight.flying import fly
from mecflight.planning import plan as plan_mission
from mecflight.report import FlightReport

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]


@pytest.fixture(scope="module")
def plan():
    return plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}), "jtoratc", 0)


@pytest.fixture(scope="module")
def flights(plan, tmp_path_factory):
    base = tmp_path_factory.mktemp("mission-mode")
    offboard = fly(plan, speedup="max", out_dir=base / "offboard")
    mission = fly(plan, speedup="max", out_dir=base / "mission", mode="mission",
                  compare=base / "offboard" / "report.json")
    return offboard, mission


def test_both_vehicles_fly_the_uploaded_mission_and_land(flights, plan):
    _, mission = flights
    d = mission.data
    assert mission.ok, d["error"]
    assert all(u["landed"] and not u["lost"] for u in d["uavs"])
    block = d["mission"]
    assert block["mode"] == "mission" and len(block["uavs"]) == 2
    for u in block["uavs"]:
        # take-off, transit speed, loiter, a (speed, waypoint) pair per path point (20 boundaries, a point on the
        # plan's trajectory between each two: 2 s slots, 1 s legs), land at the run-out point
        assert u["items"] == {"mission": 3 + 2 * (20 + 19) + 1, "fence": 4, "rally": 2}
        assert set(u["upload"].values()) == {"accepted, verified"}
        assert u["started_s"] == pytest.approx(-u["runup_s"], abs=0.5)
        assert len(u["lateness_s"]) == 20 and all(x is not None for x in u["lateness_s"])
    events = [e["event"] for e in d["uavs"][0]["events"]]
    assert any(e.startswith("uploaded") for e in events) and any(e.startswith("mission: started") for e in events)


def test_lateness_p95_within_a_second_and_objective_near_offboard(flights):
    offboard, mission = flights
    block = mission.data["mission"]
    assert block["lateness_p95_s"] <= 1.0
    for u in block["uavs"]:
        assert u["lateness_p95_s"] <= 1.0 and u["reached_lateness_p95_s"] <= 1.0
    c = block["comparison"]
    assert c["offboard_objective"] == pytest.approx(offboard.data["realized"]["objective"])
    assert c["objective"] == pytest.approx(mission.data["realized"]["objective"])
    assert abs(c["objective_vs_offboard"]) <= 0.01
    assert mission.data["jobs"]["lost"] == 0


def test_the_report_round_trips(flights):
    _, mission = flights
    saved = json.loads((mission.path).read_text())
    assert FlightReport.from_json(saved).to_json() == saved
    assert saved["mission"] == mission.data["mission"]


def test_a_ten_second_blackout_does_not_stop_the_mission(plan, tmp_path):
    r = fly(plan, speedup="max", out_dir=tmp_path, mode="mission", link_faults="blackout=10s+10s")
    d = r.data
    assert r.ok, d["error"]
    for u in d["uavs"]:
        [gap] = u["link_gaps"]
        assert gap["duration_s"] == pytest.approx(10.0, abs=0.3) and not gap["gave_up"]
        assert gap["mode_on_return"] == "AUTO.MISSION"  # it flew on by itself
    block = d["mission"]
    assert block["lateness_p95_s"] <= 1.0
    # the boundaries passed while the link was dark are not measured from the track
    assert any(x is None for x in block["uavs"][0]["lateness_s"])


def test_a_zone_over_a_start_point_is_refused_before_anything_is_uploaded(plan, tmp_path):
    zone = ExclusionZone(center_m=tuple(plan.scenario.uav.start_pos_m[0]), radius_m=30.0)
    with pytest.raises(InputError, match="covers UAV 1's start point"):
        fly(plan, speedup="max", out_dir=tmp_path / "f", mode="mission", zones=[zone])
    assert not (tmp_path / "f").exists()  # refused before the output directory, the SITL or an upload


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "mecflight", "fly", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


@pytest.mark.parametrize("args,words", [
    (["--mode", "mission", "--backend", "mavsdk"], "--mode: mission: needs --backend pymavlink"),
    (["--mode", "orbit"], "--mode: invalid choice: 'orbit'"),
    (["--compare", "off.json"], "--compare: off.json: applies to --mode mission only"),
    (["--mode", "mission", "--compare", "missing.json"], "--compare: missing.json: cannot read"),
])
def test_cli_errors_are_one_line_exit_2(tmp_path, args, words):
    p = _cli(*args, "--out", str(tmp_path / "f"), cwd=tmp_path)  # wall clock: refused before any vehicle starts
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert words in lines[-1] and "Traceback" not in p.stderr
    assert not (tmp_path / "f").exists()


def test_cli_compare_with_another_plans_report_is_refused(plan, flights, tmp_path):
    offboard, _ = flights
    other = plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}), "local", 0)
    write_plan(other, tmp_path / "other.json")
    p = _cli(str(tmp_path / "other.json"), "--mode", "mission", "--speedup", "max", "--compare",
             str(offboard.path), "--out", str(tmp_path / "f"), cwd=tmp_path)
    assert p.returncode == 2 and "flew another plan" in p.stderr.strip().splitlines()[-1], p.stderr
