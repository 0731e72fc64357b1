"""End to end: the default scenario flown on the built-in SITL, both personalities, both backends.

The flights that check behaviour run in virtual time (``--speedup max``): deterministic and independent of the
machine's load, so their limits are tight. One real-time flight per personality and backend (x10 pymavlink, x5
MAVSDK) checks real timing on loopback, with limits measured with two busy-loop processes beside them on 2 cores
(docs/flying.md); they fly a short plan (10 slots of 2 s at 20 m), since what they check (the clock check, the
setpoint rate on the wall clock, take-off, landing, the tlog) does not grow with the mission. Ports come from the
``port_offset`` allocator (tests/integration/conftest.py).
Every wait is bounded: fly() bounds each step, subprocesses run under a timeout.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from planner.plan import write_plan
from planner.scenario import Scenario

from mecflight.planning import plan as plan_mission
from mecflight.flying import fly
from tests.support.processes import stop_process

pytestmark = pytest.mark.integration

SPEEDUP = 10.0  # the real-time flights (built-in SITL in-process, or in its own process behind --connect)
# Real-time limits that hold on a loaded machine. Measured with two busy-loop processes beside the flight on 2 cores
# already shared with other work (load average 4-6): x10 pymavlink tracked at 0.4-8.4 m RMS (35 m max), MAVSDK at
# x5 at 2.8-3.1 m (at x10 16 m: its C++ threads share the GIL with the in-process SITL). Tracking accuracy itself is
# checked in virtual time (0.5 m); these flights check real timing: the clock check, rates, landing.
REALTIME_RMS_M = 20.0
MAVSDK_SPEEDUP = 5.0


def without_wall_clock(report: dict) -> dict:
    """A report without its wall-clock fields (how long it took, when it was flown) and paths."""
    out = json.loads(json.dumps(report))
    for key in ("wall_s", "unix_epoch_us"):
        out["clock"].pop(key)
    for u in out["uavs"]:
        u.pop("tlog")
    return out


def tlog_records(path: Path, unix_epoch_us: int) -> list[tuple[int, bytes]]:
    """(mission µs, frame) of every record: a tlog stamp is the clock's Unix epoch + mission time."""
    data, out, i = path.read_bytes(), [], 0
    while i < len(data):
        stamp, head = int.from_bytes(data[i:i + 8], "big"), data[i + 8:i + 11]
        assert head[0] == 0xFD  # MAVLink 2 only
        n = 12 + head[1] + (13 if head[2] & 1 else 0)
        out.append((stamp - unix_epoch_us, data[i + 8:i + 8 + n]))
        i += 8 + n
    return out


def _tlog_counts(path: Path) -> dict[str, int]:
    log = mavutil.mavlink_connection(str(path))
    counts: dict[str, int] = {}
    while (m := log.recv_match()) is not None:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    return counts


def short_plan():
    """10 slots of 2 s at 20 m (5 m/s minimum speed): take-off to landing in about 60 mission s."""
    scenario = Scenario().replace(time={"horizon_s": 20.0, "n_slots": 10}, uav={"altitude_m": 20.0, "speed_min_m_s": 5.0})
    return plan_mission(scenario, "local", 0)


