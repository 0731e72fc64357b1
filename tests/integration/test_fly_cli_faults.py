"""`mecflight fly` from the command line with a signing key and injected link faults."""

import json
import secrets
import subprocess
import sys

import pytest

from planner.plan import write_plan
from planner.scenario import Scenario

from mecflight.planning import plan as plan_mission

from .test_fly import tlog_records

pytestmark = [pytest.mark.integration, pytest.mark.timeout(200)]


def test_cli_signed_flight_through_a_lossy_link(tmp_path, port_offset):
    """The flags reach the flight: a short plan (10 slots at 20 m) signed through a lossy link, take-off to landing."""
    # Loss only: jitter reorders frames, and MAVLink 2 signing drops a frame whose timestamp is not
    # after the stream's last (replay protection), so a signed link turns reordering into loss.
    key = tmp_path / "key.hex"
    key.write_text(secrets.token_hex(32))
    plan = tmp_path / "plan.json"
    write_plan(plan_mission(Scenario().replace(time={"horizon_s": 20.0, "n_slots": 10},
                                            uav={"altitude_m": 20.0, "speed_min_m_s": 5.0}), "local", 0), plan)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "mecflight", "fly", str(plan), "--speedup", "max",
                           "--signing-key-file", str(key), "--link-faults", "loss=0.05,seed=3",
                           "--sitl-port-offset", str(port_offset), "--out", str(out)], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert all(u["landed"] and not u["lost"] and u["slots_tracked"] == 10 for u in report["uavs"])
    assert all(u["tracking_rms_m"] <= 1.0 for u in report["uavs"])  # virtual time: load cannot add lag
    assert report["jobs"]["lost"] == 0
    assert report["link"]["faults"]["loss"] == 0.05
    assert all(p["dropped"]["up"] > 0 and p["dropped"]["down"] > 0 for p in report["link"]["proxies"])
    for u in report["uavs"]:  # the key reached both ends: the frames in the tlogs carry signatures
        frames = [f for _, f in tlog_records(out / u["tlog"], report["clock"]["unix_epoch_us"])]
        assert frames and all(f[2] & 1 for f in frames)


def test_cli_bad_link_fault_spec_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mecflight", "fly", "--link-faults", "loss=7", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.strip().splitlines()[-1].startswith("--link-faults: loss")
