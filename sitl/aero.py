"""The vehicle in moving air: drag at airspeed, the tilt limit, a velocity integrator, flying on the estimate.

Used by :func:`sitl.model.step` when the world has weather or sensor errors (``air`` given); without
them the SITL stays the ideal point mass. The physics, per unit mass (NED, m/s²):

    a_true = thrust − c·|v − w|·(v − w)                       (c = Propulsion.drag_per_m, w the wind)
    thrust = a_cmd + c·|v̂|·v̂ + i                              (v̂ the estimated velocity)
    |thrust_h| ≤ g·tan(MPC_TILTMAX_AIR),   i' = MPC_XY_VEL_I_ACC·(v_target − v̂)

The controller knows its airframe's drag curve in still air (that is what made the point mass exact)
but not the wind; the velocity integral, bounded by the same tilt budget (anti-windup), takes up the
wind's steady part as PX4's ``MPC_XY_VEL_I_ACC`` does, and what the tilt limit cannot supply shows as
tracking error. The controller's position and velocity are the estimate (truth + the sensors' error);
the true state is what is integrated.

Position loss: without a fix for ``POSITION_LOSS_S`` (PX4's ``COM_POS_FS_DELAY``, 1 s) while airborne
in a mode that needs a position, the vehicle fails safe into Land, as PX4 does when it has no position
estimate and no RC.
"""

from __future__ import annotations

import math
from dataclasses import replace

from .state import AirInputs, Mode, StepInputs, Vec3, VehicleState, updated

__all__ = ["POSITION_LOSS_S", "estimated", "integrate", "position_failsafe"]

GRAVITY_M_S2 = 9.80665
POSITION_LOSS_S = 1.0
_ZERO = (0.0, 0.0, 0.0)
_NEEDS_POSITION = frozenset({Mode.OFFBOARD, Mode.HOLD, Mode.POSCTL, Mode.RTL, Mode.TAKEOFF})


def estimated(state: VehicleState, air: AirInputs) -> VehicleState:
    """The state as the controller sees it (only position and velocity differ)."""
    if air.est_offset_ned_m == _ZERO and air.est_vel_offset_ned_m_s == _ZERO:
        return state
    (n, e, d), (on, oe, od) = state.pos_ned_m, air.est_offset_ned_m
    (vn, ve, vd), (wn, we, wd) = state.vel_ned_m_s, air.est_vel_offset_ned_m_s
    return updated(state, {"pos_ned_m": (n + on, e + oe, d + od), "vel_ned_m_s": (vn + wn, ve + we, vd + wd)})


def position_failsafe(state: VehicleState, inputs: StepInputs, air: AirInputs, enter) -> VehicleState:
    """Track how long the fix has been gone; fail safe into Land after :data:`POSITION_LOSS_S`."""
    if air.position_ok:
        return state if state.position_lost_since_s is None else replace(state, position_lost_since_s=None)
    since = state.t_s if state.position_lost_since_s is None else state.position_lost_since_s
    if (state.armed and not state.landed and state.mode in _NEEDS_POSITION
            and state.t_s - since >= POSITION_LOSS_S):
        return enter(state, Mode.LAND, inputs, position_lost_since_s=since, position_failsafe=True,
                     failsafe_count=state.failsafe_count + 1, failsafe_at_s=state.t_s)
    return state if state.position_lost_since_s == since else replace(state, position_lost_since_s=since)


def _drag(c: float, v: Vec3) -> Vec3:
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return c * speed * v[0], c * speed * v[1], c * speed * v[2]


def integrate(state: VehicleState, inputs: StepInputs, air: AirInputs, acc_cmd: Vec3, vel_error: Vec3,
              vel_seen: Vec3, dt_s: float) -> tuple[Vec3, Vec3, Vec3]:
    """The true (position, velocity) after ``dt_s`` and the new velocity integral."""
    p = inputs.params
    c = inputs.propulsion.drag_per_m
    lim = GRAVITY_M_S2 * math.tan(math.radians(p.tilt_max_deg))
    ki = p.vel_i_acc
    i_n, i_e, i_d = state.vel_integral_ned_m_s2
    i_n += ki * vel_error[0] * dt_s
    i_e += ki * vel_error[1] * dt_s
    i_d += ki * vel_error[2] * dt_s
    i_h = math.hypot(i_n, i_e)
    if i_h > lim:
        i_n, i_e = i_n * lim / i_h, i_e * lim / i_h
    i_d = min(max(i_d, -lim), lim)
    ff = _drag(c, vel_seen)
    tn, te, td = acc_cmd[0] + ff[0] + i_n, acc_cmd[1] + ff[1] + i_e, acc_cmd[2] + ff[2] + i_d
    th = math.hypot(tn, te)
    if th > lim:
        tn, te = tn * lim / th, te * lim / th
    (n, e, d), (vn, ve, vd) = state.pos_ned_m, state.vel_ned_m_s
    wn, we, wd = air.wind_ned_m_s
    dn, de, dd = _drag(c, (vn - wn, ve - we, vd - wd))
    vn2, ve2, vd2 = vn + (tn - dn) * dt_s, ve + (te - de) * dt_s, vd + (td - dd) * dt_s
    pos = (n + 0.5 * (vn + vn2) * dt_s, e + 0.5 * (ve + ve2) * dt_s, d + 0.5 * (vd + vd2) * dt_s)
    return pos, (vn2, ve2, vd2), (i_n, i_e, i_d)