def _check_flight(data: dict, out: Path, backend: str, rms_m: float = REALTIME_RMS_M, slots: int = 50) -> None:
    virtual = data["speedup"] == "max"
    assert data["error"] is None and not data["interrupted"]
    assert data["schema"] == "mecflight.flight/1" and data["planned"]["objective"] is not None
    assert data["clock"]["kind"] == ("virtual" if virtual else "wall")
    assert data["clock"]["setpoint_timing"] == ("mission" if virtual else "wall")
    for u in data["uavs"]:
        assert u["landed"] and not u["lost"], u
        assert u["slots_tracked"] == slots
        assert u["tracking_rms_m"] <= rms_m and u["tracking_max_m"] is not None, u
        # Virtual time: every setpoint goes out on its mission-time tick.
        assert u["setpoint_rate_hz"] == pytest.approx(20.0, rel=1e-6 if virtual else 0.05)
        if virtual:
            assert u["setpoint_jitter_p99_ms"] < 1e-3 and u["clock_rate"] == pytest.approx(1.0, abs=1e-3)
        # On the wall clock a loaded machine makes the SITL's physics lag and catch up, which costs energy the plan
        # does not price (measured: 5.1 % over at load 5); in virtual time nothing lags.
        assert u["flown_energy_j"] == pytest.approx(u["planned_energy_j"], rel=0.05 if virtual else 0.10)
        counts = _tlog_counts(out / u["tlog"])
        assert u["timeline_setpoints"] == data["setpoints"]["samples"]
        if backend == "pymavlink":
            assert counts["SET_POSITION_TARGET_LOCAL_NED"] == u["setpoints_sent"]
        else:  # MAVSDK re-sends the last setpoint on its own timer
            assert counts["SET_POSITION_TARGET_LOCAL_NED"] >= u["setpoints_sent"]
        # the telemetry is recorded through the whole flight: ≥ 10 Hz of positions, ≥ 0.6 Hz of heartbeats
        mission_s = data["clock"]["mission_s"]
        assert counts["LOCAL_POSITION_NED"] > 10 * mission_s and counts["HEARTBEAT"] > 0.6 * mission_s, counts
        assert counts["COMMAND_ACK"] >= 4


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_default_scenario_on_builtin_sitl(tmp_path, personality, port_offset):
    """The default scenario's whole mission, in virtual time: tracking within 0.5 m, every setpoint on its tick."""
    report = fly(None, method="local", speedup="max", out_dir=tmp_path, personality=personality,
                 sitl_port_offset=port_offset)
    assert report.ok
    assert json.loads((tmp_path / "report.json").read_text()) == report.data
    assert all(u["autopilot"] == personality for u in report.data["uavs"])
    _check_flight(report.data, tmp_path, "pymavlink", rms_m=0.5)


# One wall-clock flight per backend: the personality changes no timing (ArduPilot flies in virtual time above).
@pytest.mark.wallclock
@pytest.mark.parametrize("personality, backend, speedup", [
    ("px4", "pymavlink", SPEEDUP),
    # MAVSDK's calls go through a thread pool and its own threads share the GIL with the in-process SITL, whose
    # physics then lags in bursts on a loaded machine.
    pytest.param("px4", "mavsdk", MAVSDK_SPEEDUP, marks=pytest.mark.isolated),  # MAVSDK's native core in-process
])
def test_real_time_flight_on_builtin_sitl(tmp_path, personality, backend, speedup, port_offset):
    """Real timing on loopback UDP, one flight per personality and backend: the wall clock's rates, the clock
    check, take-off and landing (the short plan: the mission's length adds nothing to these)."""
    report = fly(short_plan(), speedup=speedup, out_dir=tmp_path, backend=backend, personality=personality,
                 sitl_port_offset=port_offset, say=lambda line: None)
    assert report.ok
    assert json.loads((tmp_path / "report.json").read_text()) == report.data
    assert all(u["autopilot"] == personality for u in report.data["uavs"])
    assert report.data["speedup"] == speedup
    _check_flight(report.data, tmp_path, backend, slots=10)


