"""``mecflight sitl`` as a process: one line per vehicle, MAVLink on the ports, clean exit on signals."""

from __future__ import annotations

import asyncio
import signal
import sys

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


async def start(*args: str):
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "mecflight", "sitl", *args, stdin=asyncio.subprocess.DEVNULL,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    return proc


async def lines(proc, n: int, timeout: float = 20.0) -> list[str]:
    out = []
    for _ in range(n):
        raw = await asyncio.wait_for(proc.stdout.readline(), timeout)
        assert raw, (out, (await proc.stderr.read()).decode())
        out.append(raw.decode().strip())
    return out


async def stop(proc, sig=signal.SIGINT) -> int:
    if proc.returncode is None:
        proc.send_signal(sig)
    try:
        return await asyncio.wait_for(proc.wait(), 10)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
async def test_count_prints_a_line_per_vehicle_and_flies(port_offset, mav_client, sig):
    c0 = await mav_client(14540 + port_offset)
    c1 = await mav_client(14541 + port_offset)
    proc = await start("--count", "2", "--port-offset", str(port_offset), "--speedup", "5")
    try:
        out = await lines(proc, 2)
        assert out[0].startswith("sitl: sysid 1 px4 api 127.0.0.1:%d -> 127.0.0.1:%d"
                                 % (14580 + port_offset, 14540 + port_offset)), out
        assert f"gcs 127.0.0.1:{18571 + port_offset} -> 127.0.0.1:{14550 + port_offset}" in out[1]
        assert (await c0.recv("HEARTBEAT")).get_srcSystem() == 1
        assert (await c1.recv("HEARTBEAT")).get_srcSystem() == 2
        mark = c1.mark()
        c1.command_long(400, 1.0, target_system=2)
        assert (await c1.ack(400, since=mark)).result == 0
        await c1.recv("HEARTBEAT", since=mark, pred=lambda m: m.base_mode & 128)
    finally:
        rc = await stop(proc, sig)
    assert rc == 0
    assert b"Traceback" not in await proc.stderr.read()


async def test_instance_runs_only_that_vehicle(port_offset, mav_client, tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text("[uav]\ncount = 3\n[origin]\nlat_deg = 47.0\nlon_deg = 8.0\nalt_m = 400.0\n")
    client = await mav_client(14542 + port_offset)
    proc = await start("--instance", "2", "--scenario", str(scenario), "--port-offset", str(port_offset),
                       "--personality", "ardupilot")
    try:
        (line,) = await lines(proc, 1)
        assert line.startswith("sitl: sysid 3 ardupilot api 127.0.0.1:%d" % (14582 + port_offset)), line
        hb = await client.recv("HEARTBEAT")
        assert hb.get_srcSystem() == 3 and hb.autopilot == 3
    finally:
        assert await stop(proc) == 0


async def test_port_in_use_is_one_line_exit_1(port_offset, mav_client):
    await mav_client(14580 + port_offset)  # occupy the vehicle's own API port
    proc = await start("--count", "1", "--port-offset", str(port_offset))
    rc = await asyncio.wait_for(proc.wait(), 20)
    err = (await proc.stderr.read()).decode().strip().splitlines()
    assert rc == 1 and len(err) == 1 and err[0].startswith("sitl: cannot bind UDP 127.0.0.1:%d" % (14580 + port_offset))


async def test_four_uav_homes_are_the_plans_start_points(port_offset, tmp_path):
    """`mecflight sitl --scenario S` and `mecflight plan S` agree on where each UAV starts, for M = 4."""
    import numpy as np
    import pymap3d

    from mecflight.planning import plan as plan_mission

    scenario = tmp_path / "s.toml"
    scenario.write_text("[uav]\ncount = 4\n")
    start_m = plan_mission(str(scenario), "local", 0).decisions.pos_m[:, 0, :]
    proc = await start("--scenario", str(scenario), "--port-offset", str(port_offset))
    try:
        out = await lines(proc, 4)
    finally:
        assert await stop(proc) == 0
    homes = []
    for line in out:
        lat, lon, alt = (float(x) for x in line.rsplit("home ", 1)[1].split(","))
        east, north, _up = pymap3d.geodetic2enu(lat, lon, alt, 47.397742, 8.545594, 488.0)
        homes.append([float(east), float(north)])
    np.testing.assert_allclose(homes, start_m, atol=0.05)  # the printed 7 decimals of a degree are ~1 cm

