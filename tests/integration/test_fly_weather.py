"""`mecflight fly --world` with weather and sensors: wind, turbulence, a gust, GPS noise and a glitch, in virtual time.

20-slot missions at ``--speedup max`` (the in-process network: deterministic, independent of load).
"""

from __future__ import annotations

import json

import pytest

from planner.scenario import Scenario

from mecflight.flying import fly
from mecflight.planning import plan as plan_mission
from mecflight.report import FlightReport
from mecflight.world import (MAX_GLITCH_M, MAX_GPS_ERROR_M, MAX_GPS_VELOCITY_ERROR_M_S, MAX_TURBULENCE_M_S,
                              MAX_WIND_M_S, world_from_dict)
from tests.support.rrd import read_rrd

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

BREEZE = {"wind": {"speed_m_s": 8.0, "from_deg": 270.0}, "turbulence": {"intensity": "moderate", "seed": 2},
          "gps": {"noise_m": 0.5, "seed": 3}}


def _quiet(line: str) -> None:
    pass


@pytest.fixture(scope="module")
def plan():
    return plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}, users={"task_probability": 0.5}),
                        "jtoratc", 0)


def test_breeze_turbulence_and_gps_noise_fly_within_the_bounds_and_repeat_exactly(plan, tmp_path):
    """8 m/s + moderate turbulence + GPS σ 0.5 m: all land, true tracking RMS ≤ 2.5 m and max ≤ 8 m at slot
    boundaries, the setpoint speed check passes, and a second run gives the same report (virtual time)."""
    world = world_from_dict(BREEZE, source="breeze.toml")
    rrd = tmp_path / "air.rrd"
    runs = [fly(plan, speedup="max", out_dir=tmp_path / f"run{k}", world=world, say=_quiet,
                rerun=f"save:{rrd}" if k == 0 else None) for k in range(2)]
    data = runs[0].data
    assert runs[0].ok and data["setpoints"]["speed_check"]["ok"]
    assert all(u["landed"] and not u["lost"] for u in data["uavs"])
    for row in data["weather"]["uavs"]:
        assert row["tracking_true_rms_m"] <= 2.5 and row["tracking_true_max_m"] <= 8.0, row
        assert 5.0 < row["wind_mean_m_s"] < 11.0 and row["wind_max_m_s"] > row["wind_mean_m_s"]
        assert row["wind_mean_ned_m_s"][1] > 5.0  # from the west: the air moves east
        assert row["flown_energy_sitl_j"] > 0.0
    assert runs[1].data["weather"] == data["weather"]
    assert (tmp_path / "run0" / "jobs.csv").read_bytes() == (tmp_path / "run1" / "jobs.csv").read_bytes()
    saved = json.loads((tmp_path / "run0" / "report.json").read_text())
    assert FlightReport.from_json(saved).to_json() == saved
    # rerun: the true position beside the reported one, and the wind there, per UAV
    entities = read_rrd(rrd)
    for uav in (0, 1):
        true, wind, flown = (entities[f"world/uav/{uav}/{k}"] for k in ("true", "wind", "flown"))
        assert true.n_rows() > 100 and wind.n_rows() == true.n_rows() and flown.n_rows() > 100


def test_a_gust_a_gps_glitch_and_a_dropout_are_handled_as_an_autopilot_would(plan, tmp_path):
    """A 12 m/s gust; a 20 m glitch on UAV 0: the SITL's estimator has no innovation gate, so UAV 0 flies its plan
    on the shifted estimate, 20 m off in truth, and completes (the report shows it in the true tracking); a 6 s
    GPS dropout on UAV 1: without a position for 1 s the vehicle fails safe into Land, and the flight says so."""
    world = world_from_dict({"gust": [{"at_s": 6.0, "peak_m_s": 12.0, "duration_s": 4.0, "from_deg": 90.0}],
                             "gps_glitch": [{"uav": 0, "at_s": 10.0, "offset_m": 20.0}],
                             "gps_dropout": [{"uav": 1, "from_s": 30.0, "duration_s": 6.0}]}, source="gusty.toml")
    report = fly(plan, speedup="max", out_dir=tmp_path, world=world, say=_quiet)
    data = report.data
    glitched, dark = data["uavs"]
    assert glitched["landed"] and glitched["left_offboard"] is None
    glitch_row, dark_row = data["weather"]["uavs"]
    assert glitch_row["tracking_true_max_m"] == pytest.approx(20.0, abs=2.5)
    # what the vehicle reports jumps with the glitch, then the controller brings the estimate back onto the plan
    assert glitch_row["tracking_estimate_rms_m"] < 0.5 * glitch_row["tracking_true_rms_m"]
    assert glitch_row["wind_max_m_s"] == pytest.approx(12.0, abs=0.5)
    assert dark["left_offboard"] == "AUTO.LAND" and dark["landed"]  # PX4's answer to a lost position estimate
    [left] = [e["t_s"] for e in dark["events"] if e["event"].startswith("left offboard")]
    [start] = [e["t_s"] for e in dark["events"] if e["event"].startswith("mission: slot 0")]
    assert 31.0 <= left - start <= 32.0  # 30 s into the mission + COM_POS_FS_DELAY (1 s) + detection


def test_a_world_at_every_bound_flies_to_a_report(plan, tmp_path):
    """The world file's upper bounds all at once (wind, updraft, turbulence, a gust, GPS error, a glitch): the
    vehicles may fail, as they would, but the SITL keeps its telemetry within MAVLink's fields and the flight
    ends in a report (past the bounds, 50 m/s of wind in 50 m/s of turbulence packed a latitude past int32)."""
    world = world_from_dict({
        "wind": {"speed_m_s": MAX_WIND_M_S, "up_m_s": 10.0}, "turbulence": {"sigma_m_s": MAX_TURBULENCE_M_S},
        "gust": [{"at_s": 10.0, "peak_m_s": MAX_WIND_M_S, "duration_s": 3.0}],
        "gps": {"noise_m": MAX_GPS_ERROR_M, "bias_m": MAX_GPS_ERROR_M,
                "velocity_noise_m_s": MAX_GPS_VELOCITY_ERROR_M_S},
        "gps_glitch": [{"uav": 0, "at_s": 10.0, "offset_m": MAX_GLITCH_M}]}, source="storm.toml")
    report = fly(plan, speedup="max", out_dir=tmp_path / "storm", world=world, say=_quiet)
    saved = json.loads((tmp_path / "storm" / "report.json").read_text())
    assert saved["jobs"]["total"] == report.data["jobs"]["total"] > 0 and saved["jobs"]["lost"] == 0
    assert len(saved["uavs"]) == 2
