"""Virtual time (``--speedup max``) does not care how busy the machine is, and is not held to 10 vehicles."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest

from planner.errors import InputError
from planner.scenario import Scenario

from mecflight.planning import plan as plan_mission
from mecflight.flying import fly

from .test_fly import tlog_records, without_wall_clock

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]


def _quiet(line: str) -> None:
    pass


def test_both_cores_busy_gives_the_same_flight(tmp_path):
    """A mission with lossy, jittery links, flown once as the machine is, once with both cores held by two spinning
    processes for the whole flight: the same report, jobs and tlogs. A short mission (10 slots at 20 m) has every
    phase a long one has (connect, take-off, the timeline, landing), and every frame of it is compared."""
    faults = "loss=0.05,jitter_ms=20,seed=7"
    plan = plan_mission(Scenario().replace(time={"horizon_s": 20.0, "n_slots": 10},
                                        uav={"altitude_m": 20.0, "speed_min_m_s": 5.0}), "local", 0)
    quiet = fly(plan, speedup="max", out_dir=tmp_path / "quiet", link_faults=faults, say=_quiet)
    spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        busy = fly(plan, speedup="max", out_dir=tmp_path / "busy", link_faults=faults, say=_quiet)
        assert all(p.poll() is None for p in spinners)  # they spun for the whole flight
    finally:
        for p in spinners:  # only the processes this test started, by PID
            p.kill()
            p.wait(10)
    assert quiet.ok and max(u["tracking_rms_m"] for u in quiet.data["uavs"]) <= 0.5
    assert sum(p["dropped"]["up"] for p in quiet.data["link"]["proxies"]) > 0
    assert without_wall_clock(busy.data) == without_wall_clock(quiet.data)
    assert (tmp_path / "quiet" / "jobs.csv").read_bytes() == (tmp_path / "busy" / "jobs.csv").read_bytes()
    for u in quiet.data["uavs"]:
        assert tlog_records(tmp_path / "quiet" / u["tlog"], quiet.data["clock"]["unix_epoch_us"]) == \
            tlog_records(tmp_path / "busy" / u["tlog"], busy.data["clock"]["unix_epoch_us"])


def test_more_than_ten_vehicles_in_virtual_time(tmp_path):
    """11 UAVs, the fewest that reach past instance 10 (whose API target on PX4's port layout is the GCS port): in
    virtual time the built-in SITL's ports go past PX4's layout, so UAV i is sysid i + 1 throughout."""
    plan = plan_mission(Scenario().replace(uav={"count": 11, "separation_min_m": 0.0, "speed_min_m_s": 5.0, "altitude_m": 20.0},
                                        time={"horizon_s": 20.0, "n_slots": 10}), "local", 0)
    report = fly(plan, speedup="max", out_dir=tmp_path, say=_quiet)
    assert report.ok, report.data["error"]
    uavs = report.data["uavs"]
    assert [u["sysid"] for u in uavs] == list(range(1, 12))
    assert uavs[10]["url"] == "udpin://127.0.0.1:21000"  # the wide layout's block of instance 10
    assert all(u["slots_tracked"] == 10 and u["tracking_rms_m"] <= 0.5 for u in uavs)


def test_too_many_vehicles_is_one_line(tmp_path):
    """255 UAVs would need sysid 255, the bridge's: refused before planning (a scenario, not a plan)."""
    s = Scenario()
    uav = dataclasses.replace(s.uav, count=255, separation_min_m=0.0,
                              start_pos_m=tuple((10.0 * (i % 200), 10.0 * (i // 200)) for i in range(255)))
    with pytest.raises(InputError, match="at most 254 UAVs in virtual time"):
        fly(dataclasses.replace(s, uav=uav), speedup="max", out_dir=tmp_path, say=_quiet)
