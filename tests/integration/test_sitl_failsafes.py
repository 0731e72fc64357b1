"""The SITL's own failsafes over MAVLink (docs/sitl.md, Failsafes), and the reliability target they serve:
a SIGKILLed ``fly`` leaves vehicles with COM_OBL_RC_ACT = 4 that land by themselves (docs/reliability.md).

PARAM_SET sets them, HEARTBEAT shows the mode change (and MAV_STATE_CRITICAL), STATUSTEXT says why.
Every wait is bounded; the margins hold on a loaded 2-core machine.
"""

from __future__ import annotations

import asyncio
import math
import os
import re
import signal
import struct
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl import Fleet, Mode, default_configs, model
from sitl.config import Personality
from tests.support.processes import stop_process

pytestmark = pytest.mark.integration

NAN = math.nan


def _px4_int(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


async def _param_set(client, name: bytes, value: float, ptype: int = mavlink.MAV_PARAM_TYPE_INT32):
    mark = client.mark()
    client.send(client.mav.param_set_encode(1, 1, name, value, ptype))
    return await client.recv("PARAM_VALUE", since=mark, timeout=5, pred=lambda m: m.param_id == name.decode())


async def _until(vehicle, pred, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while not pred(vehicle.state):
        assert time.monotonic() < deadline, vehicle.state
        await asyncio.sleep(0.005)


async def test_px4_gcs_loss_lands_after_com_dl_loss_t(port_offset, mav_client):
    speedup = 10.0
    gcs = await mav_client(14550 + port_offset)
    async with Fleet(default_configs(1), speedup=speedup, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        await gcs.recv("HEARTBEAT")
        assert (await _param_set(gcs, b"NAV_DLL_ACT", _px4_int(3))).param_value == _px4_int(3)
        assert (await _param_set(gcs, b"COM_DL_LOSS_T", _px4_int(5))).param_id == "COM_DL_LOSS_T"
        assert v.inputs.failsafe.dll_action == 3 and v.inputs.failsafe.dl_loss_s == 5
        assert v.command(400, 1.0).ok and v.command(22, *[NAN] * 6, 20.0 + v.config.home_alt_m).ok
        hb = gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        deadline = time.monotonic() + 60
        while not (v.state.mode is Mode.HOLD and v.state.altitude_m > 19.5):  # a GCS at 1 Hz while it climbs
            assert time.monotonic() < deadline, v.state
            gcs.send(hb)
            await asyncio.sleep(1.0 / speedup)
        heard_before = v.gcs_heard_s
        gcs.send(hb)  # the last one: heard when gcs_heard_s moves (a poll for "heard just now" can miss it under load)
        await _until(v, lambda s: v.gcs_heard_s != heard_before, 10)
        last = v.gcs_heard_s
        mark = gcs.mark()
        await _until(v, lambda s: s.mode is Mode.LAND, (5.0 + 3.0) / speedup + 20)
        late = v.state.failsafe_at_s - last
        assert 5.0 < late <= 5.0 + 0.1, late  # at COM_DL_LOSS_T, within a physics step or two
        text = await gcs.recv("STATUSTEXT", since=mark, pred=lambda m: "GCS connection lost" in m.text)
        assert text.severity == mavlink.MAV_SEVERITY_CRITICAL
        beat = await gcs.recv("HEARTBEAT", since=mark, pred=lambda m: (m.custom_mode >> 16) & 0xFF == 4
                              and (m.custom_mode >> 24) & 0xFF == 6)  # AUTO.LAND
        assert beat.system_status == mavlink.MAV_STATE_CRITICAL and beat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


async def test_ardupilot_low_battery_by_capacity_returns(port_offset, mav_client):
    speedup = 20.0
    gcs = await mav_client(14550 + port_offset)
    async with Fleet(default_configs(1, Personality.ARDUPILOT), speedup=speedup, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        await gcs.recv("HEARTBEAT")
        real = mavlink.MAV_PARAM_TYPE_REAL32
        assert (await _param_set(gcs, b"BATT_CAPACITY", 200.0)).param_value == 200.0  # ≈ 100 s of hover
        assert (await _param_set(gcs, b"BATT_LOW_MAH", 150.0, real)).param_value == 150.0
        assert (await _param_set(gcs, b"BATT_FS_LOW_ACT", 2.0)).param_value == 2.0  # RTL
        assert v.command(176, 1, 4).ok and v.command(400, 1.0).ok and v.command(22, *[NAN] * 6, 15.0).ok
        mark = gcs.mark()
        await _until(v, lambda s: s.mode is Mode.RTL, 60.0 / speedup + 30)
        # The poll sees the switch up to a catch-up burst of physics late on a loaded machine (1 s of sim at x20):
        # the charge left at the failsafe is what is left now plus what the current drew since
        s = v.state
        since_s = s.t_s - s.failsafe_at_s
        assert 0.0 <= since_s < 5.0, since_s
        drawn_mah = since_s * s.power_w / model.pack_voltage_v(s, v.inputs.params) / 3.6
        left_mah = 200.0 - s.charge_used_c / 3.6 + drawn_mah
        assert 149.0 < left_mah < 150.5, (left_mah, since_s)  # at BATT_LOW_MAH
        assert v.state.battery_level == 1
        text = await gcs.recv("STATUSTEXT", since=mark, pred=lambda m: "battery low" in m.text)
        assert text.text.endswith("rtl")
        await gcs.recv("HEARTBEAT", since=mark, pred=lambda m: m.custom_mode == 6)  # Copter RTL


# ---------------------------------------------------------------- a killed `fly`

SPEEDUP = 10.0
# COM_OF_LOSS_T + (altitude − MPC_LAND_ALT2)/MPC_Z_VEL_MAX_DN + MPC_LAND_ALT2/MPC_LAND_SPEED + COM_DISARM_LAND,
# plus 5 s for braking from cruise and the telemetry's period (docs/sitl.md, Failsafes)
MARGIN_S = 5.0


def _documented_s(alt_m: float) -> float:
    return 1.0 + max(alt_m - 5.0, 0.0) / 3.0 + min(alt_m, 5.0) / 1.0 + 2.0 + MARGIN_S


@pytest.mark.wallclock
async def test_sigkilled_fly_leaves_vehicles_that_land_by_themselves(tmp_path, port_offset, mav_client):
    """`mecflight sitl --param COM_OBL_RC_ACT=4` in its own process; `fly --connect` SIGKILLed mid-mission;
    both vehicles land and disarm within the documented time, measured in their own (boot) clock."""
    gcs = await mav_client(14550 + port_offset)
    env = {**os.environ, "COLUMNS": "200"}
    sitl = subprocess.Popen([sys.executable, "-m", "mecflight", "sitl", "--speedup", str(SPEEDUP), "--port-offset",
                             str(port_offset), "--param", "COM_OBL_RC_ACT=4"], env=env, text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    fly = None
    try:
        await gcs.recv("HEARTBEAT", timeout=60)
        urls = [f"udpin://127.0.0.1:{14540 + i + port_offset}" for i in (0, 1)]
        fly = subprocess.Popen([sys.executable, "-m", "mecflight", "fly", "--method", "local", "--speedup",
                                str(SPEEDUP), "--out", str(tmp_path / "f"), "--connect", *urls], env=env, text=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        boot_ms: dict[int, int] = {}
        alt_m: dict[int, float] = {}

        def track() -> None:
            for _t, m in gcs.messages[track.k:]:
                if m.get_type() == "GLOBAL_POSITION_INT":
                    boot_ms[m.get_srcSystem()] = m.time_boot_ms
                    alt_m[m.get_srcSystem()] = m.relative_alt / 1000.0
            track.k = len(gcs.messages)
        track.k = 0

        deadline = time.monotonic() + 180
        offboard: set[int] = set()
        while len(offboard) < 2 or min(alt_m.values(), default=0.0) < 50.0:  # both in OFFBOARD, high up
            assert time.monotonic() < deadline and fly.poll() is None, (offboard, alt_m)
            await asyncio.sleep(0.05)
            track()
            for _t, m in gcs.messages[-50:]:
                if m.get_type() == "HEARTBEAT" and (m.custom_mode >> 16) & 0xFF == 6:
                    offboard.add(m.get_srcSystem())
        await asyncio.sleep(2.0)  # a few mission seconds into the OFFBOARD flight
        fly.kill()
        fly.wait(10)
        track()
        killed_ms, killed_alt = dict(boot_ms), dict(alt_m)
        mark = gcs.mark()
        landed_ms: dict[int, int] = {}
        deadline = time.monotonic() + max(_documented_s(a) for a in killed_alt.values()) / SPEEDUP + 60
        while len(landed_ms) < 2:
            assert time.monotonic() < deadline, (killed_alt, alt_m, landed_ms)
            await asyncio.sleep(0.05)
            track()
            for _t, m in gcs.messages[mark:]:
                s = m.get_srcSystem()
                if m.get_type() == "HEARTBEAT" and s not in landed_ms and not m.base_mode & 128:
                    landed_ms[s] = boot_ms[s]
            mark = len(gcs.messages)
        for s in (1, 2):
            took_s = (landed_ms[s] - killed_ms[s]) / 1000.0
            print(f"sysid {s}: from {killed_alt[s]:.1f} m, on the ground and disarmed {took_s:.1f} s after the kill "
                  f"(documented bound {_documented_s(killed_alt[s]):.1f} s)")
            assert took_s <= _documented_s(killed_alt[s]), (s, took_s, killed_alt[s])
            assert alt_m[s] < 0.5
        texts = [m.text for _t, m in gcs.messages if m.get_type() == "STATUSTEXT"]
        assert sum(bool(re.match(r"Failsafe: offboard signal lost, land", t)) for t in texts) == 2, texts
    finally:
        if fly is not None and fly.poll() is None:
            fly.kill()
            fly.wait(10)
        stop_process(sitl, signal.SIGINT, wait_s=15)
