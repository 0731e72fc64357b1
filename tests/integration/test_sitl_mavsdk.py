"""MAVSDK 4.x (native binding) as the far end: it must accept and fly the SITL."""

from __future__ import annotations

import asyncio

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from sitl import Fleet, Mode, configs_from_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

SPEEDUP = 4.0


async def first(agen, pred, timeout: float):
    """First item of an async generator matching ``pred``, within ``timeout`` s.

    The generator is closed here, so its MAVSDK subscription ends before the
    Mavsdk instance is destroyed (not later, from the garbage collector)."""
    async def scan():
        async for item in agen:
            if pred(item):
                return item
    try:
        return await asyncio.wait_for(scan(), timeout)
    finally:
        await agen.aclose()


async def fly_mission(system, vehicle, target_north_m: float = 20.0):
    """arm → takeoff → offboard to a point target_north_m away → land → disarmed."""
    telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
    assert await first(telemetry.subscribe_health_all_ok(), bool, 10)
    health = await telemetry.health()
    assert health.is_global_position_ok and health.is_home_position_ok and health.is_armable
    await action.arm()
    assert await first(telemetry.subscribe_armed(), bool, 5)
    await action.takeoff()
    takeoff_alt = await action.get_takeoff_altitude()
    await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > takeoff_alt - 0.3, 15)
    await offboard.set_position_velocity_ned(PositionNedYaw(target_north_m, 0.0, -takeoff_alt, 0.0),
                                             VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await offboard.start()
    assert await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5)
    pv = await first(telemetry.subscribe_position_velocity_ned(),
                     lambda pv: abs(pv.position.north_m - target_north_m) < 1.0
                     and abs(pv.position.east_m) < 1.0 and abs(pv.velocity.north_m_s) < 0.5, 20)
    assert abs(vehicle.state.pos_ned_m[0] - target_north_m) < 1.0
    await action.land()
    assert await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 5)
    assert await first(telemetry.subscribe_armed(), lambda armed: not armed, 20) is False
    assert not await telemetry.in_air()
    assert vehicle.state.landed and not vehicle.state.armed
    return pv


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_mavsdk_flies_arm_takeoff_offboard_land(port_offset, mavsdk_autopilot, personality):
    configs = configs_from_scenario(None, count=1, personality=personality)
    async with Fleet(configs, speedup=SPEEDUP, port_offset=port_offset) as fleet:
        system = await mavsdk_autopilot(14540 + port_offset)
        assert await system.get_system_id() == 1
        await fly_mission(system, fleet.vehicles[0])
        v = fleet.vehicles[0]
        assert v.state.energy_used_j > 0.0
        assert v.drops.internal_error == 0 and v.drops.bad_crc == 0


async def test_mavsdk_two_vehicles_at_once(port_offset, mavsdk_autopilot):
    async with Fleet(configs_from_scenario(None, count=2), speedup=SPEEDUP, port_offset=port_offset) as fleet:
        a = await mavsdk_autopilot(14540 + port_offset)
        b = await mavsdk_autopilot(14541 + port_offset)
        assert {await a.get_system_id(), await b.get_system_id()} == {1, 2}
        by_id = {1: fleet.vehicles[0], 2: fleet.vehicles[1]}
        await asyncio.gather(fly_mission(a, by_id[await a.get_system_id()], 20.0),
                             fly_mission(b, by_id[await b.get_system_id()], -15.0))
        assert all(v.state.mode is Mode.HOLD for v in fleet.vehicles)
