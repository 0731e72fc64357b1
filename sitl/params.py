"""The parameter table each personality exposes over the parameter protocol.

Values are stored by *key* (the PX4 name, SI units). A personality's wire
table maps wire names onto keys with a scale (ArduPilot's ``RTL_ALT`` is
``RTL_RETURN_ALT`` in cm). PX4 encodes INT32 values byte-wise into the
``param_value`` float, ArduPilot casts them (MAVLink parameter protocol,
"parameter encoding"); :func:`encode_wire` / :func:`decode_wire` do both.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass

from .config import Personality, VehicleConfig

__all__ = [
    "ParamSpec",
    "REAL32",
    "INT32",
    "param_table",
    "default_values",
    "encode_wire",
    "decode_wire",
    "KEYS",
    "defaults_from_wire",
]

INT32 = 6  # MAV_PARAM_TYPE_INT32
REAL32 = 9  # MAV_PARAM_TYPE_REAL32


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter on the wire.

    ``wire = value(key) * scale``; ``min``/``max`` bound the *wire* value;
    ``read_only`` parameters answer reads and refuse writes.
    """

    name: str
    key: str
    type: int
    min: float
    max: float
    scale: float = 1.0
    read_only: bool = False


# key: (type, min, max, default or None when derived from the config, meaning)
_KEY_SPECS: dict[str, tuple[int, float, float, float | None, str]] = {
    "MIS_TAKEOFF_ALT": (REAL32, 0.5, 1000.0, 2.5, "takeoff altitude above home, m"),
    "RTL_RETURN_ALT": (REAL32, 0.0, 1000.0, 60.0, "return altitude above home, m"),
    "COM_OF_LOSS_T": (REAL32, 0.05, 60.0, 1.0, "offboard setpoint loss timeout, s"),
    "COM_OBL_RC_ACT": (INT32, 0, 7, 5, "offboard-loss action: 0 Position 1 Altitude 2 Manual "
                       "3 Return 4 Land 5 Hold 6 Terminate 7 Disarm"),
    "COM_DISARM_LAND": (REAL32, -1.0, 20.0, 2.0, "auto-disarm after landing, s (<= 0 off)"),
    "MPC_XY_VEL_MAX": (REAL32, 0.5, 200.0, None, "horizontal speed limit, m/s"),
    "MPC_XY_CRUISE": (REAL32, 0.5, 200.0, None, "Hold/RTL approach speed, m/s"),
    "MPC_ACC_HOR_MAX": (REAL32, 0.1, 100.0, None, "acceleration limit per axis, m/s^2"),
    "MPC_JERK_MAX": (REAL32, 0.1, 1000.0, None, "jerk limit per axis, m/s^3"),
    "MPC_TILTMAX_AIR": (REAL32, 20.0, 89.0, 45.0, "maximum tilt in air, deg (bounds the thrust's horizontal "
                        "acceleration when the world has weather)"),
    "MPC_XY_VEL_I_ACC": (REAL32, 0.0, 60.0, 0.4, "horizontal velocity integral gain, 1/s^2 (takes up wind)"),
    "MPC_Z_VEL_MAX_UP": (REAL32, 0.1, 50.0, 5.0, "climb rate limit, m/s"),
    "MPC_Z_VEL_MAX_DN": (REAL32, 0.1, 50.0, 3.0, "descent rate limit, m/s"),
    "MPC_TKO_SPEED": (REAL32, 0.1, 50.0, 3.0, "takeoff climb rate, m/s"),
    "MPC_LAND_SPEED": (REAL32, 0.1, 10.0, 1.0, "final landing descent rate, m/s"),
    "MPC_LAND_ALT2": (REAL32, 0.0, 100.0, 5.0, "below this altitude land at MPC_LAND_SPEED, m"),
    "BAT1_CAPACITY": (REAL32, 100.0, 1.0e6, 10000.0, "battery capacity, mAh"),
    "BAT1_N_CELLS": (INT32, 1, 14, 6, "battery cells in series"),
    "GF_ACTION": (INT32, 0, 5, 2, "geofence breach action: 0 None 1 Warning 2 Hold 3 Return 4 Terminate 5 Land"),
    "FENCE_ACTION": (INT32, 0, 5, 1, "ArduCopter fence breach action: 0 Report only 1 RTL or Land 2 Always Land "
                     "3 SmartRTL or RTL or Land 4 Brake or Land 5 SmartRTL or Land"),
    # PX4 failsafes (sitl.failsafe), as v1.14 ships them
    "NAV_DLL_ACT": (INT32, 0, 6, 0, "GCS connection loss action: 0 Disabled 1 Hold 2 Return 3 Land 5 Terminate 6 Disarm"),
    "COM_DL_LOSS_T": (INT32, 5, 300, 10, "GCS connection loss timeout (no GCS HEARTBEAT), s"),
    "BAT_LOW_THR": (REAL32, 0.12, 0.5, 0.15, "low battery: remaining fraction below this warns"),
    "BAT_CRIT_THR": (REAL32, 0.05, 0.25, 0.07, "critical battery: remaining fraction"),
    "BAT_EMERGEN_THR": (REAL32, 0.03, 0.1, 0.05, "emergency battery: remaining fraction"),
    "COM_LOW_BAT_ACT": (INT32, 0, 3, 0, "battery action: 0 Warning 1 Return 2 Land 3 Return at critical, land at "
                        "emergency"),
    # ArduCopter failsafes (4.5 defaults); listed by the ardupilot personality only
    "FS_GCS_ENABLE": (INT32, 0, 7, 0, "GCS failsafe: 0 Disabled 1 RTL 2 RTL (continue in AUTO) 3 SmartRTL or RTL "
                      "4 SmartRTL or Land 5 Land 6 DO_LAND_START or RTL 7 Brake or Land"),
    "FS_GCS_TIMEOUT": (REAL32, 2.0, 120.0, 5.0, "GCS failsafe timeout (no HEARTBEAT from SYSID_MYGCS 255), s"),
    "BATT_LOW_VOLT": (REAL32, 0.0, 120.0, 10.5, "low battery voltage, V (0 off)"),
    "BATT_CRIT_VOLT": (REAL32, 0.0, 120.0, 0.0, "critical battery voltage, V (0 off)"),
    "BATT_LOW_MAH": (REAL32, 0.0, 1.0e6, 0.0, "low battery remaining capacity, mAh (0 off)"),
    "BATT_CRIT_MAH": (REAL32, 0.0, 1.0e6, 0.0, "critical battery remaining capacity, mAh (0 off)"),
    "BATT_FS_LOW_ACT": (INT32, 0, 7, 0, "low battery action: 0 None 1 Land 2 RTL 3 SmartRTL or RTL 4 SmartRTL or Land "
                        "5 Terminate 6 DO_LAND_START or RTL 7 Brake or Land"),
    "BATT_FS_CRT_ACT": (INT32, 0, 7, 0, "critical battery action (values as BATT_FS_LOW_ACT)"),
    "MAV_SYS_ID": (INT32, 1, 255, None, "MAVLink system id (read-only here)"),
}

