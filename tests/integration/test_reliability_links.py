"""Link faults: lossy links and a blackout the autopilot's failsafe rides out (in virtual time, through the fault
proxy on the in-process network), a vehicle process killed (real time, loopback UDP).

Every flight is a short mission (10 slots at 20 m, 20 s or 40 s): a fault, its detection and the recovery take a
few mission seconds, so a longer mission would only repeat the slots around them.

Ports come from the ``port_offset`` allocator (with link faults the built-in SITL sits 20 ports above the bridge,
see ``mecflight.flying.PROXY_PORT_SHIFT``, inside the offset's 40). Every wait is bounded: fly() bounds each step, subprocesses run under
a timeout, each test under pytest-timeout.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from planner.plan import write_plan
from planner.scenario import Scenario

from mecflight.planning import plan as plan_mission
from mecflight.flying import fly
from tests.support.processes import stop_process

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

SPEEDUP = 10.0  # the killed-process test: the vehicles run in their own processes, on the wall clock
KILL_AT_S = 12.0  # mission s after slot 0: link down 3 s later, lost 7 s after that, 18 s of mission left


def _quiet_dispatch(line: str) -> None:
    pass


def _short(horizon_s: float) -> Scenario:
    """10 slots at 20 m, 5 m/s minimum speed: take-off and landing are short too."""
    return Scenario().replace(time={"horizon_s": horizon_s, "n_slots": 10}, uav={"altitude_m": 20.0, "speed_min_m_s": 5.0})


def test_lossy_jittery_links_complete_a_mission(tmp_path, port_offset):
    """10 % loss and 30 ms jitter (mission time) on both links, both directions, take-off to landing."""
    report = fly(plan_mission(_short(20.0), "local", 0), speedup="max", out_dir=tmp_path, sitl_port_offset=port_offset,
                 link_faults="loss=0.1,jitter_ms=30,seed=3", say=_quiet_dispatch)
    data = report.data
    assert data["error"] is None and report.ok
    assert data["jobs"]["lost"] == 0 and data["jobs"]["total"] > 0
    for u, proxy in zip(data["uavs"], data["link"]["proxies"]):
        assert u["landed"] and not u["lost"]
        assert u["slots_tracked"] == 10 and u["tracking_rms_m"] <= 1.0, u
        assert not any(g["gave_up"] for g in u["link_gaps"])
        for direction in ("up", "down"):  # about a tenth of each direction's datagrams dropped
            sent = proxy["forwarded"][direction] + proxy["dropped"][direction]
            assert 0.06 < proxy["dropped"][direction] / sent < 0.14, proxy
    assert json.loads((tmp_path / "report.json").read_text())["link"]["faults"]["loss"] == 0.1


@pytest.mark.parametrize("personality, hold", [("px4", "AUTO.LOITER"), ("ardupilot", "LOITER")])
def test_blackout_to_one_uav_holds_resumes_and_shows_the_gap(tmp_path, personality, hold, port_offset):
    """3.5 s of silence both ways to UAV 1 from mission t = 5 s: it holds (COM_OF_LOSS_T / GUID_TIMEOUT 1 s),
    the bridge takes OFFBOARD / GUIDED back; the ArduPilot run is also signed end to end, through the proxy."""
    report = fly(plan_mission(_short(20.0), "local", 0), speedup="max", out_dir=tmp_path, sitl_port_offset=port_offset,
                 personality=personality, link_faults="blackout=5s+3.5s,uav=1", say=_quiet_dispatch,
                 signing_key=bytes(range(32)) if personality == "ardupilot" else None)
    data = report.data
    assert data["error"] is None and report.ok and data["jobs"]["lost"] == 0
    steady, hit = data["uavs"]
    assert steady["link_gaps"] == [] and steady["resumes"] == 0 and steady["tracking_rms_m"] <= 0.5
    assert hit["landed"] and not hit["lost"] and hit["resumes"] == 1
    [gap] = hit["link_gaps"]
    assert gap["start_s"] == pytest.approx(5.0, abs=0.3) and gap["duration_s"] == pytest.approx(3.5, abs=0.4)
    assert gap["mode_on_return"] == hold  # the SITL's own offboard-loss failsafe
    assert gap["detected_s"] == pytest.approx(5.0 + 3.0, abs=0.4) and gap["resumed"] and not gap["gave_up"]
    assert gap["resumed_s"] - gap["end_s"] < 3.0
    events = [e["event"] for e in hit["events"]]
    for step in ("link down", "link back", "failsafe", "resumed"):
        assert any(e.startswith(step) for e in events), events
    assert hit["slots_tracked"] == 10 and hit["timeline_setpoints"] == data["setpoints"]["samples"]
    dropped = data["link"]["proxies"][1]["dropped"]
    assert dropped["up"] > 0 and dropped["down"] > 0 and data["link"]["proxies"][0]["dropped"] == {"up": 0, "down": 0}


def _sitl(instance: int, offset: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mecflight", "sitl", "--instance", str(instance), "--port-offset", str(offset),
                             "--speedup", str(SPEEDUP)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.wallclock
def test_killed_vehicle_process_is_detected_rerouted_and_the_other_lands(tmp_path, port_offset):
    """Two `mecflight sitl --instance I` processes; SIGKILL one 12 mission s into a 40 s mission."""
    offset = port_offset
    plan = plan_mission(_short(40.0), "jtoratc", 0)  # offloads to both UAVs in every slot: the victim's tasks get rerouted
    write_plan(plan, tmp_path / "plan.json")
    procs = [_sitl(i, offset) for i in range(2)]
    fly_proc = None
    try:
        for p in procs:
            assert p.stdout.readline().startswith("sitl: sysid"), p.stderr.read() if p.poll() is not None else ""
        urls = [f"udpin://127.0.0.1:{14540 + i + offset}" for i in range(2)]
        out = tmp_path / "flight"
        fly_proc = subprocess.Popen([sys.executable, "-m", "mecflight", "fly", str(tmp_path / "plan.json"), "--connect",
                                     *urls, "--speedup", str(SPEEDUP), "--out", str(out)],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    env={**os.environ, "COLUMNS": "200"})  # progress lines unwrapped
        # The mission's slot 0 is logged as "mission" on stderr; kill 1.2 wall s (12 mission s) after it.
        deadline, seen = time.monotonic() + 60, ""
        for line in fly_proc.stderr:
            seen += line
            if "mission" in line and "slot 0" in line:
                break
            assert time.monotonic() < deadline, "the mission did not start: " + seen[-2000:]
        else:
            pytest.fail("fly exited before the mission started: " + seen[-2000:])
        time.sleep(KILL_AT_S / SPEEDUP)
        os.kill(procs[1].pid, signal.SIGKILL)  # only the process this test started
        _, err = fly_proc.communicate(timeout=90)
        assert fly_proc.returncode == 1, err[-2000:]  # a lost vehicle fails the run, cleanly
        assert "Traceback" not in err
    finally:
        if fly_proc is not None and fly_proc.poll() is None:
            fly_proc.kill()
            fly_proc.wait(10)
        for p in procs:
            stop_process(p)
    data = json.loads((out / "report.json").read_text())
    survivor, victim = data["uavs"]
    assert survivor["landed"] and not survivor["lost"] and survivor["slots_tracked"] == 10
    assert victim["lost"] and not victim["landed"]
    [gap] = victim["link_gaps"]
    assert gap["gave_up"] and gap["end_s"] is None
    # Killed ~12 mission s after slot 0: the link is declared down 3 s after the last message (± loop tolerance),
    # and given up at give_up_s (10 s).
    assert gap["start_s"] == pytest.approx(KILL_AT_S, abs=3.0)
    assert gap["detected_s"] - gap["start_s"] == pytest.approx(3.0, abs=0.3)
    lost_t = next(e["t_s"] for e in victim["events"] if e["event"].startswith("lost"))
    down_t = next(e["t_s"] for e in victim["events"] if e["event"].startswith("link down"))
    assert lost_t - down_t == pytest.approx(7.0, abs=0.3)
    assert data["jobs"]["rerouted"] > 0 and data["jobs"]["lost"] == 0
