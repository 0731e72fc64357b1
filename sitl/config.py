"""Vehicle configuration and the scenario keys the SITL reads.

The scenario file belongs to ``mecflight``; the SITL reads only the keys it
needs with :mod:`tomllib` (so ``sitl`` never imports ``planner`` or
``mecflight``) and defaults every missing key to the paper's value
(docs/design.md §4). Homes are placed with pymap3d: instance ``i`` sits at
``origin + (east=start_pos_m[i][0], north=start_pos_m[i][1], up=0)``.
"""

from __future__ import annotations

import enum
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import pymap3d

__all__ = [
    "Personality",
    "Propulsion",
    "VehicleConfig",
    "ScenarioError",
    "configs_from_scenario",
    "DEFAULT_ORIGIN",
    "DEFAULT_START_POS_M",
]


class Personality(enum.Enum):
    """Which autopilot dialect a vehicle speaks."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"

    @classmethod
    def parse(cls, value: "Personality | str") -> "Personality":
        if isinstance(value, Personality):
            return value
        try:
            return cls(str(value).lower())
        except ValueError:
            raise ValueError(
                f"personality must be one of px4, ardupilot (got {value!r})"
            ) from None


class ScenarioError(ValueError):
    """A scenario file that cannot be used; ``str()`` is one printable line."""


@dataclass(frozen=True, slots=True)
class Propulsion:
    """Rotary-wing propulsion model of Zeng et al. 2019 (docs/design.md §4 E15).

    ``power_w(V) = P0 (1 + 3V²/U²) + Pi (sqrt(1 + V⁴/(4 v0⁴)) − V²/(2 v0²))^½
    + ½ d0 ρ s A V³`` with V the horizontal speed in m/s.
    """

    blade_profile_power_w: float = 79.86
    induced_power_w: float = 88.63
    tip_speed_m_s: float = 120.0
    induced_velocity_m_s: float = 4.03
    fuselage_drag_ratio: float = 0.6
    air_density_kg_m3: float = 1.225
    rotor_solidity: float = 0.05
    rotor_disc_area_m2: float = 0.503

    def power_w(self, speed_m_s: float) -> float:
        """Propulsion power (W) at horizontal speed ``speed_m_s`` (m/s)."""
        v2 = speed_m_s * speed_m_s
        v0 = self.induced_velocity_m_s
        v0_2 = v0 * v0
        u2 = self.tip_speed_m_s * self.tip_speed_m_s
        blade = self.blade_profile_power_w * (1.0 + 3.0 * v2 / u2)
        inner = math.sqrt(1.0 + v2 * v2 / (4.0 * v0_2 * v0_2)) - v2 / (2.0 * v0_2)
        induced = self.induced_power_w * math.sqrt(max(inner, 0.0))
        parasite = (
            0.5
            * self.fuselage_drag_ratio
            * self.air_density_kg_m3
            * self.rotor_solidity
            * self.rotor_disc_area_m2
            * v2
            * abs(speed_m_s)
        )
        return blade + induced + parasite


DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)
DEFAULT_START_POS_M = ((800.0, 1200.0), (2000.0, 1000.0))
_DEFAULT_COUNT = 2
_EXTRA_SPACING_M = 50.0


@dataclass(frozen=True)
class VehicleConfig:
    """Everything one simulated vehicle needs; see :func:`configs_from_scenario`.

    ``param_defaults`` overrides entries of the parameter table by their
    PX4 name (e.g. ``{"MIS_TAKEOFF_ALT": 10.0, "COM_OF_LOSS_T": 2.0}``);
    the limit parameters (``MPC_XY_VEL_MAX``, ``MPC_ACC_HOR_MAX``,
    ``MPC_JERK_MAX``) default to the ``*_max_*`` fields times
    ``control_headroom``: the scenario limits are what the *plan* may use;
    the airframe can do 20 % more, as a real one can, so the tracking
    controller keeps authority when the reference rides its limits (with
    headroom 1.0 a reference at its acceleration limit can never be caught
    up once the vehicle lags). Use 1.0 for identical limits.
    """

    instance: int
    personality: Personality = Personality.PX4
    home_lat_deg: float = DEFAULT_ORIGIN[0]
    home_lon_deg: float = DEFAULT_ORIGIN[1]
    home_alt_m: float = DEFAULT_ORIGIN[2]
    speed_max_m_s: float = 60.0
    accel_max_m_s2: float = 5.0
    jerk_max_m_s3: float = 20.0
    propulsion: Propulsion = Propulsion()
    param_defaults: Mapping[str, float] = field(default_factory=dict)
    control_headroom: float = 1.2

    def __post_init__(self) -> None:
        if not isinstance(self.instance, int) or not 0 <= self.instance <= 254:
            raise ValueError(f"instance must be an integer in 0..254 (got {self.instance!r})")
        object.__setattr__(self, "personality", Personality.parse(self.personality))
        for name in ("home_lat_deg", "home_lon_deg", "home_alt_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if not -90.0 <= self.home_lat_deg <= 90.0:
            raise ValueError(f"home_lat_deg must be in [-90, 90] (got {self.home_lat_deg})")
        if not -180.0 <= self.home_lon_deg <= 180.0:
            raise ValueError(f"home_lon_deg must be in [-180, 180] (got {self.home_lon_deg})")
        for name in ("speed_max_m_s", "accel_max_m_s2", "jerk_max_m_s3", "control_headroom"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number (got {value!r})")
        object.__setattr__(self, "param_defaults", MappingProxyType(dict(self.param_defaults)))

    @property
    def sysid(self) -> int:
        """MAVLink system id: instance + 1, as PX4 SITL does."""
        return self.instance + 1


def _number(table: Mapping[str, Any], key: str, default: float, where: str) -> float:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where}.{key} must be a finite number (got {value!r})")
    return float(value)


def _table(doc: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    value = doc.get(key, {})
    if not isinstance(value, Mapping):
        raise ScenarioError(f"{where}: [{key}] must be a table")
    return value


def configs_from_scenario(
    path: str | Path | None,
    count: int | None = None,
    personality: Personality | str = Personality.PX4,
) -> list[VehicleConfig]:
    """Vehicle configs for instances ``0 .. count-1`` of a scenario.

    ``path=None`` uses the paper defaults. ``count=None`` takes
    ``[uav].count``. Instances beyond ``start_pos_m`` are spread 50 m apart
    east of the last given start. Raises :class:`ScenarioError` with one
    printable line for a file that cannot be used.
    """
    where = "scenario"
    doc: Mapping[str, Any] = {}
    if path is not None:
        where = f"scenario {path}"
        try:
            with open(path, "rb") as fh:
                doc = tomllib.load(fh)
        except FileNotFoundError:
            raise ScenarioError(f"{where}: no such file") from None
        except IsADirectoryError:
            raise ScenarioError(f"{where}: is a directory") from None
        except PermissionError:
            raise ScenarioError(f"{where}: permission denied") from None
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"{where}: invalid TOML: {exc}") from None
        except OSError as exc:
            raise ScenarioError(f"{where}: {exc.strerror or exc}") from None

    origin = _table(doc, "origin", where)
    uav = _table(doc, "uav", where)
    prop = _table(doc, "propulsion", where)
    lat0 = _number(origin, "lat_deg", DEFAULT_ORIGIN[0], f"{where}: origin")
    lon0 = _number(origin, "lon_deg", DEFAULT_ORIGIN[1], f"{where}: origin")
    alt0 = _number(origin, "alt_m", DEFAULT_ORIGIN[2], f"{where}: origin")
    if not -90.0 <= lat0 <= 90.0 or not -180.0 <= lon0 <= 180.0:
        raise ScenarioError(f"{where}: origin lat_deg/lon_deg out of range")

    if count is None:
        raw = uav.get("count", _DEFAULT_COUNT)
        if isinstance(raw, bool) or not isinstance(raw, int) or raw < 1:
            raise ScenarioError(f"{where}: uav.count must be a positive integer (got {raw!r})")
        count = raw
    if not 1 <= count <= 255:
        raise ScenarioError(f"{where}: vehicle count must be in 1..255 (got {count})")

    starts_raw = uav.get("start_pos_m", [list(p) for p in DEFAULT_START_POS_M])
    starts: list[tuple[float, float]] = []
    if not isinstance(starts_raw, Sequence) or isinstance(starts_raw, str):
        raise ScenarioError(f"{where}: uav.start_pos_m must be a list of [x, y] pairs")
    for k, pair in enumerate(starts_raw):
        if (
            not isinstance(pair, Sequence)
            or isinstance(pair, str)
            or len(pair) != 2
            or not all(
                isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c)
                for c in pair
            )
        ):
            raise ScenarioError(f"{where}: uav.start_pos_m[{k}] must be [x_m, y_m] numbers")
        starts.append((float(pair[0]), float(pair[1])))
    if not starts:
        starts.append((0.0, 0.0))
    while len(starts) < count:
        x, y = starts[-1]
        starts.append((x + _EXTRA_SPACING_M, y))

    limits = {
        "speed_max_m_s": _number(uav, "speed_max_m_s", 60.0, f"{where}: uav"),
        "accel_max_m_s2": _number(uav, "accel_max_m_s2", 5.0, f"{where}: uav"),
        "jerk_max_m_s3": _number(uav, "jerk_max_m_s3", 20.0, f"{where}: uav"),
    }
    for key, value in limits.items():
        if value <= 0.0:
            raise ScenarioError(f"{where}: uav.{key} must be positive (got {value})")
    defaults = Propulsion()
    propulsion = Propulsion(
        **{
            name: _number(prop, name, getattr(defaults, name), f"{where}: propulsion")
            for name in Propulsion.__dataclass_fields__
        }
    )
    try:
        personality = Personality.parse(personality)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None

    configs = []
    for i in range(count):
        east, north = starts[i]
        lat, lon, alt = pymap3d.enu2geodetic(east, north, 0.0, lat0, lon0, alt0)
        configs.append(
            VehicleConfig(
                instance=i,
                personality=personality,
                home_lat_deg=float(lat),
                home_lon_deg=float(lon),
                home_alt_m=float(alt),
                propulsion=propulsion,
                **limits,
            )
        )
    return configs
