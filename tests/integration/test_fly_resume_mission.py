"""SIGKILL of `mecflight fly --mode mission` (MAVLink 2 signed) at a seeded time, then `fly --resume DIR`.

The vehicles are one signed `mecflight sitl` process with NAV_DLL_ACT = 1 (Hold) after COM_DL_LOSS_T = 5 s: with
the controller dead they stop in AUTO.LOITER, the resumed controller verifies each one's mission by download,
takes it back into its mission at the timeline's waypoint and follows it to its landing. The resume reads the
signing key file run.json names (no --signing-key-file on its command line)."""

from __future__ import annotations

import csv
import json
import random
import re
import signal
import subprocess
import time

import pytest

from planner.scenario import Scenario
from mecflight.dispatch import JobState
from tests.support.processes import StderrLines, kill_all, mecflight_process, stop_process

TERMINAL = {s.value for s in JobState}

pytestmark = [pytest.mark.integration, pytest.mark.wallclock, pytest.mark.timeout(240)]

SPEEDUP = 5.0


def test_a_killed_mission_flight_resumes_held_vehicles_into_their_mission(tmp_path, port_offset):
    # 60 s of slots at x5: the new controller (5-10 s wall to start, connect and check the clock on a loaded
    # machine) takes the vehicles back half-way through or later
    scenario = tmp_path / "s.toml"
    scenario.write_text(Scenario().replace(time={"horizon_s": 60.0, "n_slots": 30}, uav={"altitude_m": 30.0},
                                           users={"task_probability": 0.3}).to_toml())
    key = tmp_path / "key.hex"
    key.write_text("5a" * 32 + "\n")
    out = tmp_path / "f"
    wait_s = random.Random(26).uniform(1.0, 3.0)  # wall s after both missions started: 5-15 mission s
    sitl = mecflight_process("sitl", "--scenario", str(scenario), "--speedup", str(SPEEDUP), "--port-offset", str(port_offset),
                      "--signing-key-file", str(key), "--param", "NAV_DLL_ACT=1", "--param", "COM_DL_LOSS_T=5",
                      stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    StderrLines(sitl)
    urls = [f"udpin://127.0.0.1:{14540 + i + port_offset}" for i in (0, 1)]
    procs = []
    try:
        fly = mecflight_process("fly", str(scenario), "--method", "local", "--speedup", str(SPEEDUP), "--out", str(out),
                         "--mode", "mission", "--signing-key-file", str(key), "--connect", *urls,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(fly)
        StderrLines(fly).until(r"uav\d: mission — started from item", 2, 120)
        time.sleep(wait_s)
        fly.kill()
        fly.wait(10)
        killed = time.monotonic()
        # twice COM_DL_LOSS_T of silence before the new controller can speak: on a fast machine its first HEARTBEAT
        # came within the 5 s (1 s wall), the vehicles never held, and were found still in AUTO.MISSION
        time.sleep(2 * 5.0 / SPEEDUP)
        fly = mecflight_process("fly", "--resume", str(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(fly)
        stdout, log = fly.communicate(timeout=150)
        assert fly.returncode == 0, log[-3000:] + stdout[-2000:]
    finally:
        kill_all(procs)
        stop_process(sitl, signal.SIGINT, wait_s=15)
    assert "MAVLink 2 signed" in log and "mission item" in log, log[-3000:]
    data = json.loads((out / "report.json").read_text())
    run = json.loads((out / "run.json").read_text())
    assert run["finished"] and run["mode"] == "mission" and len(run["segments"]) == 2
    assert run["signing_key_file"] == str(key) and "5a" * 32 not in (out / "run.json").read_text()
    assert all(u["landed"] and not u["lost"] for u in data["uavs"]), data["uavs"]
    resume = data["resume"]
    assert resume["segment"] == 1 and resume["gap_s"] is not None and resume["gap_s"] > 0, resume
    for v in resume["vehicles"]:
        assert v["mode"] == "AUTO.LOITER" and v["action"] == "taken back", resume  # NAV_DLL_ACT = 1 held it
    assert len(re.findall(r"uav\d: resumed — the mission goes on from item \d+", log)) == 2, log[-3000:]
    mission = data["mission"]
    last = len(mission["uavs"][0]["lateness_s"]) - 1
    for m, u in zip(mission["uavs"], data["uavs"]):
        assert m["upload"]["mission"] == "on the vehicle, verified"
        assert m["lateness_s"][0] is not None, m  # flown by the first controller
        # taken back into its mission, it flew it to the last boundary (the vehicle's MISSION_ITEM_REACHED; the
        # track's crossings after the resume can be null: a longer gap on a loaded machine, and the vehicle cuts
        # from where it held to the timeline's current item)
        assert any(e["event"].startswith(f"slot boundary: {last} passed") for e in u["events"]), u["events"][-5:]
    with (out / "jobs.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == data["jobs"]["total"] == len({r["task_id"] for r in rows}) > 0  # one row per task
    assert {r["state"] for r in rows} <= TERMINAL and data["jobs"]["lost"] == 0
    assert resume["tasks_done_before"] > 0 and any(r["routed_by"] == "resume" for r in rows)
    assert data["realized"]["objective"] is not None
    print(json.dumps(resume))
    print(f"killed {wait_s * SPEEDUP:.1f} mission s after the starts; resumed flight took "
          f"{time.monotonic() - killed:.1f} s wall; gap {resume['gap_s']:.1f} mission s; {data['jobs']}; mission "
          f"lateness p95 {mission['lateness_p95_s']} s; realised objective {data['realized']['objective']:.6g}, "
          f"planned {data['planned']['objective']:.6g}")
