"""Pure point-mass multirotor: state, flight modes, controller, battery.

Everything here is a pure function of explicit values — no IO, no clocks,
no globals — in the ruckig style ``state = step(state, inputs, dt_s)``.
Commands are pure too: ``arm(state, inputs) -> (state, Outcome)``.

Frame: local NED in metres relative to the vehicle's home (north, east,
down); ``pos_ned_m[2] = -altitude``. The ground is ``down = 0``.

Controller (per step, PX4/ArduPilot-like cascade):

* a *reference* (position, velocity, acceleration per axis) comes from the
  mode: the extrapolated offboard setpoint
  ``p + v·τ + ½ a·τ²`` (τ = time since the setpoint arrived, so a 20 Hz
  stream of a 60 m/s trajectory is not 3 m stale at the next physics
  step), or a hold/land/RTL target;
* position error → velocity correction through a square-root shaper
  (linear near the target, ``sqrt(2·a·e)`` far away, so big steps brake in
  time and never overshoot), added to the velocity feed-forward;
* velocity error → acceleration (gain ``KV``), added to the acceleration
  feed-forward; with ``KP_POS·KV = ω²`` and ``KV = 2ω`` the error dynamics
  are critically damped (ω = 2 rad/s);
* limits, like ruckig's per-DOF limits so any trajectory ruckig produced
  with the same limits is flyable exactly: acceleration and jerk are
  clipped per axis (MPC_ACC_HOR_MAX, MPC_JERK_MAX), horizontal speed by
  its norm (MPC_XY_VEL_MAX), vertical speed by MPC_Z_VEL_MAX_UP/_DN.

Vectors are 3-tuples of floats: for one vehicle, scalar float arithmetic is
several times faster than numpy on length-3 arrays (numpy pays ~1 µs per
operation), and the fleet loop stays well inside the benchmark targets.

Battery: while airborne and armed, energy grows by ``P(V)·dt`` with the
docs/design.md §4 propulsion power at horizontal speed V; current is ``P / U`` at
the pack voltage ``U = cells · (4.2 − 0.7·used_fraction)`` V.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional


from . import aero
from .state import (ACCEPTED, HOLD_LIKE, AirInputs, FlightParams, Mode, OptVec3, Outcome, Result, RtlPhase, Setpoint,
                    StepInputs, Vec3, VehicleState, updated)

__all__ = [
    "Mode",
    "RtlPhase",
    "Result",
    "Outcome",
    "Setpoint",
    "FlightParams",
    "StepInputs",
    "VehicleState",
    "step",
    "arm",
    "disarm",
    "takeoff",
    "set_mode",
    "accept_setpoint",
    "make_setpoint",
    "stop_point",
    "attitude_rad",
    "GRAVITY_M_S2",
]

_ZERO3 = (0.0, 0.0, 0.0)
_NONE3 = (None, None, None)

GRAVITY_M_S2 = 9.80665
KP_POS = 1.0  # 1/s, position error → velocity correction (linear region)
KV = 4.0  # 1/s, velocity error → acceleration
CORR_ACCEL_FRACTION = 0.5  # share of the acceleration limit the position shaper may use
MAX_EXTRAPOLATION_S = 1.0
YAW_RATE_MAX_RAD_S = math.radians(90.0)
FORCE_DISARM_MAGIC = 21196.0
_VOLT_FULL_CELL = 4.2
_VOLT_SAG_CELL = 0.7


# ---------------------------------------------------------------- helpers


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _sqrt_shaper(err_m: float, kp: float, accel: float) -> float:
    """Velocity magnitude (m/s) for a position error magnitude ``err_m`` ≥ 0."""
    lin = accel / (kp * kp)
    if err_m <= lin:
        return kp * err_m
    return math.sqrt(2.0 * accel * (err_m - 0.5 * lin))


def stop_point(state: VehicleState, params: FlightParams) -> Vec3:
    """Where the vehicle comes to rest braking at half the acceleration limit."""
    a = max(CORR_ACCEL_FRACTION * params.acc_max_m_s2, 1e-3)
    (n, e, d), (vn, ve, vd) = state.pos_ned_m, state.vel_ned_m_s
    stop = (n + vn * abs(vn) / (2 * a), e + ve * abs(ve) / (2 * a), d + vd * abs(vd) / (2 * a))
    return (stop[0], stop[1], min(stop[2], 0.0))


def _return_point(state: VehicleState, inputs: StepInputs) -> tuple[float, float]:
    """Where RTL goes: the nearest of home and the rally points (north, east about home)."""
    n, e = state.pos_ned_m[0], state.pos_ned_m[1]
    return min(((0.0, 0.0), *inputs.rally_ne_m), key=lambda p: math.hypot(n - p[0], e - p[1]))


def _enter(state: VehicleState, mode: Mode, inputs: StepInputs, **changes) -> VehicleState:
    params = inputs.params
    fields = dict(
        mode=mode,
        mode_since_s=state.t_s,
        guided_takeoff=False,
        rtl_phase=None,
        setpoint_in_mode=False,
    )
    if mode in HOLD_LIKE or mode in (Mode.LAND, Mode.OFFBOARD, Mode.MISSION):
        fields["hold_ned_m"] = stop_point(state, params) if not state.landed else state.pos_ned_m
    if mode is Mode.RTL:
        alt = state.altitude_m
        target = _return_point(state, inputs)
        fields["rtl_target_ne_m"] = target
        far = math.hypot(state.pos_ned_m[0] - target[0], state.pos_ned_m[1] - target[1]) > 2.0
        fields["rtl_alt_m"] = max(alt, params.rtl_alt_m) if far else alt
        if state.landed or not far:
            fields["rtl_phase"] = RtlPhase.DESCEND
        elif alt < params.rtl_alt_m - 0.5:
            fields["rtl_phase"] = RtlPhase.CLIMB
        else:
            fields["rtl_phase"] = RtlPhase.RETURN
        sp = stop_point(state, params)
        fields["hold_ned_m"] = (sp[0], sp[1], state.pos_ned_m[2])
    fields.update(changes)
    return replace(state, **fields)


# ---------------------------------------------------------------- commands


def arm(state: VehicleState, inputs: StepInputs) -> tuple[VehicleState, Outcome]:
    """Arm on the ground; arming an armed vehicle is a no-op success."""
    if state.armed:
        return state, ACCEPTED
    if not state.landed:
        return state, Outcome(Result.TEMPORARILY_REJECTED, "Arming denied: not landed")
    if state.mode in (Mode.RTL, Mode.LAND) and inputs.ardupilot:
        return state, Outcome(Result.TEMPORARILY_REJECTED, "Arming denied: mode not armable")
    hold = state.pos_ned_m
    return replace(state, armed=True, landed_since_s=None, hold_ned_m=hold), ACCEPTED


def disarm(state: VehicleState, force: bool = False) -> tuple[VehicleState, Outcome]:
    """Disarm on the ground; in the air only when forced (it then falls)."""
    if not state.armed:
        return state, ACCEPTED
    if not state.landed and not force:
        return state, Outcome(Result.TEMPORARILY_REJECTED, "Disarming denied: not landed")
    return replace(state, armed=False, guided_takeoff=False, landed_since_s=None), ACCEPTED


def takeoff(
    state: VehicleState, inputs: StepInputs, alt_m: Optional[float], guided: bool = False
) -> tuple[VehicleState, Outcome]:
    """Take off to ``alt_m`` above home (``None``: MIS_TAKEOFF_ALT).

    ``guided=False`` is PX4's AUTO.TAKEOFF (then Hold); ``guided=True`` is
    ArduPilot's NAV_TAKEOFF inside GUIDED (stays in GUIDED).
    """
    if not state.armed:
        return state, Outcome(Result.TEMPORARILY_REJECTED, "Takeoff denied: disarmed")
    alt = inputs.params.takeoff_alt_m if alt_m is None else alt_m
    if guided:
        if state.mode is not Mode.OFFBOARD:
            return state, Outcome(Result.TEMPORARILY_REJECTED, "Takeoff denied: not in GUIDED")
        if not state.landed:
            return state, Outcome(Result.TEMPORARILY_REJECTED, "Takeoff denied: already flying")
        new = replace(
            state,
            guided_takeoff=True,
            takeoff_target_alt_m=alt,
            hold_ned_m=(state.pos_ned_m[0], state.pos_ned_m[1], -alt),
            setpoint_in_mode=False,
        )
        return new, ACCEPTED
    new = _enter(state, Mode.TAKEOFF, inputs, takeoff_target_alt_m=alt)
    new = replace(new, hold_ned_m=(state.pos_ned_m[0], state.pos_ned_m[1], -alt))
    return new, ACCEPTED


def set_mode(state: VehicleState, inputs: StepInputs, mode: Mode) -> tuple[VehicleState, Outcome]:
    """Switch flight mode; OFFBOARD needs a live setpoint stream on PX4.

    On the ground RTL is refused (there is nothing to return from), and so is
    LAND while disarmed (armed, it is how a landed vehicle disarms): a stray
    command would otherwise leave a parked vehicle in a mode that then shapes
    its next arming and take-off."""
    if mode is state.mode:
        return state, ACCEPTED
    if state.landed and (mode is Mode.RTL or (mode is Mode.LAND and not state.armed)):
        return state, Outcome(Result.DENIED, f"{mode.value} denied: on the ground")
    if mode is Mode.OFFBOARD and not inputs.ardupilot:
        sp = state.setpoint
        if sp is None or state.t_s - sp.t_s > inputs.params.offboard_loss_s:
            return state, Outcome(Result.TEMPORARILY_REJECTED, "Offboard denied: no setpoint stream")
    if mode is Mode.TAKEOFF:
        if not state.armed:
            return state, Outcome(Result.TEMPORARILY_REJECTED, "Takeoff denied: disarmed")
        return takeoff(state, inputs, None)
    return _enter(state, mode, inputs), ACCEPTED


def accept_setpoint(state: VehicleState, sp: Setpoint) -> VehicleState:
    """Store an (already validated) offboard setpoint (``updated``, not ``replace``: this runs for every one)."""
    return updated(state, {"setpoint": sp, "setpoint_in_mode": state.setpoint_in_mode or state.mode is Mode.OFFBOARD})


def _pick(values: Vec3, type_mask: int, first_bit: int, bound: float) -> Optional[OptVec3]:
    """The used fields of one vector (None where ignored), or None when a used one is not finite or beyond
    ``bound`` (``abs(x) <= bound`` is False for NaN, so one comparison checks both)."""
    x = None if type_mask & first_bit else float(values[0])
    y = None if type_mask & (first_bit << 1) else float(values[1])
    z = None if type_mask & (first_bit << 2) else float(values[2])
    # unrolled (this runs three times for every setpoint of every vehicle)
    if (x is not None and not abs(x) <= bound) or (y is not None and not abs(y) <= bound) \
            or (z is not None and not abs(z) <= bound):
        return None
    return x, y, z


def make_setpoint(
    t_s: float,
    type_mask: int,
    pos: Vec3,
    vel: Vec3,
    acc: Vec3,
    yaw_rad: float,
    yaw_rate_rad_s: float,
) -> tuple[Optional[Setpoint], str]:
    """Validate SET_POSITION_TARGET_LOCAL_NED fields → (setpoint, "") or (None, why).

    type_mask bits (POSITION_TARGET_TYPEMASK): 1/2/4 ignore x/y/z position,
    8/16/32 velocity, 64/128/256 acceleration, 512 force (unsupported),
    1024 yaw, 2048 yaw rate. Used fields must be finite and plausible.
    """
    if not type_mask & 0x3FF:  # position, velocity and acceleration all used (the bridge's stream): _pick unrolled
        px, py, pz = float(pos[0]), float(pos[1]), float(pos[2])
        if not (abs(px) <= 1.0e6 and abs(py) <= 1.0e6 and abs(pz) <= 1.0e6):
            return None, "position not finite or out of range"
        vx, vy, vz = float(vel[0]), float(vel[1]), float(vel[2])
        if not (abs(vx) <= 500.0 and abs(vy) <= 500.0 and abs(vz) <= 500.0):
            return None, "velocity not finite or out of range"
        ax, ay, az = float(acc[0]), float(acc[1]), float(acc[2])
        if not (abs(ax) <= 200.0 and abs(ay) <= 200.0 and abs(az) <= 200.0):
            return None, "acceleration not finite or out of range"
        p, v, a = (px, py, pz), (vx, vy, vz), (ax, ay, az)
    else:
        if type_mask & 512:
            return None, "force setpoints unsupported"
        p, v, a, why = _pick_all(type_mask, pos, vel, acc)
        if why:
            return None, why
    yaw = None
    if not type_mask & 1024:
        if not math.isfinite(yaw_rad) or abs(yaw_rad) > 100.0:
            return None, "yaw not finite"
        yaw = float(yaw_rad)
    yaw_rate = None
    if not type_mask & 2048:
        if not math.isfinite(yaw_rate_rad_s) or abs(yaw_rate_rad_s) > 100.0:
            return None, "yaw rate not finite"
        yaw_rate = float(yaw_rate_rad_s)
    return Setpoint(t_s, p, v, a, yaw, yaw_rate), ""


def _pick_all(type_mask: int, pos: Vec3, vel: Vec3, acc: Vec3) -> tuple:
    """``(p, v, a, "")`` of a setpoint that ignores some field, or ``(None, None, None, why)``."""
    p = _pick(pos, type_mask, 1, 1.0e6)
    if p is None:
        return None, None, None, "position not finite or out of range"
    v = _pick(vel, type_mask, 8, 500.0)
    if v is None:
        return None, None, None, "velocity not finite or out of range"
    a = _pick(acc, type_mask, 64, 200.0)
    if a is None:
        return None, None, None, "acceleration not finite or out of range"
    if p == _NONE3 and v == _NONE3 and a == _NONE3:
        return None, None, None, "setpoint ignores every axis"
    return p, v, a, ""


# ---------------------------------------------------------------- reference


@dataclass(slots=True)
class _Ref:
    pos: list  # per axis float | None
    vel: list
    acc: list
    vel_fb: list  # per axis: use velocity feedback?
    xy_limit: float
    z_up: float
    z_dn: float


def _reference(state: VehicleState, inputs: StepInputs) -> _Ref:
    p = inputs.params
    mode = state.mode
    hold = state.hold_ned_m
    xy_lim, z_up, z_dn = p.xy_vel_max_m_s, p.z_vel_up_m_s, p.z_vel_dn_m_s
    fb = [True, True, True]
    if mode is Mode.OFFBOARD and not state.guided_takeoff:
        sp = state.setpoint
        live = sp is not None and (state.setpoint_in_mode or not inputs.ardupilot)
        if live:
            tau = min(max(state.t_s - sp.t_s, 0.0), MAX_EXTRAPOLATION_S)
            pos, vel, acc = [None] * 3, [0.0] * 3, [0.0] * 3
            for k in range(3):
                pk, vk, ak = sp.pos_ned_m[k], sp.vel_ned_m_s[k], sp.acc_ned_m_s2[k]
                a0 = ak or 0.0
                v0 = vk or 0.0
                acc[k] = a0
                if pk is not None:
                    pos[k] = pk + v0 * tau + 0.5 * a0 * tau * tau
                    vel[k] = v0 + a0 * tau
                elif vk is not None:
                    vel[k] = v0 + a0 * tau
                elif ak is not None:
                    fb[k] = False  # acceleration only: open loop
            return _Ref(pos, vel, acc, fb, xy_lim, z_up, z_dn)
        return _Ref(list(hold), [0.0] * 3, [0.0] * 3, fb, min(xy_lim, p.xy_cruise_m_s), z_up, z_dn)
    if mode is Mode.OFFBOARD and state.guided_takeoff:
        return _Ref(list(hold), [0.0] * 3, [0.0] * 3, fb, min(xy_lim, p.xy_cruise_m_s),
                    min(z_up, p.takeoff_speed_m_s), z_dn)
    if mode is Mode.TAKEOFF:
        return _Ref(list(hold), [0.0] * 3, [0.0] * 3, fb, min(xy_lim, p.xy_cruise_m_s),
                    min(z_up, p.takeoff_speed_m_s), z_dn)
    if mode is Mode.LAND or (mode is Mode.RTL and state.rtl_phase is RtlPhase.DESCEND):
        target = state.rtl_target_ne_m if mode is Mode.RTL else (hold[0], hold[1])
        rate = p.land_speed_m_s if state.altitude_m <= p.land_alt2_m else max(p.z_vel_dn_m_s, p.land_speed_m_s)
        return _Ref([target[0], target[1], None], [0.0, 0.0, rate], [0.0] * 3, fb,
                    min(xy_lim, p.xy_cruise_m_s), z_up, rate)
    if mode is Mode.RTL:
        z = -state.rtl_alt_m
        if state.rtl_phase is RtlPhase.CLIMB:
            return _Ref([hold[0], hold[1], z], [0.0] * 3, [0.0] * 3, fb, min(xy_lim, p.xy_cruise_m_s), z_up, z_dn)
        tn, te = state.rtl_target_ne_m
        return _Ref([tn, te, z], [0.0] * 3, [0.0] * 3, fb, min(xy_lim, p.xy_cruise_m_s), z_up, z_dn)
    if mode is Mode.MISSION:  # hold_ned_m is the current item's target (sitl.mission.follow sets it)
        limit = p.xy_cruise_m_s if state.speed_limit_m_s is None else state.speed_limit_m_s
        return _Ref(list(hold), [0.0] * 3, [0.0] * 3, fb, min(xy_lim, limit), z_up, z_dn)
    # hold-like modes
    return _Ref(list(hold), [0.0] * 3, [0.0] * 3, fb, min(xy_lim, p.xy_cruise_m_s), z_up, z_dn)


# ---------------------------------------------------------------- step


def _failsafe_mode(action: int, ardupilot: bool) -> Optional[Mode]:
    if action in (0, 1, 2) and not ardupilot:
        return Mode.RTL  # Position/Altitude/Stabilized need RC; without one PX4's mode fallback ends in Return
    return {0: Mode.POSCTL, 1: Mode.ALTCTL, 2: Mode.HOLD, 3: Mode.RTL, 4: Mode.LAND, 5: Mode.HOLD}.get(action)


def _mode_logic(state: VehicleState, inputs: StepInputs) -> VehicleState:
    """Mode transitions that happen by themselves (failsafe, takeoff done, RTL phases)."""
    p = inputs.params
    mode = state.mode
    if mode is Mode.OFFBOARD and state.armed and not state.guided_takeoff:
        sp = state.setpoint
        watching = not inputs.ardupilot or state.setpoint_in_mode
        if watching and (sp is None or state.t_s - sp.t_s > p.offboard_loss_s):
            action = p.offboard_loss_action
            count = state.failsafe_count + 1
            if action in (6, 7):
                new, _ = disarm(state, force=True)
                return replace(new, failsafe_count=count, failsafe_at_s=state.t_s)
            target = _failsafe_mode(action, inputs.ardupilot) or Mode.HOLD
            return _enter(state, target, inputs, failsafe_count=count, failsafe_at_s=state.t_s)
    if state.guided_takeoff and abs(state.altitude_m - state.takeoff_target_alt_m) < 0.1:
        return replace(state, guided_takeoff=False, setpoint_in_mode=False)
    if mode is Mode.TAKEOFF and abs(state.altitude_m - state.takeoff_target_alt_m) < 0.1:
        held = _enter(state, Mode.HOLD, inputs)
        return replace(held, hold_ned_m=(state.hold_ned_m[0], state.hold_ned_m[1], -state.takeoff_target_alt_m))
    if mode is Mode.RTL:
        if state.rtl_phase is RtlPhase.CLIMB and abs(state.altitude_m - state.rtl_alt_m) < 0.5:
            return replace(state, rtl_phase=RtlPhase.RETURN)
        if (
            state.rtl_phase is RtlPhase.RETURN
            and math.hypot(state.pos_ned_m[0] - state.rtl_target_ne_m[0],
                           state.pos_ned_m[1] - state.rtl_target_ne_m[1]) < 1.0
            and state.horizontal_speed_m_s < 1.0
        ):
            return replace(state, rtl_phase=RtlPhase.DESCEND)
    return state


def _integrate_free_fall(state: VehicleState, dt: float) -> VehicleState:
    (n, e, d), (vn, ve, vd) = state.pos_ned_m, state.vel_ned_m_s
    vd2 = vd + GRAVITY_M_S2 * dt
    d2 = d + 0.5 * (vd + vd2) * dt
    n2, e2 = n + vn * dt, e + ve * dt
    if d2 >= 0.0:
        return updated(state, {"t_s": state.t_s + dt, "pos_ned_m": (n2, e2, 0.0), "vel_ned_m_s": _ZERO3,
                               "acc_ned_m_s2": _ZERO3, "landed": True, "power_w": 0.0})
    return updated(state, {"t_s": state.t_s + dt, "pos_ned_m": (n2, e2, d2), "vel_ned_m_s": (vn, ve, vd2),
                           "acc_ned_m_s2": (0.0, 0.0, GRAVITY_M_S2), "power_w": 0.0})


def step(state: VehicleState, inputs: StepInputs, dt_s: float, air: AirInputs | None = None) -> VehicleState:
    """Advance one vehicle by ``dt_s`` seconds of sim time. Pure.

    ``air`` None: still air and a perfect estimate, the ideal point mass (the same arithmetic as before
    weather existed, so such flights are unchanged to the bit). Otherwise the controller flies on the
    estimate and the truth feels drag, wind and the tilt limit (:mod:`sitl.aero`).
    """
    p = inputs.params
    t = state.t_s + dt_s
    if not state.armed:
        if state.landed:
            if state.t_s == t:
                return state
            # on the ground, disarmed: the step of most vehicles before take-off and after landing (``updated``,
            # the same state as ``replace`` makes at a tenth of its cost)
            return updated(state, {"t_s": t, "vel_ned_m_s": _ZERO3, "acc_ned_m_s2": _ZERO3, "power_w": 0.0})
        return _integrate_free_fall(state, dt_s)

    state = _mode_logic(state, inputs)
    if air is not None:
        state = aero.position_failsafe(state, inputs, air, _enter)
    if not state.armed:  # failsafe disarmed
        return _integrate_free_fall(state, dt_s) if not state.landed else updated(state, {"t_s": t})
    seen = state if air is None else aero.estimated(state, air)
    ref = _reference(seen, inputs)
    (n, e, d), (vn, ve, vd), (an, ae, ad) = seen.pos_ned_m, seen.vel_ned_m_s, state.acc_ned_m_s2
    a_lim = p.acc_max_m_s2
    a_corr = CORR_ACCEL_FRACTION * a_lim

    # ---- horizontal velocity target
    pn, pe = ref.pos[0], ref.pos[1]
    vtn, vte = ref.vel[0], ref.vel[1]
    if pn is not None and pe is not None:
        en, ee = pn - n, pe - e
        err = math.hypot(en, ee)
        if err > 1e-9:
            s = _sqrt_shaper(err, KP_POS, a_corr) / err
            vtn += en * s
            vte += ee * s
    else:
        if pn is not None:
            en = pn - n
            vtn += math.copysign(_sqrt_shaper(abs(en), KP_POS, a_corr), en)
        if pe is not None:
            ee = pe - e
            vte += math.copysign(_sqrt_shaper(abs(ee), KP_POS, a_corr), ee)
    sp_h = math.hypot(vtn, vte)
    if sp_h > ref.xy_limit:
        k = ref.xy_limit / sp_h
        vtn, vte = vtn * k, vte * k
    # ---- vertical velocity target (down positive)
    vtd = ref.vel[2]
    if ref.pos[2] is not None:
        ed = ref.pos[2] - d
        vtd += math.copysign(_sqrt_shaper(abs(ed), KP_POS, a_corr), ed)
    vtd = _clip(vtd, -ref.z_up, ref.z_dn)

    # ---- acceleration command, per-axis limits, then jerk limit
    fb = ref.vel_fb
    acn = ref.acc[0] + (KV * (vtn - vn) if fb[0] else 0.0)
    ace = ref.acc[1] + (KV * (vte - ve) if fb[1] else 0.0)
    acd = ref.acc[2] + (KV * (vtd - vd) if fb[2] else 0.0)
    acn, ace, acd = _clip(acn, -a_lim, a_lim), _clip(ace, -a_lim, a_lim), _clip(acd, -a_lim, a_lim)
    dj = p.jerk_max_m_s3 * dt_s
    an2 = an + _clip(acn - an, -dj, dj)
    ae2 = ae + _clip(ace - ae, -dj, dj)
    ad2 = ad + _clip(acd - ad, -dj, dj)

    landed = state.landed
    landed_since = state.landed_since_s
    if landed:
        climbing = ad2 < -0.05 or vtd < -0.05
        if not climbing:
            # sitting on the ground: no sliding, no sinking
            new = updated(state, {"t_s": t, "vel_ned_m_s": _ZERO3, "acc_ned_m_s2": _ZERO3,
                                  "pos_ned_m": (state.pos_ned_m[0], state.pos_ned_m[1], 0.0), "power_w": 0.0})
            return _auto_disarm(new, inputs)
        landed = False
        landed_since = None
        an2, ae2 = 0.0, 0.0  # lift off vertically

    integral = state.vel_integral_ned_m_s2
    if air is None:
        vn2, ve2, vd2 = vn + 0.5 * (an + an2) * dt_s, ve + 0.5 * (ae + ae2) * dt_s, vd + 0.5 * (ad + ad2) * dt_s
        sp2 = math.hypot(vn2, ve2)
        if sp2 > p.xy_vel_max_m_s:
            k = p.xy_vel_max_m_s / sp2
            vn2, ve2 = vn2 * k, ve2 * k
        vd2 = _clip(vd2, -max(p.z_vel_up_m_s, p.takeoff_speed_m_s), max(p.z_vel_dn_m_s, p.land_speed_m_s))
        n2 = n + 0.5 * (vn + vn2) * dt_s
        e2 = e + 0.5 * (ve + ve2) * dt_s
        d2 = d + 0.5 * (vd + vd2) * dt_s
        air_n = air_e = 0.0
    else:
        (n2, e2, d2), (vn2, ve2, vd2), integral = aero.integrate(
            state, inputs, air, (an2, ae2, ad2), (vtn - vn, vte - ve, vtd - vd), (vn, ve, vd), dt_s)
        air_n, air_e = air.wind_ned_m_s[0], air.wind_ned_m_s[1]
    if d2 >= 0.0 and vd2 >= 0.0:
        # touchdown
        d2, vn2, ve2, vd2, an2, ae2, ad2 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        landed = True
        landed_since = t
    elif d2 > 0.0:
        d2 = 0.0

    yaw, yaw_rate = yaw_step(state, landed, dt_s)

    # ---- battery
    if landed:
        power = 0.0
    else:
        power = inputs.propulsion.power_w(math.hypot(vn2 - air_n, ve2 - air_e))  # at airspeed
    energy = state.energy_used_j + power * dt_s
    volt = _pack_voltage(energy, p)
    charge = state.charge_used_c + (power / volt) * dt_s

    new = updated(state, {"t_s": t, "pos_ned_m": (n2, e2, d2), "vel_ned_m_s": (vn2, ve2, vd2),
                          "acc_ned_m_s2": (an2, ae2, ad2), "yaw_rad": yaw, "yaw_rate_rad_s": yaw_rate,
                          "landed": landed, "landed_since_s": landed_since, "energy_used_j": energy,
                          "charge_used_c": charge, "power_w": power,
                          "vel_integral_ned_m_s2": integral if not landed else _ZERO3})
    return _auto_disarm(new, inputs) if landed else new


def yaw_step(state: VehicleState, landed: bool, dt_s: float) -> tuple[float, float]:
    """(yaw, yaw rate) after the step: OFFBOARD's yaw or yaw-rate setpoint, else the heading is kept."""
    yaw = state.yaw_rad
    yaw_rate = 0.0
    sp = state.setpoint
    if state.mode is Mode.OFFBOARD and sp is not None and not state.guided_takeoff:
        if sp.yaw_rad is not None:
            err = math.remainder(sp.yaw_rad - yaw, 2.0 * math.pi)
            yaw_rate = _clip(err / dt_s, -YAW_RATE_MAX_RAD_S, YAW_RATE_MAX_RAD_S) if not landed else 0.0
        elif sp.yaw_rate_rad_s is not None and not landed:
            yaw_rate = _clip(sp.yaw_rate_rad_s, -YAW_RATE_MAX_RAD_S, YAW_RATE_MAX_RAD_S)
    return math.remainder(yaw + yaw_rate * dt_s, 2.0 * math.pi), yaw_rate


