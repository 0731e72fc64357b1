"""SIGKILL of `mecflight fly` five times in one mission, each followed by `fly --resume DIR`.

Both vehicles are one `mecflight sitl` process of their own (it outlives every controller). With PX4's default
COM_OBL_RC_ACT = 5 (Hold) each vehicle holds (AUTO.LOITER) COM_OF_LOSS_T = 1 s after the last setpoint, through
the gap, until the next controller takes OFFBOARD back. The mission completes, both land, every task has exactly
one terminal state in the journal, and the report counts the gap."""

from __future__ import annotations

import csv
import json
import random
import signal
import subprocess
import time

import pytest

from planner.scenario import Scenario
from tests.support.processes import StderrLines, kill_all, mecflight_process, stop_process

pytestmark = [pytest.mark.integration, pytest.mark.wallclock, pytest.mark.timeout(300)]

SPEEDUP = 10.0
KILLS = 5
TERMINAL = {"done_local", "done_uav", "missed_deadline"}


def test_five_sigkills_each_resumed_complete_the_mission(tmp_path, port_offset):
    # 300 s of timeline at x10 (30 s wall), 40 m up: room for five gaps of a few wall seconds each.
    scenario = tmp_path / "s.toml"
    scenario.write_text(Scenario().replace(time={"horizon_s": 300.0, "n_slots": 150}, uav={"altitude_m": 40.0},
                                           users={"task_probability": 0.3}).to_toml())
    out = tmp_path / "f"
    rng = random.Random(25)
    waits_s = [rng.uniform(0.3, 1.5) for _ in range(KILLS)]  # wall s after the controller follows: 3-15 mission s
    sitl = mecflight_process("sitl", "--scenario", str(scenario), "--speedup", str(SPEEDUP), "--port-offset",
                      str(port_offset), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    StderrLines(sitl)
    urls = [f"udpin://127.0.0.1:{14540 + i + port_offset}" for i in (0, 1)]
    procs, killed_at = [], []
    t_start = time.monotonic()
    try:
        fly = mecflight_process("fly", str(scenario), "--method", "local", "--speedup", str(SPEEDUP), "--out", str(out),
                         "--connect", *urls, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(fly)
        StderrLines(fly).until(r"uav\d: mission — slot 0", 2, 120)
        for k in range(KILLS):
            time.sleep(waits_s[k])
            fly.kill()
            fly.wait(10)
            killed_at.append(time.monotonic())
            fly = mecflight_process("fly", "--resume", str(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            procs.append(fly)
            lines = StderrLines(fly)
            if k < KILLS - 1:
                lines.until(r"uav\d: (resumed — the timeline goes on|landed)", 2, 60)
        stdout, _ = fly.communicate(timeout=120)
        lines.join(10)
        log = "".join(lines.seen)
        assert fly.returncode == 0, log[-3000:] + stdout[-2000:]
    finally:
        kill_all(procs)
        stop_process(sitl, signal.SIGINT, wait_s=15)
    wall_s = time.monotonic() - t_start
    data = json.loads((out / "report.json").read_text())
    run = json.loads((out / "run.json").read_text())
    assert run["finished"] and len(run["segments"]) == KILLS + 1
    assert all(u["landed"] and not u["lost"] for u in data["uavs"]), data["uavs"]
    resume = data["resume"]
    # The last kill may come after the timeline's end, while the vehicles land by the controller's end action.
    assert resume["segment"] == KILLS, resume
    assert all(v["action"] in ("taken back", "landed, mission over") for v in resume["vehicles"]), resume
    # The journal, compacted at the end: one terminal row per task, and the same count in the report.
    with (out / "jobs.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == data["jobs"]["total"] == len({r["task_id"] for r in rows}) > 0
    assert {r["state"] for r in rows} <= TERMINAL and data["jobs"]["lost"] == 0
    resumed = [r for r in rows if r["routed_by"] == "resume"]
    assert resumed, "the gaps left tasks to re-run"
    assert data["realized"]["objective"] is not None
    for u in data["uavs"]:
        assert u["flown_energy_j"] is not None and u["flown_energy_j"] > 0  # the battery counter through every gap
    gap = resume["gap_s"]
    assert gap is not None and gap > 0
    print(json.dumps(resume))
    print(f"{KILLS} kills in {wall_s:.1f} s wall; last gap {gap:.1f} mission s; {len(resumed)} tasks re-run after "
          f"the last kill, {data['jobs']}; realised objective {data['realized']['objective']:.6g}, "
          f"planned {data['planned']['objective']:.6g}")
