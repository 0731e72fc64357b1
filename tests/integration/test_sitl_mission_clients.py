"""Real ground-station clients load exported missions into the SITL: MAVProxy (`wp load` / `wp list`,
`fence load`, `rally load`)
and MAVSDK's mission_raw plugin (upload, start, follow to the landing)."""

from __future__ import annotations

import asyncio
import importlib.util
import os
import sys

import pymap3d
import pytest
from pymavlink import mavwp

from mecflight.export import export_mission
from planner.instance import generate_instance
from planner.local import plan_local
from planner.plan import Plan
from planner.scenario import Scenario
from sitl import Fleet, Mode
from sitl.config import VehicleConfig
from sitl.params import param_table
from tests.support.processes import read_until

pytestmark = [pytest.mark.integration, pytest.mark.wallclock, pytest.mark.timeout(120)]


@pytest.fixture(scope="module")
def plan():
    s = Scenario().replace(time={"horizon_s": 40.0, "n_slots": 10})
    inst = generate_instance(s, 0)
    return Plan.from_result(s, inst, plan_local(s, inst))


def configs_at_homes(missions, personality):
    """SITL vehicles whose homes are the exported missions' homes (the plan's start points)."""
    return [VehicleConfig(instance=k, personality=personality, home_lat_deg=m.home.lat_deg,
                          home_lon_deg=m.home.lon_deg, home_alt_m=m.home.alt_m) for k, m in enumerate(missions)]


def _items(path):
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    return [loader.wp(k) for k in range(loader.count())]


@pytest.mark.skipif(importlib.util.find_spec("MAVProxy") is None, reason="MAVProxy is not installed")
@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
async def test_mavproxy_wp_load_then_wp_list_returns_the_same_items(plan, port_offset, tmp_path, personality):
    result = export_mission(plan, tmp_path, "wpl")
    source = tmp_path / "uav1.waypoints"
    async with Fleet(configs_at_homes(result.missions[:1], personality), speedup=1, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{14550 + port_offset}",
            cwd=tmp_path, env=dict(os.environ, PYTHONUNBUFFERED="1"), stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT)
        seen: list[str] = []

        async def command(line: str) -> None:
            proc.stdin.write(line.encode() + b"\n")
            await proc.stdin.drain()
        try:
            await read_until(proc, f"Received {len(param_table(v.personality))} parameters", seen, 30)
            n = len(result.missions[0].mission) + 1
            await command(f"wp load {source.name}")
            await read_until(proc, f"Sent all {n} waypoints", seen, 20)
            await read_until(proc, "MISSION_ACK: TYPE_MISSION: ACCEPTED", seen, 10)
            assert len(v.plans.mission) == n
            await command("wp list")
            await read_until(proc, f"Saved {n} waypoints to way.txt", seen, 20)
            await command("fence load uav1.fence.waypoints")  # the fence and rally files, MAVProxy's own loaders
            await read_until(proc, "MISSION_ACK: TYPE_FENCE: ACCEPTED", seen, 20)
            await command("rally load uav1.rally.waypoints")
            await read_until(proc, "MISSION_ACK: TYPE_RALLY: ACCEPTED", seen, 20)
            exported = result.missions[0]
            assert [f.command for f in v.plans.fence] == [f.command for f in exported.fence]
            assert len(v.plans.rally) == len(exported.rally) and len(v.rally_ne_m) == len(exported.rally)
        finally:
            if proc.returncode is None:
                # End of input is MAVProxy's clean exit; a SIGTERM leaves its console thread blocked reading stdin
                proc.stdin.close()
                try:
                    await asyncio.wait_for(proc.wait(), 10)
                except asyncio.TimeoutError:
                    proc.kill()
                    await proc.wait()
        assert v.drops.internal_error == 0
        stored_items = v.plans.mission
    sent, back = _items(source), _items(tmp_path / "way.txt")
    assert len(back) == len(sent)
    for a, b in zip(sent, back):
        assert (a.seq, a.frame, a.command, a.autocontinue) == (b.seq, b.frame, b.command, b.autocontinue)
        assert [a.param1, a.param2, a.param3, a.param4] == pytest.approx([b.param1, b.param2, b.param3, b.param4],
                                                                         abs=1e-5)
        assert abs(a.x - b.x) <= 6e-7 and abs(a.y - b.y) <= 6e-7  # MAVProxy saves degrees with %f
        assert a.z == pytest.approx(b.z, abs=1e-4)
    for a, stored in zip(sent, stored_items):  # what the vehicle holds: degE7 of the file's degrees
        assert abs(stored.x - a.x * 1e7) <= 1.0 and abs(stored.y - a.y * 1e7) <= 1.0
        assert (stored.seq, stored.frame, stored.command) == (a.seq, a.frame, a.command)


