"""The MAVLink bridge (docs/design.md §8): one asyncio task per vehicle, pymavlink codec over UDP.

The only place in ``mecflight`` that imports pymavlink (and MAVSDK).

    from mecflight.bridge import Flight, FlightConfig, MissionClock, PymavlinkBackend
    clock = MissionClock(speedup=10)
    backends = [PymavlinkBackend(f"uav{i}", f"udpin://127.0.0.1:{14540 + i}", clock) for i in range(2)]
    result = await Flight(plan, backends, clock, FlightConfig(speedup=10)).run()
"""

from mecflight.bridge.clock import MissionClock
from mecflight.bridge.common import Autopilot, FlightError, Telemetry, Timeouts, VehicleBackend, VehicleInfo
from mecflight.bridge.flight import Flight, FlightConfig, FlightResult, ProgressEvent, VehicleRun, fly_fleet
from mecflight.bridge.udp import parse_url, udp_factory
from mecflight.bridge.pymavlink_backend import PymavlinkBackend
from mecflight.bridge.tlog import TlogWriter

__all__ = [
    "Autopilot",
    "Flight",
    "FlightConfig",
    "FlightError",
    "FlightResult",
    "MissionClock",
    "ProgressEvent",
    "PymavlinkBackend",
    "Telemetry",
    "Timeouts",
    "TlogWriter",
    "VehicleBackend",
    "VehicleInfo",
    "VehicleRun",
    "fly_fleet",
    "parse_url",
    "udp_factory",
]