KEYS: tuple[str, ...] = tuple(_KEY_SPECS)


def default_values(config: VehicleConfig) -> dict[str, float]:
    """Key → value for one vehicle: built-in defaults, derived limits, overrides."""
    values: dict[str, float] = {}
    for key, (_type, _lo, _hi, default, _doc) in _KEY_SPECS.items():
        if default is not None:
            values[key] = float(default)
    headroom = config.control_headroom
    values["MPC_XY_VEL_MAX"] = config.speed_max_m_s * headroom
    values["MPC_XY_CRUISE"] = min(15.0, config.speed_max_m_s)
    values["MPC_ACC_HOR_MAX"] = config.accel_max_m_s2 * headroom
    values["MPC_JERK_MAX"] = config.jerk_max_m_s3 * headroom
    values["MAV_SYS_ID"] = float(config.sysid)
    for key, value in config.param_defaults.items():
        if key not in _KEY_SPECS:
            raise ValueError(f"unknown parameter {key!r} in param_defaults (known: {', '.join(KEYS)})")
        kind, lo, hi, _default, _doc = _KEY_SPECS[key]
        value = float(value)
        if not math.isfinite(value) or not lo <= value <= hi:
            raise ValueError(f"parameter {key} = {value} outside [{lo}, {hi}]")
        if kind == INT32 and value != int(value):
            raise ValueError(f"parameter {key} must be an integer (got {value})")
        values[key] = value
    return values


# Each personality's own failsafe parameters; the other one does not list them (sitl.failsafe reads the right set).
_PX4_ONLY = frozenset({"NAV_DLL_ACT", "COM_DL_LOSS_T", "BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR",
                       "COM_LOW_BAT_ACT", "GF_ACTION"})