def _run(args: list[str], timeout: float, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mecflight", *args], capture_output=True, text=True, timeout=timeout, **kw)


def test_cli_fly_in_virtual_time_twice_gives_the_same_flight(tmp_path):
    """Two processes (different hash seeds), same inputs: same report, jobs.csv and tlogs (mission-time stamps)."""
    runs = []
    for name in ("a", "b"):
        out = tmp_path / name
        proc = _run(["fly", "--speedup", "max", "--out", str(out)], 180)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "in virtual time" in proc.stderr and "landed" in proc.stderr and "rms m" in proc.stdout
        assert "mission ms" in proc.stdout
        runs.append(out)
    a, b = (json.loads((out / "report.json").read_text()) for out in runs)
    _check_flight(a, runs[0], "pymavlink", rms_m=0.5)
    assert without_wall_clock(a) == without_wall_clock(b)
    assert (runs[0] / "jobs.csv").read_bytes() == (runs[1] / "jobs.csv").read_bytes()
    for u in a["uavs"]:
        ta, tb = (tlog_records(out / u["tlog"], d["clock"]["unix_epoch_us"]) for out, d in zip(runs, (a, b)))
        assert len(ta) > 5_000 and ta == tb  # some 60 frames a mission second, each the same in both


def _start_sitl(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mecflight", "sitl", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)


@pytest.mark.wallclock
def test_external_sitl_with_displaced_homes(tmp_path, port_offset):
    """The vehicles' homes are 20-40 m from where the plan expects them: measured, not assumed (the short plan)."""
    plan = short_plan()
    write_plan(plan, tmp_path / "plan.json")
    displaced = plan.scenario.replace(uav={"start_pos_m": [[825.0, 1185.0], [1980.0, 1030.0]]})
    (tmp_path / "field.toml").write_text(displaced.to_toml())
    sitl = _start_sitl(["--scenario", str(tmp_path / "field.toml"), "--speedup", str(SPEEDUP),
                        "--port-offset", str(port_offset)])
    try:
        time.sleep(0.5)  # let it bind (the bridge waits for heartbeats anyway, bounded)
        urls = [f"udpin://127.0.0.1:{14540 + i + port_offset}" for i in range(2)]
        out = tmp_path / "flight"
        # the flag repeated, as users of docker, ssh or pytest write it
        proc = _run(["fly", str(tmp_path / "plan.json"), "--connect", urls[0], "--connect", urls[1],
                     "--speedup", str(SPEEDUP), "--out", str(out)], 180)
        assert proc.returncode == 0, proc.stderr[-2000:]
    finally:
        stop_process(sitl)
    data = json.loads((out / "report.json").read_text())
    homes = [u["home_area_m"][:2] for u in data["uavs"]]
    assert homes[0] == pytest.approx([825.0, 1185.0], abs=0.05) and homes[1] == pytest.approx([1980.0, 1030.0], abs=0.05)
    _check_flight(data, out, "pymavlink", slots=10)


def test_speedup_mismatch_is_refused(tmp_path, port_offset):
    sitl = _start_sitl(["--speedup", "5", "--port-offset", str(port_offset)])
    try:
        time.sleep(0.5)
        urls = [f"udpin://127.0.0.1:{14540 + i + port_offset}" for i in range(2)]
        proc = _run(["fly", "--method", "local", "--connect", *urls, "--speedup", "1", "--out", str(tmp_path)], 120)
    finally:
        stop_process(sitl)
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("--speedup: 1: uav") and "time_boot_ms" in last
    assert "Traceback" not in proc.stderr


@pytest.mark.wallclock
def test_ctrl_c_lands_the_vehicles(tmp_path, port_offset):
    out = tmp_path / "flight"
    proc = subprocess.Popen([sys.executable, "-m", "mecflight", "fly", "--method", "local", "--speedup", "10",
                             "--out", str(out), "--sitl-port-offset", str(port_offset)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "COLUMNS": "200"})
    try:
        deadline = time.monotonic() + 120
        seen = ""
        while "mission — slot 0" not in seen:  # progress lines go to stderr
            assert time.monotonic() < deadline, seen[-2000:]
            line = proc.stderr.readline()
            assert line, "fly exited early: " + seen[-2000:]
            seen += line
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == 130, rest[-2000:]
    data = json.loads((out / "report.json").read_text())
    assert data["interrupted"] is True
    for u in data["uavs"]:
        assert any(e["event"].startswith("land: commanded on abort") for e in u["events"]), u["events"]
        assert _tlog_counts(out / u["tlog"])["COMMAND_LONG"] >= 5