@pytest.mark.parametrize("fmt,personality", [("qgc-plan", "px4"), ("wpl", "ardupilot")])
async def test_mavsdk_mission_raw_imports_uploads_starts_and_follows_an_exported_mission(
        plan, port_offset, tmp_path, mavsdk_autopilot, fmt, personality):
    """MAVSDK's own importers read the exported files (QGC .plan with fence and rally; Mission Planner WPL,
    home as item 0, for ArduPilot), mission_raw uploads them, starts the mission and sees it finish."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

    result = export_mission(plan, tmp_path, fmt)
    exported = result.missions[0]
    async with Fleet(configs_at_homes(result.missions[:1], personality), speedup=10, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        session = await mavsdk_autopilot(14540 + port_offset)  # destroys its plugins, then itself, after the test
        mission_raw, action = session.plugin(MissionRawAsync), session.plugin(ActionAsync)
        if fmt == "qgc-plan":
            data = await mission_raw.import_qgroundcontrol_mission(str(tmp_path / "uav1.plan"))
        else:
            data = await mission_raw.import_mission_planner_mission(str(tmp_path / "uav1.waypoints"))
        items = data.mission_items
        # MAVSDK's Mission Planner importer puts its own home item before the file's home row (item 0)
        lead = next(k for k, i in enumerate(items) if i.command == 22) if fmt == "wpl" else 0
        assert all(i.command == 16 and abs(i.x - round(exported.home.lat_deg * 1e7)) <= 1 for i in items[:lead])
        body = items[lead:]
        assert [i.command for i in body] == [it.command for it in exported.mission]
        assert all(abs(i.x - round(it.lat_deg * 1e7)) <= 1 and abs(i.y - round(it.lon_deg * 1e7)) <= 1
                   for i, it in zip(body, exported.mission) if it.frame != 2)
        await asyncio.wait_for(mission_raw.upload_mission(items), 20)
        if fmt == "qgc-plan":
            assert len(data.geofence_items) == len(exported.fence) and len(data.rally_items) == 2
            await asyncio.wait_for(mission_raw.upload_geofence(data.geofence_items), 20)
            await asyncio.wait_for(mission_raw.upload_rally_points(data.rally_items), 20)
            assert [f.command for f in v.plans.fence] == [f.command for f in exported.fence]
            assert len(v.plans.rally) == 2
        downloaded = await asyncio.wait_for(mission_raw.download_mission(), 20)
        assert [(d.command, d.x, d.y) for d in downloaded] == [(i.command, i.x, i.y) for i in items]
        await asyncio.wait_for(action.arm(), 10)
        await asyncio.wait_for(mission_raw.start_mission(), 10)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 60
        while not (v.state.landed and not v.state.armed and v.state.t_s > 10.0):
            assert loop.time() < deadline, v.state
            await asyncio.sleep(0.05)
        progress = await asyncio.wait_for(mission_raw.mission_progress(), 5)
        assert (progress.current, progress.total) == (len(items), len(items))  # MAVSDK's "finished"
        assert await asyncio.wait_for(mission_raw.is_mission_finished(), 5)
        last = exported.mission[-1]
        n, e, _d = v.state.pos_ned_m
        lat, lon, _ = pymap3d.ned2geodetic(n, e, 0.0, exported.home.lat_deg, exported.home.lon_deg,
                                           exported.home.alt_m)
        assert abs(lat - last.lat_deg) * 111_000 < 3.0 and abs(lon - last.lon_deg) * 75_000 < 3.0
        assert v.state.mode is (Mode.HOLD if personality == "px4" else Mode.LAND)  # after the auto-disarm
        assert v.drops.internal_error == 0
