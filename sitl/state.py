"""The SITL vehicle's values: modes, command results, setpoints, flight parameters, inputs and the state.

All frozen; :mod:`sitl.model` holds the pure functions over them (``step``, the commands).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple, Optional

from .config import Propulsion

__all__ = ["FENCE_ACTION_AS_GF", "AirInputs", "Estimate", "FailsafeParams", "FlightParams", "Mode", "Outcome", "Result", "RtlPhase", "Setpoint", "StepInputs", "VehicleState", "updated"]

Vec3 = tuple[float, float, float]
OptVec3 = tuple[Optional[float], Optional[float], Optional[float]]


class Mode(enum.Enum):
    """Flight modes, personality-neutral (see ``sitl.personality`` for wire numbers)."""

    MANUAL = "manual"  # PX4 MANUAL/STABILIZED, ArduPilot STABILIZE: no RC here → holds
    ALTCTL = "altctl"  # PX4 ALTCTL, ArduPilot ALT_HOLD: holds
    POSCTL = "posctl"  # PX4 POSCTL, ArduPilot POSHOLD: holds
    HOLD = "hold"  # PX4 AUTO.LOITER, ArduPilot LOITER/BRAKE
    TAKEOFF = "takeoff"  # PX4 AUTO.TAKEOFF (ArduPilot takes off inside GUIDED)
    LAND = "land"
    RTL = "rtl"
    OFFBOARD = "offboard"  # PX4 OFFBOARD, ArduPilot GUIDED
    MISSION = "mission"  # PX4 AUTO.MISSION, ArduPilot AUTO: sitl.mission moves hold_ned_m along the items


HOLD_LIKE = frozenset({Mode.MANUAL, Mode.ALTCTL, Mode.POSCTL, Mode.HOLD})


class RtlPhase(enum.Enum):
    CLIMB = "climb"
    RETURN = "return"
    DESCEND = "descend"


class Result(enum.IntEnum):
    """MAV_RESULT values used for command outcomes."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


# ArduCopter's FENCE_ACTION as the PX4 GF_ACTION response the SITL flies (1 warning, 2 Hold, 3 Return, 5 Land):
# report only -> warning; RTL or Land, SmartRTL or RTL or Land, SmartRTL or Land -> Return (RTL lands where
# it cannot return); always Land -> Land; Brake or Land -> Hold (a stop in place).
FENCE_ACTION_AS_GF = {0: 1, 1: 3, 2: 5, 3: 3, 4: 2, 5: 3}


@dataclass(frozen=True, slots=True)
class Outcome:
    result: Result
    text: str = ""

    @property
    def ok(self) -> bool:
        return self.result is Result.ACCEPTED


ACCEPTED = Outcome(Result.ACCEPTED)


@dataclass(frozen=True, slots=True)
class Setpoint:
    """An offboard setpoint as received; ``None`` marks an ignored field.

    ``t_s`` is the sim time it arrived; it is extrapolated from there.
    """

    t_s: float
    pos_ned_m: OptVec3 = (None, None, None)
    vel_ned_m_s: OptVec3 = (None, None, None)
    acc_ned_m_s2: OptVec3 = (None, None, None)
    yaw_rad: Optional[float] = None
    yaw_rate_rad_s: Optional[float] = None


