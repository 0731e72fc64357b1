"""Built-in kinematic multirotor SITL speaking MAVLink 2 over UDP (docs/design.md §8).

In-process use::

    from sitl import Fleet, default_configs
    async with Fleet(default_configs(2), speedup=10) as fleet:
        fleet.vehicles[0].state.pos_ned_m   # pure VehicleState, local NED about home
        fleet.vehicles[0].drops             # DropCounters: what it refused, by reason

Command line: ``mecflight sitl --count 2`` (homes from the scenario, read by
``mecflight``; this package reads no scenario file).
Ports are PX4 SITL's: instance i is sysid i+1, its API link sends to
127.0.0.1:14540+i from 14580+i, its GCS link to 127.0.0.1:14550 from 18570+i.
See docs/sitl.md. This package imports neither ``planner`` nor ``mecflight``.
"""

from .clock import ManualClock, ScaledClock
from .codec import DropCounters
from .config import Personality, Propulsion, VehicleConfig, default_configs
from .fleet import Fleet, FleetStats, ports_of
from .model import FlightParams, Mode, Outcome, Result, Setpoint, StepInputs, VehicleState, step
from .vehicle import Vehicle

__all__ = [
    "Fleet",
    "FleetStats",
    "Vehicle",
    "VehicleConfig",
    "Personality",
    "Propulsion",
    "default_configs",
    "ports_of",
    "VehicleState",
    "Setpoint",
    "FlightParams",
    "StepInputs",
    "Mode",
    "Result",
    "Outcome",
    "step",
    "DropCounters",
    "ScaledClock",
    "ManualClock",
]
