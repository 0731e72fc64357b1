"""The per-row parameters of :class:`sitl.fleetstep.FleetStep`'s numpy pass: each vehicle's inputs as (N,) arrays,
with the constants its formulas need computed once per set of inputs, in their order of operations (so the
pass's values equal the single step's to the bit)."""

from __future__ import annotations

import math
from operator import attrgetter
from typing import TYPE_CHECKING

import numpy as np

from . import aero, failsafe, model

if TYPE_CHECKING:
    from .vehicle import Vehicle

__all__ = ["FleetParams"]

_inputs_of = attrgetter("inputs")


class FleetParams:
    """Per-row parameters (N,) of the vehicles' current inputs, rebuilt when any vehicle's inputs change."""

    def __init__(self, vehicles: list["Vehicle"]) -> None:
        self.key = list(map(_inputs_of, vehicles))  # compared element by element: identity first, then value
        rows = []
        for v in vehicles:
            i = v.inputs
            p, q, f = i.params, i.propulsion, i.failsafe
            rows.append((p.acc_max_m_s2, p.jerk_max_m_s3, aero.GRAVITY_M_S2 * math.tan(math.radians(p.tilt_max_deg)),
                         p.vel_i_acc, q.drag_per_m, max(p.battery_energy_j, 1.0), float(p.battery_cells),
                         q.blade_profile_power_w, q.induced_power_w, q.tip_speed_m_s, q.induced_velocity_m_s,
                         q.fuselage_drag_ratio, q.air_density_kg_m3, q.rotor_solidity, q.rotor_disc_area_m2,
                         p.xy_vel_max_m_s, p.z_vel_up_m_s, p.z_vel_dn_m_s, max(p.z_vel_up_m_s, p.takeoff_speed_m_s),
                         max(p.z_vel_dn_m_s, p.land_speed_m_s), float(i.ardupilot),
                         f.gcs_timeout_s if i.ardupilot else f.dl_loss_s, f.bat_low, f.bat_crit, f.bat_emergency,
                         float(i.ardupilot or failsafe.gcs_loss_acts_px4(i)), p.offboard_loss_s))
        a = np.array(rows).reshape(len(vehicles), 27).T
        (self.acc_max, self.jerk_max, self.tilt_lim, self.ki, self.drag, self.energy_j, self.cells,
         self.p0, self.pi, self.tip, self.v0, self.d0, self.rho, self.sol, self.area,
         self.xy_max, self.z_up, self.z_dn, self.z_up_abs, self.z_dn_abs, ardupilot,
         self.gcs_timeout_s, self.bat_low, self.bat_crit, self.bat_emergency, gcs_acts, self.offboard_loss_s) = a
        self.ardupilot, self.gcs_acts = ardupilot != 0.0, gcs_acts != 0.0
        self.any_ardupilot = bool(self.ardupilot.any())
        low, crit, emergency = self.bat_low, self.bat_crit, self.bat_emergency
        self._bat_thr = (np.maximum(np.maximum(low, crit), emergency), np.maximum(crit, emergency), emergency)
        self._level_key, self._level_thr = None, None
        # power_w's per-row constants, in its order of operations (so its values are unchanged to the bit)
        v0_2 = self.v0 * self.v0
        self.u2, self.v0_4x, self.v0_2x = self.tip * self.tip, 4.0 * v0_2 * v0_2, 2.0 * v0_2
        self.parasite = 0.5 * self.d0 * self.rho * self.sol * self.area
        self.limits_positive = bool((self.acc_max > 0.0).all() and (self.jerk_max > 0.0).all())
        self.z_positive = bool((self.z_up > 0.0).all() and (self.z_dn > 0.0).all())
        self.neg_z_up_abs = -self.z_up_abs
        # the position shaper's constants (model._sqrt_shaper's, in its order of operations), for the joint
        # horizontal and the vertical shaper of all rows at once: each row twice
        a_corr = model.CORR_ACCEL_FRACTION * self.acc_max
        self._lin = a_corr / (model.KP_POS * model.KP_POS)
        self._half_lin, self._two_a = 0.5 * self._lin, 2.0 * a_corr
        self._shaper_all = tuple(np.concatenate((c, c)) for c in (self._lin, self._half_lin, self._two_a))
        self._limits_dt_s, self._limits = None, ()

    def shaper2(self, err_m: np.ndarray, r, m: int) -> np.ndarray:
        """``_shaper`` of (2M,) errors, the first M the rows ``r``' horizontal, the last M their vertical."""
        if isinstance(r, slice):
            lin, half_lin, two_a = self._shaper_all
        else:
            lin, half_lin, two_a = (np.concatenate((c[r], c[r])) for c in (self._lin, self._half_lin, self._two_a))
        kp = model.KP_POS
        return np.where(err_m <= lin, kp * err_m, np.sqrt(np.maximum(two_a * (err_m - half_lin), 0.0)))

    def accel_limits(self, r, dt_s: float) -> tuple:
        """(M, 1) each: the acceleration limit of rows ``r``, its negative, the jerk limit's step over ``dt_s``,
        its negative."""
        if dt_s != self._limits_dt_s:
            lim, dj = self.acc_max[:, None], (self.jerk_max * dt_s)[:, None]
            self._limits_dt_s, self._limits = dt_s, (lim, -lim, dj, -dj)
        return self._limits if isinstance(r, slice) else tuple(a[r] for a in self._limits)

    def power_w(self, speed: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """``Propulsion.power_w`` on arrays, for ``rows``."""
        v2 = speed * speed
        blade = self.p0[rows] * (1.0 + 3.0 * v2 / self.u2[rows])
        inner = np.sqrt(1.0 + v2 * v2 / self.v0_4x[rows]) - v2 / self.v0_2x[rows]
        induced = self.pi[rows] * np.sqrt(np.maximum(inner, 0.0))
        parasite = self.parasite[rows] * v2 * np.abs(speed)
        return blade + induced + parasite

    def failsafe_may_act(self, energy_j: np.ndarray, level: np.ndarray, silence_s: np.ndarray,
                         datalink_lost: np.ndarray) -> np.ndarray:
        """(N,) rows where ``failsafe.check`` may change the state or speak, as it decides: the GCS silent past its
        timeout (``silence_s`` NaN: none heard) where that is not yet marked and the loss has an action
        (NAV_DLL_ACT; a PX4 vehicle parked after its flight, silent for good, would otherwise ask every step), the
        datalink marked lost (``datalink_lost``, 0/1) and the GCS heard again, a PX4 battery past its recorded
        ``level`` (its arithmetic, so the gate and the check agree), and every ArduPilot row (its GCS action
        depends on the mode, its battery levels on the pack voltage and the charge; those rows ask the check
        itself)."""
        # check's PX4 level is 3, 2 or 1 below the emergency, critical or low fraction left, so it is past
        # ``level`` below the largest fraction that gives a higher level than ``level`` (whatever their order)
        key = level.tobytes()
        if key != self._level_key:
            thr = np.where(level == 0.0, self._bat_thr[0], np.where(level == 1.0, self._bat_thr[1],
                                                                    np.where(level == 2.0, self._bat_thr[2], -np.inf)))
            self._level_key, self._level_thr = key, thr
        act = (1.0 - energy_j / self.energy_j) < self._level_thr
        lost = silence_s > self.gcs_timeout_s
        if np.count_nonzero(datalink_lost):
            act |= (lost & (datalink_lost == 0.0) & self.gcs_acts) | ((datalink_lost != 0.0) & ~lost)
        else:
            act |= lost & self.gcs_acts
        return act | self.ardupilot if self.any_ardupilot else act
