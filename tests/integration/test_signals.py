"""Signals from outside, as systemd, Docker, a CI runner or a closing terminal send them (docs/reliability.md).

* SIGTERM, SIGHUP, and SIGINT to a ``fly`` whose parent left SIGINT ignored (a job started with ``&`` from a
  script), at mid-mission: both vehicles land, report.json and jobs.csv are written, exit 128 + the signal;
* SIGKILL of ``view --rerun serve``, ``sweep --workers 2`` and ``pareto --workers 2``: none of their child
  processes is left 5 s later; SIGTERM ends a busy ``sweep --workers 2`` without waiting for its cells.

The flights run in real time at x10 (at ``--speedup max`` the mission is over before a signal can land in it; at x20
the bridge's 5 mission-second step timeouts are 0.25 wall s, too short on a loaded machine).
Every wait is bounded; the bounds hold on a loaded 2-core machine.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time

import psutil
import pytest

pytestmark = pytest.mark.integration

FLY_SIGNALS = [
    pytest.param(signal.SIGTERM, False, 143, id="SIGTERM"),
    pytest.param(signal.SIGHUP, False, 129, id="SIGHUP"),
    pytest.param(signal.SIGINT, True, 130, id="SIGINT-ignored-by-parent"),
]


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # what a shell does to a job it starts with `&`


def _mecflight(args, ignore_sigint=False, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mecflight", *args], text=True,
                            env={**os.environ, "COLUMNS": "200"}, preexec_fn=_ignore_sigint if ignore_sigint else None,
                            **kwargs)


def _read_until(proc: subprocess.Popen, stream, pattern: str, timeout_s: float) -> str:
    """Lines of ``stream`` up to the first matching ``pattern`` (a regex); fails on EOF or timeout."""
    deadline, seen = time.monotonic() + timeout_s, ""
    while not re.search(pattern, seen):
        assert time.monotonic() < deadline, seen[-2000:]
        line = stream.readline()
        if not line:
            proc.wait(10)
            other = proc.stdout.read() if proc.stdout is not None and proc.stdout is not stream else ""
            pytest.fail(f"exited early with {proc.returncode}: {seen[-2000:]}{other[-2000:]}")
        seen += line
    return seen


def _finish(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(10)


def _alive(pids) -> list[int]:
    out = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.NoSuchProcess:
            pass
    return out


def _gone_within(pids, timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while _alive(pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return _alive(pids)


@pytest.mark.wallclock
@pytest.mark.parametrize("sig, ignore_sigint, code", FLY_SIGNALS)
def test_signal_mid_mission_lands_both_and_writes_the_report(tmp_path, port_offset, sig, ignore_sigint, code):
    out = tmp_path / "flight"
    proc = _mecflight(["fly", "--method", "local", "--speedup", "10", "--out", str(out),
                       "--sitl-port-offset", str(port_offset)], ignore_sigint,
                      stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        # status lines every 5 mission s name the slot being flown (2 s slots): signal at slot 4 or just after
        seen = _read_until(proc, proc.stderr, r"status — uav0 slot ([4-9]|1\d)\b", 180)
        proc.send_signal(sig)
        _, rest = proc.communicate(timeout=120)
    finally:
        _finish(proc)
    log = seen + rest
    assert proc.returncode == code, log[-3000:]
    assert "Traceback" not in log
    assert f"{signal.Signals(sig).name}: landing the vehicles" in log
    data = json.loads((out / "report.json").read_text())
    assert data["interrupted"] is True
    for u in data["uavs"]:
        events = [e["event"] for e in u["events"]]
        assert "land: commanded on abort" in events and "landed: after the interrupt" in events, events
        assert u["landed"] is True
    with (out / "jobs.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == data["jobs"]["total"] > 0
    assert data["jobs"]["done_local"] + data["jobs"]["done_uav"] > 0  # the flight had done work before the signal
    for u in data["uavs"]:
        assert (out / u["tlog"]).stat().st_size > 0


@pytest.mark.wallclock
def test_a_second_signal_skips_the_landing_wait_and_still_writes_the_report(tmp_path, port_offset):
    out = tmp_path / "flight"
    proc = _mecflight(["fly", "--method", "local", "--speedup", "10", "--out", str(out),
                       "--sitl-port-offset", str(port_offset)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        seen = _read_until(proc, proc.stderr, r"status — uav0 slot (9|1\d)\b", 180)
        proc.send_signal(signal.SIGTERM)
        seen += _read_until(proc, proc.stderr, r"uav1: land — commanded on abort", 60)  # both commanded, descending
        proc.send_signal(signal.SIGTERM)
        _, rest = proc.communicate(timeout=60)
    finally:
        _finish(proc)
    log = seen + rest
    assert proc.returncode == 143, log[-3000:]
    assert "SIGTERM: not waiting for the landing" in log
    data = json.loads((out / "report.json").read_text())
    assert data["interrupted"] is True
    for u in data["uavs"]:
        events = [e["event"] for e in u["events"]]
        assert "landing: not waited for (second signal)" in events, events
        assert u["landed"] is False  # 100 m up: a landing takes ≈ 36 mission s, the second signal came well before
    assert (out / "jobs.csv").stat().st_size > 0


@pytest.mark.xdist_group("rerun_default_port")  # serve takes rerun's default port when free
def test_sigkill_of_view_serve_leaves_no_process(tmp_path):
    from planner.plan import write_plan
    from mecflight.planning import plan as plan_mission

    plan = tmp_path / "plan.json"
    write_plan(plan_mission(None, "local", 0), plan)
    proc = _mecflight(["view", str(plan), "--rerun", "serve"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    children: list[int] = []
    try:
        _read_until(proc, proc.stdout, r"(?m)^serving", 120)
        children = [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
        assert children, "view --rerun serve started no server process"
        proc.kill()
        proc.wait(10)
        assert _gone_within(children, 5.0) == []
    finally:
        _finish(proc)
        for pid in _alive(children):  # do not leave a server holding its ports for later tests
            psutil.Process(pid).kill()


def _busy_children(proc: subprocess.Popen, n: int, timeout_s: float, cpu_s: float = 0.5) -> list[int]:
    """Pids of ``proc``'s descendants once ``n`` of them used ``cpu_s`` of CPU (pool workers at work)."""
    deadline = time.monotonic() + timeout_s
    parent = psutil.Process(proc.pid)
    while True:
        assert proc.poll() is None, "exited before its workers were busy"
        assert time.monotonic() < deadline, "the workers never got busy"
        kids = parent.children(recursive=True)
        busy = [k for k in kids if _cpu_s(k) > cpu_s]
        if len(busy) >= n:
            return [k.pid for k in kids]
        time.sleep(0.2)


