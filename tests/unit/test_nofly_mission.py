"""No-fly zones in the mission `fly --mode mission` uploads and `mecflight export` writes: the run-out past the last
slot stops short of a zone's margin, and a zone over a start point is one clean line, exit 2, nothing written."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner.keepout import point_clearance_m, segment_clearance_m
from planner.plan import write_plan
from planner.scenario import Scenario, load_scenario

from mecflight.export import NAV_LAND, flight_missions
from mecflight.frames import Geodetic, area_from_geodetic
from mecflight.planning import plan as plan_mission

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "nofly.toml"


@pytest.fixture(scope="module")
def zoned():
    return plan_mission(load_scenario(EXAMPLE), "jtoratc", 0)


def test_the_run_out_stops_short_of_the_zone_it_heads_for(zoned):
    sc = zoned.scenario
    origin = Geodetic.from_origin(sc.origin)
    runs = []
    for fm in flight_missions(zoned):
        land = fm.mission.mission[-1]
        assert land.command == NAV_LAND
        end = area_from_geodetic(origin, np.array([land.lat_deg]), np.array([land.lon_deg]),
                                 np.array([origin.alt_m]))[0, :2]
        path = np.asarray(fm.path_m)
        run, heading = end - path[-1], path[-1] - path[-2]
        assert np.dot(run, heading) / (np.linalg.norm(run) * np.linalg.norm(heading)) > 0.999  # along the last leg
        for z in sc.no_fly:  # the whole run-out, where the vehicle brakes, keeps the margin
            assert float(segment_clearance_m(z, path[-1], end)) >= z.margin_m
        runs.append((path[-1], heading / np.linalg.norm(heading), float(np.linalg.norm(run))))
    # UAV 2 ends heading for the strip: straight on for UAV 1's run-out length it would enter the strip's margin,
    # so its run-out is cut there (and is still long enough to pass the last boundary at speed)
    (_, _, full), (p2, u2, cut) = runs
    strip = sc.no_fly[1]
    assert point_clearance_m(strip, p2 + np.outer(np.arange(0.0, full), u2)).min() < strip.margin_m
    assert 30.0 < cut < full - 10.0


@pytest.fixture(scope="module")
def overlapping(tmp_path_factory):
    """A plan file whose scenario has a zone 10 m from UAV 1's start (inside its 20 m margin), as an edited or
    stale plan file would have; the scenario loader refuses such a zone, so it is written into the JSON."""
    base = tmp_path_factory.mktemp("overlap")
    plan = plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}), "local", 0)
    write_plan(plan, base / "plan.json")
    data = json.loads((base / "plan.json").read_text())
    data["scenario"]["no_fly"] = [{"center_m": [800.0, 1230.0], "radius_m": 20.0, "margin_m": 20.0}]
    (base / "overlap.json").write_text(json.dumps(data))
    (base / "overlap.toml").write_text("[[no_fly]]\ncenter_m = [800.0, 1230.0]\nradius_m = 20.0\n")
    return base


@pytest.mark.parametrize("args", [
    ["export", "overlap.json", "--out", "out"],
    ["export", "overlap.json", "--format", "wpl", "--out", "out"],
    ["fly", "overlap.json", "--mode", "mission", "--speedup", "max", "--out", "out"],
    ["fly", "overlap.toml", "--mode", "mission", "--speedup", "max", "--out", "out"],
])
def test_a_zone_over_a_start_is_one_line_and_nothing_is_written_or_uploaded(overlapping, args):
    p = subprocess.run([sys.executable, "-m", "mecflight", *args], capture_output=True, text=True,
                       cwd=overlapping, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr
    assert lines[0].startswith(f"{args[1]}: ") and "[[no_fly]] #1: covers UAV 1's start point (800, 1200)" in lines[0]
    assert "flying" not in p.stdout  # refused before a SITL starts: nothing to upload to
    assert not (overlapping / "out").exists()
