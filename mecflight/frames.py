"""Area frame ↔ each vehicle's MAVLink LOCAL_NED (docs/design.md §7).

The area frame is the plan's: x east, y north, z up, metres, with (0, 0, 0)
at the scenario's geodetic origin (``origin.lat_deg/lon_deg/alt_m``) — i.e.
the ENU tangent frame at the origin. A vehicle's LOCAL_NED is north-east-down
about its own home, plus wherever the autopilot puts home in its local frame
(HOME_POSITION.x/y/z; PX4 and ArduPilot keep LOCAL_NED about the EKF origin,
which need not be home). Homes are measured (HOME_POSITION, or
GLOBAL_POSITION_INT before arming), never assumed to be the plan's start points.

The chain area → ECEF → NED(home) is done with pymap3d (``enu2ecef`` at the
origin, ``ecef2ned`` at the home). Both steps are affine, so the whole map is
``ned = R @ area + b`` exactly; :class:`VehicleFrame` evaluates pymap3d once
on a basis and then applies R and b to whole arrays (positions with the
offset, velocities and accelerations with R only).

Heights: z is height above the origin's tangent plane. Over the default
2.5 × 3 km area that differs from height above the ellipsoid by less than
1.2 m (the Earth's curvature); horizontal positions are exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d

from planner.scenario import Origin

__all__ = ["Geodetic", "VehicleFrame", "area_from_geodetic", "geodetic_from_area"]

_BASIS_M = 1000.0


@dataclass(frozen=True)
class Geodetic:
    """A WGS-84 position; alt_m as MAVLink gives it (AMSL, used as the ellipsoid height here)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    @classmethod
    def from_origin(cls, origin: Origin) -> "Geodetic":
        return cls(origin.lat_deg, origin.lon_deg, origin.alt_m)


def area_from_geodetic(origin: Geodetic, lat_deg, lon_deg, alt_m) -> np.ndarray:
    """Geodetic → area frame, (..., 3)."""
    e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m)
    return np.stack(np.broadcast_arrays(e, n, u), axis=-1).astype(float)


def geodetic_from_area(origin: Geodetic, pos_area_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area frame (..., 3) → (lat_deg, lon_deg, alt_m)."""
    p = np.asarray(pos_area_m, dtype=float)
    return pymap3d.enu2geodetic(p[..., 0], p[..., 1], p[..., 2], origin.lat_deg, origin.lon_deg, origin.alt_m)


@dataclass(frozen=True, eq=False)
class VehicleFrame:
    """``ned = rotation @ area + offset_m`` for one vehicle.

    rotation: (3, 3); offset_m: (3,). ``home`` is the measured home and
    ``home_local_ned_m`` where the autopilot's LOCAL_NED puts it.
    """

    origin: Geodetic
    home: Geodetic
    home_local_ned_m: np.ndarray
    rotation: np.ndarray
    offset_m: np.ndarray

    @classmethod
    def from_home(cls, origin: Geodetic, home: Geodetic, home_local_ned_m=(0.0, 0.0, 0.0)) -> "VehicleFrame":
        basis = np.vstack([np.zeros(3), _BASIS_M * np.eye(3)])  # (4, 3): origin and the three axes, area frame
        x, y, z = pymap3d.enu2ecef(basis[:, 0], basis[:, 1], basis[:, 2], origin.lat_deg, origin.lon_deg, origin.alt_m)
        n, e, d = pymap3d.ecef2ned(x, y, z, home.lat_deg, home.lon_deg, home.alt_m)
        ned = np.stack([n, e, d], axis=-1) + np.asarray(home_local_ned_m, dtype=float)
        rotation = ((ned[1:] - ned[0]) / _BASIS_M).T  # column i is the image of area axis i
        return cls(origin, home, np.asarray(home_local_ned_m, dtype=float), rotation, ned[0])

    def to_local_ned(self, pos_area_m: np.ndarray) -> np.ndarray:
        """Positions (..., 3) area → LOCAL_NED."""
        return np.asarray(pos_area_m, dtype=float) @ self.rotation.T + self.offset_m

    def vector_to_ned(self, vec_area: np.ndarray) -> np.ndarray:
        """Velocities or accelerations (..., 3) area → NED."""
        return np.asarray(vec_area, dtype=float) @ self.rotation.T

    def to_area(self, pos_ned_m: np.ndarray) -> np.ndarray:
        """Positions (..., 3) LOCAL_NED → area."""
        return (np.asarray(pos_ned_m, dtype=float) - self.offset_m) @ self.rotation  # R is orthonormal: R⁻¹ = Rᵀ

    def vector_to_area(self, vec_ned: np.ndarray) -> np.ndarray:
        return np.asarray(vec_ned, dtype=float) @ self.rotation

    @property
    def home_area_m(self) -> np.ndarray:
        """(3,) the home in the area frame."""
        return self.to_area(self.home_local_ned_m)
