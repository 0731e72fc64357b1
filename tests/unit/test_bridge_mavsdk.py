"""The MAVSDK backend behind the same interface, against the fake vehicle through the tap."""

import asyncio

import numpy as np
import pytest
from pymavlink import mavutil

from planner.scenario import Scenario

from mecflight.planning import plan as plan_mission
from mecflight.bridge import Autopilot, Flight, FlightConfig, MissionClock, Timeouts
from tests.support.fake_vehicle import FakeNetwork, FakeVehicle
from mecflight.bridge.mavsdk_backend import MavsdkBackend
from mecflight.frames import Geodetic, geodetic_from_area

# MAVSDK's native core runs in this test: a crash of it must fail this test, not end the run.
pytestmark = pytest.mark.isolated

SPEEDUP = 10.0  # MAVSDK's own timeouts are wall-clock; keep the fake's mission clock gentle


@pytest.fixture(scope="module")
def plan():
    s = Scenario().replace(time={"n_slots": 6, "horizon_s": 12.0}, uav={"altitude_m": 15.0, "speed_min_m_s": 3.0})
    return plan_mission(s, "local", 0)


def test_mavsdk_backend_flies_px4_and_ardupilot_fakes(plan, tmp_path):
    async def main():
        clock = MissionClock(SPEEDUP)
        origin = Geodetic.from_origin(plan.scenario.origin)
        vehicles = {}
        for i, ap in enumerate((Autopilot.PX4, Autopilot.ARDUPILOT)):
            x, y = plan.scenario.uav.start_pos_m[i]
            lat, lon, alt = geodetic_from_area(origin, np.array([x, y, 0.0]))
            vehicles[f"fake:{i}"] = FakeVehicle(i + 1, Geodetic(float(lat), float(lon), float(alt)), clock, autopilot=ap)
        net = FakeNetwork(vehicles)
        backends = [MavsdkBackend(f"uav{i}", f"fake:{i}", clock, factory=net.factory, tlog_path=str(tmp_path / f"uav{i}.tlog"))
                    for i in range(2)]
        config = FlightConfig(speedup=SPEEDUP, timeouts=Timeouts(link_loss_s=10, land_s=60), clock_check_wall_s=0.5)
        try:
            return await asyncio.wait_for(Flight(plan, backends, clock, config).run(), 90), vehicles
        finally:
            await net.stop()

    result, vehicles = asyncio.run(main())
    assert result.error is None, result.error
    for run, vehicle in zip(result.vehicles, vehicles.values()):
        assert run.landed and not run.lost
        assert run.sent == len(result.setpoints.t_s)
        # MAVSDK re-sends the last setpoint by itself: the vehicle sees at least ours.
        assert len(vehicle.setpoints) >= run.sent + run.prime_count
        msg = vehicle.setpoints[len(vehicle.setpoints) // 2][1]
        assert msg.coordinate_frame == 1 and msg.type_mask & 0x1FF == 0  # LOCAL_NED, pos + vel + acc used
        log = mavutil.mavlink_connection(str(tmp_path / f"{run.name}.tlog"))
        n = 0
        while log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED") is not None:
            n += 1
        assert n == len(vehicle.setpoints)