def _cpu_s(p: psutil.Process) -> float:
    try:
        t = p.cpu_times()
        return t.user + t.system
    except psutil.NoSuchProcess:
        return 0.0


# Two cells of 1500 users: ≈ 7 s of planning each on an idle core (150 users took 15 s before the planner's
# speed-ups, 0.6 s after), so both are mid-cell when the signal comes.
SWEEP = ["sweep", "users", "--values", "1500", "--seeds", "2", "--methods", "jtoratc", "--workers", "2", "--fresh"]
PARETO = ["pareto", "--points", "8", "--workers", "2", "--fresh"]


@pytest.mark.parametrize("args", [SWEEP, PARETO], ids=["sweep", "pareto"])
def test_sigkill_of_a_worker_pool_command_leaves_no_process(tmp_path, args):
    proc = _mecflight([*args, "--out", str(tmp_path / "out")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        children = _busy_children(proc, 2, 180)
        proc.kill()
        proc.wait(10)
        assert _gone_within(children, 5.0) == []
    finally:
        _finish(proc)


def test_sigterm_ends_a_busy_sweep_without_waiting_for_its_cells(tmp_path):
    proc = _mecflight([*SWEEP, "--out", str(tmp_path / "out")], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        children = _busy_children(proc, 2, 180, cpu_s=3.0)  # past the imports (≈ 1.5 s), inside the plans
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        took_s = time.monotonic() - t0
    finally:
        _finish(proc)
    assert proc.returncode == 143, err[-2000:]
    assert "Traceback" not in err
    assert took_s < 8, took_s  # a cell has ≥ 10 s of CPU left: waiting for it would show
    assert _gone_within(children, 5.0) == []
