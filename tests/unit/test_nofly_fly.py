"""`fly` refuses a plan that enters a no-fly zone, and the mission's fence carries the scenario's zones."""

import dataclasses
import json
import subprocess
import sys

import pytest

from planner.errors import InputError
from planner.plan import write_plan
from planner.scenario import NoFlyZone, Scenario

from mecflight import export
from mecflight.flying import fly
from mecflight.planning import plan as plan_mission
from mecflight.setpoints import generate_setpoints, keepout_shortfall


@pytest.fixture(scope="module")
def plan():
    return plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}), "local", 0)


def _crossed(plan):
    """The plan with a zone on its route (a plan made without it, as a stale plan file would be)."""
    on_route = tuple(plan.decisions.pos_m[0, 8].tolist())
    zone = NoFlyZone(center_m=on_route, radius_m=15.0, margin_m=5.0)
    return dataclasses.replace(plan, scenario=dataclasses.replace(plan.scenario, no_fly=(zone,)))


def test_fly_refuses_a_plan_that_enters_a_zone(plan, tmp_path):
    with pytest.raises(InputError, match=r"no_fly: zone #1, uav 0, slots .*refusing to fly"):
        fly(_crossed(plan), speedup="max", out_dir=tmp_path / "f")
    assert not (tmp_path / "f").exists()


def test_the_setpoints_are_checked_against_the_zones(plan):
    sp = generate_setpoints(plan)
    assert keepout_shortfall(sp, ()) is None
    zone, m, _t_s, clear_m = keepout_shortfall(sp, _crossed(plan).scenario.no_fly)
    assert (zone, m) == (0, 0) and clear_m < 0


def test_cli_fly_refusal_is_one_line_exit_2(plan, tmp_path):
    write_plan(_crossed(plan), tmp_path / "p.json")
    p = subprocess.run([sys.executable, "-m", "mecflight", "fly", str(tmp_path / "p.json"), "--speedup", "max",
                        "--out", str(tmp_path / "f")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    [line] = p.stderr.strip().splitlines()
    assert "no_fly: zone #1, uav 0" in line and "refusing to fly" in line
    assert not (tmp_path / "f").exists()


def test_the_fence_has_the_scenario_zones_themselves(tmp_path):
    s = Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}, no_fly=[
        {"center_m": [1400.0, 2500.0], "radius_m": 100.0, "margin_m": 30.0},
        {"polygon_m": [[200.0, 2600.0], [400.0, 2600.0], [300.0, 2800.0]]}])
    p = plan_mission(s, "local", 0)
    result = export.export_mission(p, tmp_path, "qgc-plan")
    data = json.loads((tmp_path / "uav1.plan").read_text())
    [circle] = data["geoFence"]["circles"]
    assert circle["circle"]["radius"] == pytest.approx(100.0) and not circle["inclusion"]  # not grown by the margin
    assert [len(poly["polygon"]) for poly in data["geoFence"]["polygons"] if not poly["inclusion"]] == [3]
    assert len(result.missions[0].exclusion_circles) == 1


def test_a_mission_leg_into_the_fence_is_refused(plan):
    crossed = _crossed(plan)
    with pytest.raises(InputError, match=r"mission: UAV 1 leg \d+: enters exclusion zone #1 of the fence"):
        export.flight_missions(crossed)