@dataclass(frozen=True, slots=True)
class FlightParams:
    """The parameter values ``step`` uses, SI units (built from the param table)."""

    takeoff_alt_m: float = 2.5
    rtl_alt_m: float = 60.0
    offboard_loss_s: float = 1.0
    offboard_loss_action: int = 5
    disarm_land_s: float = 2.0
    xy_vel_max_m_s: float = 60.0
    xy_cruise_m_s: float = 15.0
    acc_max_m_s2: float = 5.0
    jerk_max_m_s3: float = 20.0
    tilt_max_deg: float = 45.0
    vel_i_acc: float = 0.4
    z_vel_up_m_s: float = 5.0
    z_vel_dn_m_s: float = 3.0
    takeoff_speed_m_s: float = 3.0
    land_speed_m_s: float = 1.0
    land_alt2_m: float = 5.0
    battery_capacity_mah: float = 10000.0
    battery_cells: int = 6
    geofence_action: int = 2

    @classmethod
    def from_values(cls, values: dict[str, float], ardupilot: bool = False) -> "FlightParams":
        """From a key → value dict as held by ``sitl.params``; ``ardupilot``: the fence action is FENCE_ACTION's."""
        return cls(
            takeoff_alt_m=values["MIS_TAKEOFF_ALT"],
            rtl_alt_m=values["RTL_RETURN_ALT"],
            offboard_loss_s=values["COM_OF_LOSS_T"],
            offboard_loss_action=int(values["COM_OBL_RC_ACT"]),
            disarm_land_s=values["COM_DISARM_LAND"],
            xy_vel_max_m_s=values["MPC_XY_VEL_MAX"],
            xy_cruise_m_s=values["MPC_XY_CRUISE"],
            acc_max_m_s2=values["MPC_ACC_HOR_MAX"],
            jerk_max_m_s3=values["MPC_JERK_MAX"],
            tilt_max_deg=values["MPC_TILTMAX_AIR"],
            vel_i_acc=values["MPC_XY_VEL_I_ACC"],
            z_vel_up_m_s=values["MPC_Z_VEL_MAX_UP"],
            z_vel_dn_m_s=values["MPC_Z_VEL_MAX_DN"],
            takeoff_speed_m_s=values["MPC_TKO_SPEED"],
            land_speed_m_s=values["MPC_LAND_SPEED"],
            land_alt2_m=values["MPC_LAND_ALT2"],
            battery_capacity_mah=values["BAT1_CAPACITY"],
            battery_cells=int(values["BAT1_N_CELLS"]),
            geofence_action=(FENCE_ACTION_AS_GF[int(values["FENCE_ACTION"])] if ardupilot
                             else int(values["GF_ACTION"])),
        )

    @property
    def battery_energy_j(self) -> float:
        """Usable pack energy at the nominal 3.7 V per cell."""
        return self.battery_capacity_mah * 3.6 * 3.7 * self.battery_cells


@dataclass(frozen=True, slots=True)
class FailsafeParams:
    """What :mod:`sitl.failsafe` reads: PX4's and ArduCopter's GCS-loss and battery parameters (their defaults)."""

    dll_action: int = 0  # NAV_DLL_ACT
    dl_loss_s: float = 10.0  # COM_DL_LOSS_T
    bat_low: float = 0.15  # BAT_LOW_THR, remaining fraction
    bat_crit: float = 0.07  # BAT_CRIT_THR
    bat_emergency: float = 0.05  # BAT_EMERGEN_THR
    low_bat_action: int = 0  # COM_LOW_BAT_ACT
    gcs_enable: int = 0  # FS_GCS_ENABLE
    gcs_timeout_s: float = 5.0  # FS_GCS_TIMEOUT
    low_volt_v: float = 10.5  # BATT_LOW_VOLT (0 off)
    crit_volt_v: float = 0.0  # BATT_CRIT_VOLT
    low_mah: float = 0.0  # BATT_LOW_MAH, remaining (0 off)
    crit_mah: float = 0.0  # BATT_CRIT_MAH
    low_action: int = 0  # BATT_FS_LOW_ACT
    crit_action: int = 0  # BATT_FS_CRT_ACT

    @classmethod
    def from_values(cls, values: dict[str, float]) -> "FailsafeParams":
        """From a key → value dict as held by ``sitl.params``."""
        return cls(
            int(values["NAV_DLL_ACT"]), values["COM_DL_LOSS_T"], values["BAT_LOW_THR"], values["BAT_CRIT_THR"],
            values["BAT_EMERGEN_THR"], int(values["COM_LOW_BAT_ACT"]), int(values["FS_GCS_ENABLE"]),
            values["FS_GCS_TIMEOUT"], values["BATT_LOW_VOLT"], values["BATT_CRIT_VOLT"], values["BATT_LOW_MAH"],
            values["BATT_CRIT_MAH"], int(values["BATT_FS_LOW_ACT"]), int(values["BATT_FS_CRT_ACT"]),
        )


@dataclass(frozen=True, slots=True)
class StepInputs:
    """What ``step`` needs besides the state: parameters and airframe."""

    params: FlightParams = FlightParams()
    propulsion: Propulsion = Propulsion()
    ardupilot: bool = False
    """ArduPilot semantics: GUIDED needs no setpoint to enter and only fails
    safe after a setpoint arrived in it; no arming in RTL/LAND; no switch to
    Hold after an auto-disarm. PX4 otherwise."""
    rally_ne_m: tuple[tuple[float, float], ...] = ()
    """Rally points (north, east about home, m): RTL goes to the nearest of them and home."""
    failsafe: FailsafeParams = FailsafeParams()
    """GCS-loss and battery failsafes (:func:`sitl.failsafe.check`; offboard loss is in ``params``)."""


