"""A vehicle that landed while no controller flew it: reported, not relaunched without `--relaunch`; with it, armed,
taken off and put back on the timeline.

Both vehicles are one `mecflight sitl` process with COM_OBL_RC_ACT = 4 (Land): COM_OF_LOSS_T = 1 s after the
SIGKILLed controller's last setpoint each one lands by itself, so the resumed controller finds it landing or
down."""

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

SPEEDUP = 10.0


@pytest.mark.parametrize("relaunch", [False, True], ids=["reported", "relaunched"])
def test_a_vehicle_that_landed_in_the_gap(tmp_path, port_offset, relaunch):
    scenario = tmp_path / "s.toml"
    # 120 s of slots at x10: room for the new controller's 5-9 s wall (50-90 mission s) to start on a loaded machine
    scenario.write_text(Scenario().replace(time={"horizon_s": 120.0, "n_slots": 60}, uav={"altitude_m": 20.0},
                                           users={"task_probability": 0.3}).to_toml())
    out = tmp_path / "f"
    wait_s = random.Random(27).uniform(0.3, 1.0)  # wall s after slot 0: 3-10 mission s
    sitl = mecflight_process("sitl", "--scenario", str(scenario), "--speedup", str(SPEEDUP), "--port-offset", str(port_offset),
                      "--param", "COM_OBL_RC_ACT=4", stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    StderrLines(sitl)
    urls = [f"udpin://127.0.0.1:{14540 + i + port_offset}" for i in (0, 1)]
    procs = []
    try:
        fly = mecflight_process("fly", str(scenario), "--method", "local", "--speedup", str(SPEEDUP), "--out", str(out),
                         "--connect", *urls, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(fly)
        StderrLines(fly).until(r"uav\d: mission — slot 0", 2, 120)
        time.sleep(wait_s)
        fly.kill()
        fly.wait(10)
        fly = mecflight_process("fly", "--resume", str(out), *(["--relaunch"] if relaunch else []), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
        procs.append(fly)
        stdout, log = fly.communicate(timeout=150)
    finally:
        kill_all(procs)
        stop_process(sitl, signal.SIGINT, wait_s=15)
    data = json.loads((out / "report.json").read_text())
    resume = data["resume"]
    assert json.loads((out / "run.json").read_text())["finished"]
    assert all(u["landed"] for u in data["uavs"]), data["uavs"]
    for v in resume["vehicles"]:
        assert v["mode"] in ("AUTO.LAND", "AUTO.LOITER") or not v["armed"], resume  # landing by its failsafe, or down
    with (out / "jobs.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == data["jobs"]["total"] == len({r["task_id"] for r in rows}) > 0  # one row per task
    assert {r["state"] for r in rows} <= TERMINAL and data["jobs"]["lost"] == 0
    if relaunch:
        assert fly.returncode == 0, log[-3000:] + stdout[-2000:]
        assert [v["action"] for v in resume["vehicles"]] == ["relaunched"] * 2, resume
        assert len(re.findall(r"uav\d: resumed — the timeline goes on at sample \d+", log)) == 2, log[-3000:]
        assert all(not u["lost"] and u["slots_tracked"] > 0 for u in data["uavs"]), data["uavs"]
    else:
        assert fly.returncode == 1, log[-3000:] + stdout[-2000:]
        assert len(re.findall(r"uav\d: not relaunched — on the ground; its tasks go elsewhere", log)) == 2, log
        for u in data["uavs"]:  # down, out of the mission (its tasks went to the users' devices), and why
            assert u["lost"] and u["error"] == "landed while no controller flew it; not relaunched (fly --resume " \
                "DIR --relaunch)", u
        assert {v["action"] for v in resume["vehicles"]} <= {"on the ground", "landed by its failsafe"}, resume
        assert {r["where"] for r in rows if r["routed_by"] == "resume"} <= {"local"}
    print(f"relaunch={relaunch}: exit {fly.returncode}; gap {resume['gap_s']} mission s; "
          f"{[v['action'] for v in resume['vehicles']]}; {data['jobs']}")