_ARDUPILOT_ONLY = frozenset({"FENCE_ACTION", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "BATT_LOW_VOLT", "BATT_CRIT_VOLT", "BATT_LOW_MAH",
                             "BATT_CRIT_MAH", "BATT_FS_LOW_ACT", "BATT_FS_CRT_ACT"})


def _key_table(skip: frozenset[str]) -> tuple[ParamSpec, ...]:
    return tuple(
        ParamSpec(key, key, kind, float(lo), float(hi), read_only=(key == "MAV_SYS_ID"))
        for key, (kind, lo, hi, _d, _doc) in _KEY_SPECS.items() if key not in skip
    )


def _px4_table() -> tuple[ParamSpec, ...]:
    return _key_table(_ARDUPILOT_ONLY)


def _ardupilot_table() -> tuple[ParamSpec, ...]:
    aliases = (
        ParamSpec("PILOT_TKOFF_ALT", "MIS_TAKEOFF_ALT", REAL32, 50.0, 100000.0, 100.0),
        ParamSpec("RTL_ALT", "RTL_RETURN_ALT", INT32, 0.0, 100000.0, 100.0),
        ParamSpec("WPNAV_SPEED", "MPC_XY_CRUISE", REAL32, 50.0, 20000.0, 100.0),
        ParamSpec("LAND_SPEED", "MPC_LAND_SPEED", INT32, 10.0, 1000.0, 100.0),
        ParamSpec("GUID_TIMEOUT", "COM_OF_LOSS_T", REAL32, 0.05, 60.0),
        ParamSpec("ANGLE_MAX", "MPC_TILTMAX_AIR", INT32, 2000.0, 8900.0, 100.0),
        ParamSpec("DISARM_DELAY", "COM_DISARM_LAND", INT32, 0.0, 127.0),
        ParamSpec("SYSID_THISMAV", "MAV_SYS_ID", INT32, 1.0, 255.0, read_only=True),
        ParamSpec("BATT_CAPACITY", "BAT1_CAPACITY", INT32, 100.0, 1.0e6),
    )
    return aliases + _key_table(_PX4_ONLY)


_TABLES = {Personality.PX4: _px4_table(), Personality.ARDUPILOT: _ardupilot_table()}


def param_table(personality: Personality) -> tuple[ParamSpec, ...]:
    """The wire table, in PARAM_VALUE index order."""
    return _TABLES[personality]


_F = struct.Struct("<f")
_I = struct.Struct("<i")


def encode_wire(personality: Personality, spec: ParamSpec, wire_value: float) -> float:
    """The float to put in ``param_value`` for ``wire_value``."""
    if spec.type == INT32:
        ivalue = int(round(wire_value))
        if personality is Personality.PX4:
            return _F.unpack(_I.pack(ivalue))[0]
        return float(ivalue)
    return float(wire_value)


def decode_wire(personality: Personality, spec: ParamSpec, param_value: float) -> float:
    """Inverse of :func:`encode_wire`; may return NaN/inf for the caller to refuse."""
    if spec.type == INT32 and personality is Personality.PX4:
        try:
            return float(_I.unpack(_F.pack(param_value))[0])
        except (OverflowError, struct.error):
            return math.nan
    return float(param_value)


def defaults_from_wire(personality: Personality, wire: Mapping[str, float]) -> dict[str, float]:
    """``param_defaults`` (key → value) for wire names and wire values, as PARAM_SET would take them.

    ValueError ``NAME=VALUE: what is wrong`` for a name the personality does not list, a read-only one,
    a value out of its wire range or a fraction for an integer parameter.
    """
    specs = {spec.name: spec for spec in param_table(personality)}
    out: dict[str, float] = {}
    for name, value in wire.items():
        spec = specs.get(name)
        if spec is None:
            raise ValueError(f"{name}={value:g}: no such {personality.value} parameter (docs/sitl.md lists them)")
        if spec.read_only:
            raise ValueError(f"{name}={value:g}: read-only")
        if not math.isfinite(value) or not spec.min <= value <= spec.max:
            raise ValueError(f"{name}={value:g}: outside [{spec.min:g}, {spec.max:g}]")
        if spec.type == INT32 and value != int(value):
            raise ValueError(f"{name}={value:g}: must be a whole number")
        out[spec.key] = value / spec.scale
    return out