@dataclass(frozen=True)
class VehicleState:
    """Complete state of one simulated vehicle (local NED about home).

    Not slotted: a ``__dict__`` lets :func:`updated` copy a state in one C call, where the slots' frozen
    ``__init__`` sets its 30 fields one ``object.__setattr__`` at a time (``sitl.fleetstep`` makes a state per
    vehicle and physics step, ``model.accept_setpoint`` one per setpoint)."""

    t_s: float = 0.0
    pos_ned_m: Vec3 = (0.0, 0.0, 0.0)
    vel_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    acc_ned_m_s2: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    armed: bool = False
    landed: bool = True
    mode: Mode = Mode.HOLD
    mode_since_s: float = 0.0
    hold_ned_m: Vec3 = (0.0, 0.0, 0.0)
    takeoff_target_alt_m: float = 0.0
    guided_takeoff: bool = False  # ArduPilot: climbing inside GUIDED after NAV_TAKEOFF
    rtl_phase: Optional[RtlPhase] = None
    rtl_alt_m: float = 0.0
    setpoint: Optional[Setpoint] = None
    setpoint_in_mode: bool = False  # a setpoint arrived since OFFBOARD/GUIDED was entered
    landed_since_s: Optional[float] = None
    energy_used_j: float = 0.0
    charge_used_c: float = 0.0
    power_w: float = 0.0
    failsafe_count: int = 0
    failsafe_at_s: Optional[float] = None
    vel_integral_ned_m_s2: Vec3 = (0.0, 0.0, 0.0)  # the velocity loop's integral term (weather only)
    position_lost_since_s: Optional[float] = None  # no GPS fix since (weather only)
    position_failsafe: bool = False
    rtl_target_ne_m: tuple[float, float] = (0.0, 0.0)  # RTL: home or the nearest rally point (north, east)
    speed_limit_m_s: Optional[float] = None  # MISSION: horizontal speed from DO_CHANGE_SPEED (None: MPC_XY_CRUISE)
    battery_level: int = 0  # sitl.failsafe.Battery: the worst level reached (announced once each)
    datalink_lost: bool = False  # sitl.failsafe: the GCS-loss failsafe fired and no GCS HEARTBEAT came since

    @property
    def altitude_m(self) -> float:
        return -self.pos_ned_m[2]

    @property
    def horizontal_speed_m_s(self) -> float:
        return math.hypot(self.vel_ned_m_s[0], self.vel_ned_m_s[1])

    @property
    def in_air(self) -> bool:
        return not self.landed


_new, _set = object.__new__, object.__setattr__


def updated(state: VehicleState, changes: dict) -> VehicleState:
    """``dataclasses.replace(state, **changes)`` without the frozen ``__init__``: a copy of the state's fields
    with ``changes`` (field name → value; the names must be fields) over them. The state has no
    ``__post_init__``, so nothing is skipped. The copied dict becomes the new state's (one copy, not two
    updates of an empty one: a third less time)."""
    fields_ = state.__dict__.copy()
    fields_.update(changes)
    new = _new(VehicleState)
    _set(new, "__dict__", fields_)
    return new


@dataclass(frozen=True, slots=True)
class AirInputs:
    """What the air and the sensors do to one physics step (``None`` in ``step``: still air, perfect sensors).

    ``wind_ned_m_s``: the air's velocity; ``est_offset_ned_m`` / ``est_vel_offset_ned_m_s``: the estimate
    the controller flies on minus the truth; ``position_ok``: the estimator has a position (a GPS fix).
    """

    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    est_offset_ned_m: Vec3 = (0.0, 0.0, 0.0)
    est_vel_offset_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    position_ok: bool = True


class Estimate(NamedTuple):
    """What a vehicle in weather reports as its position and velocity (``Vehicle.seen``; without weather the
    state itself): the truth plus the estimate's errors. ``sitl.fleetstep`` makes one per vehicle and step,
    which is cheaper than a whole :class:`VehicleState` (and a named tuple cheaper than a frozen dataclass)."""

    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
