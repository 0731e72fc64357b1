"""The built-in SITL's vehicles for a scenario: one reader, the planner's.

``sitl`` never imports ``planner``, so it cannot read a scenario itself; the
vehicle configs are made here from the validated :class:`planner.scenario.Scenario`
that ``mecflight plan`` uses too. A vehicle's home is its UAV's start point
(``uav.start_pos_m``, the planner's default spread when the file gives none),
placed with pymap3d about the scenario's origin; its limits and propulsion are
the scenario's.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from planner.scenario import Scenario
from sitl import Personality, Propulsion, VehicleConfig

from mecflight.frames import Geodetic, geodetic_from_area

__all__ = ["scenario_with_count", "vehicle_configs"]


def scenario_with_count(scenario: Scenario, count: int) -> Scenario:
    """``scenario`` with ``count`` UAVs; its own start points at its own count, else the default spread.

    The same rule as the ``uavs`` sweep, so a fleet of M vehicles has the homes
    ``mecflight plan`` gives a scenario with ``uav.count = M``.
    """
    if count == scenario.uav.count:
        return scenario
    return scenario.replace(uav={"count": int(count)})


def vehicle_configs(scenario: Scenario, personality: Personality | str = Personality.PX4,
                    instances: Sequence[int] | None = None) -> list[VehicleConfig]:
    """One :class:`sitl.VehicleConfig` per UAV of ``scenario``; UAV i is instance ``instances[i]`` (default i)."""
    origin = Geodetic.from_origin(scenario.origin)
    uav = scenario.uav
    prop = Propulsion(**{name: getattr(scenario.propulsion, name) for name in Propulsion.__dataclass_fields__})
    instances = list(range(uav.count)) if instances is None else list(instances)
    configs = []
    for i, (x_m, y_m) in enumerate(uav.start_pos_m):
        lat, lon, alt = geodetic_from_area(origin, np.array([x_m, y_m, 0.0]))
        configs.append(VehicleConfig(instance=instances[i], personality=Personality.parse(personality), home_lat_deg=float(lat),
                                     home_lon_deg=float(lon), home_alt_m=float(alt), speed_max_m_s=uav.speed_max_m_s,
                                     accel_max_m_s2=uav.accel_max_m_s2, jerk_max_m_s3=uav.jerk_max_m_s3,
                                     propulsion=prop))
    return configs
