"""SIGKILL of `mecflight fly --mode mission` mid-mission: the vehicles (their own `mecflight sitl` processes) fly the
rest of the uploaded mission by themselves and land."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from planner.plan import write_plan
from planner.scenario import Scenario
from sitl.wire import px4_mode_name

from mecflight.export import flight_missions
from mecflight.planning import plan as plan_mission
from tests.support.processes import stop_process

pytestmark = [pytest.mark.integration, pytest.mark.wallclock, pytest.mark.timeout(240)]

SPEEDUP = 10.0


class Watcher(threading.Thread):
    """Listens on the vehicles' GCS port (both send there) and keeps what each sysid says, with wall times."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.rows: list[tuple[float, int, object]] = []
        self.stop = False

    def run(self) -> None:
        while not self.stop:
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() in ("HEARTBEAT", "EXTENDED_SYS_STATE", "MISSION_ITEM_REACHED", "GLOBAL_POSITION_INT"):
                    self.rows.append((time.monotonic(), msg.get_srcSystem(), msg))

    def of(self, sysid: int, kind: str, since: float = 0.0) -> list:
        return [(t, m) for t, s, m in list(self.rows) if s == sysid and m.get_type() == kind and t >= since]


def test_killed_fly_leaves_the_vehicles_to_finish_the_mission_and_land(tmp_path, port_offset):
    offset = port_offset
    plan = plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}), "jtoratc", 0)
    write_plan(plan, tmp_path / "plan.json")
    missions = flight_missions(plan)
    watcher = Watcher(14550 + offset)
    watcher.start()
    procs = [subprocess.Popen([sys.executable, "-m", "mecflight", "sitl", "--instance", str(i), "--port-offset",
                               str(offset), "--speedup", str(SPEEDUP)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    fly_proc = None
    try:
        for p in procs:
            assert p.stdout.readline().startswith("sitl: sysid"), p.stderr.read() if p.poll() is not None else ""
        urls = [f"udpin://127.0.0.1:{14540 + i + offset}" for i in range(2)]
        fly_proc = subprocess.Popen([sys.executable, "-m", "mecflight", "fly", str(tmp_path / "plan.json"), "--connect",
                                     *urls, "--speedup", str(SPEEDUP), "--mode", "mission", "--out",
                                     str(tmp_path / "flight")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True)
        started = 0
        deadline = time.monotonic() + 90
        for line in fly_proc.stderr:  # "uavN: mission — started from item 3; slot 0 at ..."
            started += "mission — started from item" in line
            if started == 2:
                break
            assert time.monotonic() < deadline, "the missions did not start"
        time.sleep(14.0 / SPEEDUP)  # 8 mission s into the slots
        os.kill(fly_proc.pid, signal.SIGKILL)  # only the process this test started
        killed = time.monotonic()
        fly_proc.wait(10)
        down = {}
        deadline = killed + 120.0 / SPEEDUP + 30.0
        while len(down) < 2 and time.monotonic() < deadline:
            for sysid in (1, 2):
                beats = watcher.of(sysid, "HEARTBEAT", since=killed)
                if sysid not in down and beats and not beats[-1][1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                    down[sysid] = beats[-1][0]
            time.sleep(0.1)
    finally:
        if fly_proc is not None and fly_proc.poll() is None:
            fly_proc.kill()
            fly_proc.wait(10)
        for p in procs:
            stop_process(p)
        watcher.stop = True
        watcher.join(5)
        watcher.sock.close()
    assert set(down) == {1, 2}, "a vehicle did not land after the bridge was killed"
    for sysid, fm in zip((1, 2), missions):
        reached = {m.seq for _, m in watcher.of(sysid, "MISSION_ITEM_REACHED", since=killed)}
        assert fm.boundary_index[-1] in reached and len(fm.mission.mission) - 1 in reached  # last boundary, land
        modes = {px4_mode_name(m.custom_mode) for _, m in watcher.of(sysid, "HEARTBEAT", since=killed)
                 if m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED}
        assert modes <= {"AUTO.MISSION", "AUTO.LAND"}, modes  # no failsafe hold: it flew the mission to its end
        landed = watcher.of(sysid, "EXTENDED_SYS_STATE", since=killed)
        assert landed and landed[-1][1].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        print(f"uav{sysid - 1}: landed {(down[sysid] - killed) * SPEEDUP:.1f} mission s after the SIGKILL, "
              f"{len(reached)} items reached after it")