def _auto_disarm(state: VehicleState, inputs: StepInputs) -> VehicleState:
    """Disarm COM_DISARM_LAND seconds after touchdown (PX4 land detector)."""
    delay = inputs.params.disarm_land_s
    if state.landed_since_s is None or delay <= 0.0 or state.t_s - state.landed_since_s < delay:
        return state
    new = replace(state, armed=False, landed_since_s=None, guided_takeoff=False)
    if not inputs.ardupilot and new.mode in (Mode.LAND, Mode.RTL, Mode.TAKEOFF):
        new = _enter(new, Mode.HOLD, inputs)  # PX4 is back in Hold after an auto-disarm
    return new


def _pack_voltage(energy_j: float, params: FlightParams) -> float:
    used = min(max(energy_j / max(params.battery_energy_j, 1.0), 0.0), 1.0)
    return params.battery_cells * (_VOLT_FULL_CELL - _VOLT_SAG_CELL * used)


def pack_voltage_v(state: VehicleState, params: FlightParams) -> float:
    """Battery pack voltage for ``state`` (V)."""
    return _pack_voltage(state.energy_used_j, params)


def attitude_rad(state: VehicleState) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a multirotor producing the state's acceleration."""
    an, ae, ad = state.acc_ned_m_s2
    yaw = state.yaw_rad
    c, s = math.cos(yaw), math.sin(yaw)
    fwd = c * an + s * ae
    right = -s * an + c * ae
    up = GRAVITY_M_S2 - ad
    if up < 0.1:
        up = 0.1
    pitch = math.atan2(-fwd, up)
    roll = math.atan2(right * math.cos(pitch), up)
    return roll, pitch, yaw


def attitude_quaternion(state: VehicleState) -> tuple[float, float, float, float]:
    """(w, x, y, z) of :func:`attitude_rad`'s roll, pitch, yaw (ATTITUDE_QUATERNION)."""
    roll, pitch, yaw = attitude_rad(state)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
