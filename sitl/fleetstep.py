"""One physics step of a whole fleet: the numeric inner loop of every vehicle with weather in one numpy pass.

:func:`sitl.model.step` is the readable single-vehicle step; with N vehicles in weather, calling it N times
costs N times the Python overhead of the controller, the drag, the wind filters and the GPS errors (about
70 µs per vehicle and step). :class:`FleetStep` splits each step in three:

1. per vehicle, in Python, what is discrete: the mission and failsafe checks (``sitl.services``,
   ``sitl.failsafe``), the mode logic and the position failsafe, and the controller's reference (which
   mode flies to what: ``model._reference``);
2. for all vehicles at once, in numpy: the weather and sensor errors (:class:`sitl.airfleet.AirFleet`), the
   position and velocity shapers, the acceleration and jerk limits, the drag and tilt-limited thrust of
   :mod:`sitl.aero`, the integration, touch-down and the battery — structure-of-arrays, one row per vehicle;
3. per vehicle again: the new state, the yaw (``model.yaw_step``), auto-disarm and the STATUSTEXTs.

A vehicle airborne and armed takes this path; one on the ground or falling takes ``model.step`` with the
air its row computed, and a vehicle without weather or sensor errors always steps alone (``Vehicle.advance``:
the ideal point mass, unchanged to the bit). Either way a vehicle's flight equals the one it flies stepped
alone, to floating-point tolerance (tests/unit/test_fleet_step.py): the same arithmetic in the same order,
where only numpy's ``hypot``/``exp``/``log`` may round the last bit differently from ``math``'s.

The MAVLink side stays per vehicle: services, streams, failsafe announcements and missions are untouched.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from . import aero, failsafe, model, services
from .airfleet import AirFleet
from .state import AirInputs, Estimate, Mode

if TYPE_CHECKING:
    from .vehicle import Vehicle

__all__ = ["FleetStep"]

_OK, _LOST = AirInputs(), AirInputs(position_ok=False)
_ESTIMATED_ALTITUDE = frozenset({Mode.LAND, Mode.RTL})  # the only modes whose reference reads the (estimated) altitude
_NAN = math.nan


def _ref_row(ref) -> tuple:
    """A reference as one row: position (NaN where free), velocity, acceleration, feedback, limits."""
    p = ref.pos
    return (_NAN if p[0] is None else p[0], _NAN if p[1] is None else p[1], _NAN if p[2] is None else p[2],
            *ref.vel, *ref.acc, *ref.vel_fb, ref.xy_limit, ref.z_up, ref.z_dn)


def _shaper(err_m: np.ndarray, kp: float, accel: np.ndarray) -> np.ndarray:
    """``model._sqrt_shaper`` on arrays."""
    lin = accel / (kp * kp)
    return np.where(err_m <= lin, kp * err_m, np.sqrt(np.maximum(2.0 * accel * (err_m - 0.5 * lin), 0.0)))


def _clip(x: np.ndarray, lo, hi) -> np.ndarray:
    """``model._clip`` on arrays (lo wins when lo > hi, as there)."""
    return np.where(x < lo, lo, np.where(x > hi, hi, x))


def _drag(c: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``aero._drag`` on (M, 3) velocities: c·|v|·v."""
    speed = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
    return (c * speed)[:, None] * v


class _Params:
    """Per-row parameters (M,) of the vehicles' current inputs, rebuilt when any vehicle's inputs change."""

    def __init__(self, vehicles: list["Vehicle"]) -> None:
        self.key = [id(v.inputs) for v in vehicles]
        rows = []
        for v in vehicles:
            p, q = v.inputs.params, v.inputs.propulsion
            rows.append((p.acc_max_m_s2, p.jerk_max_m_s3, aero.GRAVITY_M_S2 * math.tan(math.radians(p.tilt_max_deg)),
                         p.vel_i_acc, q.drag_per_m, max(p.battery_energy_j, 1.0), float(p.battery_cells),
                         q.blade_profile_power_w, q.induced_power_w, q.tip_speed_m_s, q.induced_velocity_m_s,
                         q.fuselage_drag_ratio, q.air_density_kg_m3, q.rotor_solidity, q.rotor_disc_area_m2))
        a = np.array(rows).reshape(len(vehicles), 15).T
        (self.acc_max, self.jerk_max, self.tilt_lim, self.ki, self.drag, self.energy_j, self.cells,
         self.p0, self.pi, self.tip, self.v0, self.d0, self.rho, self.sol, self.area) = a

    def power_w(self, speed: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """``Propulsion.power_w`` on arrays, for ``rows``."""
        v2 = speed * speed
        v0 = self.v0[rows]
        v0_2 = v0 * v0
        tip = self.tip[rows]
        u2 = tip * tip
        blade = self.p0[rows] * (1.0 + 3.0 * v2 / u2)
        inner = np.sqrt(1.0 + v2 * v2 / (4.0 * v0_2 * v0_2)) - v2 / (2.0 * v0_2)
        induced = self.pi[rows] * np.sqrt(np.maximum(inner, 0.0))
        parasite = 0.5 * self.d0[rows] * self.rho[rows] * self.sol[rows] * self.area[rows] * v2 * np.abs(speed)
        return blade + induced + parasite


class FleetStep:
    """Steps ``vehicles`` by ``dt_s``: those with an environment together, the others alone."""

    def __init__(self, vehicles: list["Vehicle"]) -> None:
        self.alone = [v for v in vehicles if v.env is None]
        self.vehicles = [v for v in vehicles if v.env is not None]
        self.air = AirFleet([v.env for v in self.vehicles]) if self.vehicles else None
        self._params = _Params(self.vehicles)

    def advance(self, dt_s: float) -> None:
        for v in self.alone:
            v.advance(dt_s)
        if self.vehicles:
            self._advance_air(dt_s)

    def _advance_air(self, dt_s: float) -> None:
        vehicles, air = self.vehicles, self.air
        # ---- 1. per vehicle: mission, failsafes
        before, notes = [], []
        for v in vehicles:
            services.mission_tick(v)
            services.mission_step(v)
            silence = None if v.gcs_heard_s is None else v.state.t_s - v.gcs_heard_s
            b, n = failsafe.check(v.state, v.inputs, silence)
            before.append(b)
            notes.append(n)
        x = np.array([(b.t_s, *b.pos_ned_m, *b.vel_ned_m_s, *b.acc_ned_m_s2, *b.vel_integral_ned_m_s2,
                       b.energy_used_j, b.charge_used_c, b.landed) for b in before]).reshape(len(before), 16)
        t, pos, vel, acc, integral = x[:, 0], x[:, 1:4], x[:, 4:7], x[:, 7:10], x[:, 10:13]
        energy, charge = x[:, 13], x[:, 14]
        air.advance(t, pos, vel, energy, x[:, 15] == 0.0, dt_s)
        # ---- 1b. per vehicle: mode logic, position failsafe, reference; the rest step alone
        ok = air.position_ok.tolist()
        rows, states, refs = [], [], []
        for k, (v, b) in enumerate(zip(vehicles, before)):
            if not b.armed or b.landed:  # on the ground or falling: the single step, in this row's air
                self._finish(v, b, model.step(b, v.inputs, dt_s, v.env.air), notes[k])
                continue
            s = model._mode_logic(b, v.inputs)
            s = aero.position_failsafe(s, v.inputs, _OK if ok[k] else _LOST, model._enter)
            if not s.armed:  # a failsafe stopped the motors
                self._finish(v, b, model._integrate_free_fall(s, dt_s), notes[k])
                continue
            seen = aero.estimated(s, v.env.air) if s.mode in _ESTIMATED_ALTITUDE else s
            refs.append(_ref_row(model._reference(seen, v.inputs)))
            rows.append(k)
            states.append(s)
        if not rows:
            return
        r = np.array(rows)
        if self._params.key != [id(v.inputs) for v in vehicles]:
            self._params = _Params(vehicles)
        out = self._numeric(r, np.array(refs).reshape(len(rows), 15), t[r], pos[r], vel[r], acc[r], integral[r],
                            energy[r], charge[r], dt_s)
        # ---- 3. per vehicle: the new state
        new_t = (t[r] + dt_s).tolist()
        for j, (k, s, o, t2) in enumerate(zip(rows, states, out.tolist(), new_t)):
            v = vehicles[k]
            landed = o[15] != 0.0
            yaw, yaw_rate = model.yaw_step(s, landed, dt_s)
            new = replace(s, t_s=t2, pos_ned_m=(o[0], o[1], o[2]), vel_ned_m_s=(o[3], o[4], o[5]),
                          acc_ned_m_s2=(o[6], o[7], o[8]), yaw_rad=yaw, yaw_rate_rad_s=yaw_rate, landed=landed,
                          landed_since_s=t2 if landed else None, energy_used_j=o[12], charge_used_c=o[13],
                          power_w=o[14], vel_integral_ned_m_s2=(o[9], o[10], o[11]) if not landed else (0.0, 0.0, 0.0))
            if landed:
                new = model._auto_disarm(new, v.inputs)
            v.state = new
            v.seen = Estimate((o[0] + o[16], o[1] + o[17], o[2] + o[18]), (o[3] + o[19], o[4] + o[20], o[5] + o[21]))
            for severity, text in failsafe.announce(before[k], new, notes[k]):
                v.statustext(severity, text)

    @staticmethod
    def _finish(v: "Vehicle", before, after, notes) -> None:
        v.state = after
        v.seen = aero.estimated(after, v.env.air)
        for severity, text in failsafe.announce(before, after, notes):
            v.statustext(severity, text)

    def _numeric(self, r: np.ndarray, ref: np.ndarray, t: np.ndarray, pos: np.ndarray, vel: np.ndarray,
                 acc: np.ndarray, integral: np.ndarray, energy: np.ndarray, charge: np.ndarray,
                 dt_s: float) -> np.ndarray:
        """The controller, the air physics and the battery of rows ``r`` (M,); ``ref`` (M, 15) from
        :func:`_ref_row`, state arrays (M,) / (M, 3). Returns (M, 22): position, velocity, acceleration,
        integral (3 each), energy, charge, power, landed (0/1), the estimate's position and velocity offsets
        (3 each)."""
        P, air = self._params, self.air
        off, voff, wind = air.offset[r], air.vel_offset[r], air.wind[r]
        seen_pos, seen_vel = pos + off, vel + voff  # what the controller flies on
        n, e, d = seen_pos[:, 0], seen_pos[:, 1], seen_pos[:, 2]
        a_lim = P.acc_max[r]
        a_corr = model.CORR_ACCEL_FRACTION * a_lim
        kp = model.KP_POS
        has = ~np.isnan(ref[:, 0:3])
        target = np.where(has, ref[:, 0:3], 0.0)
        # ---- horizontal velocity target: a joint shaper when both axes have a position, else per axis
        en, ee = target[:, 0] - n, target[:, 1] - e
        err = np.hypot(en, ee)
        big = err > 1e-9
        s = np.where(big, _shaper(err, kp, a_corr) / np.where(big, err, 1.0), 0.0)
        both = has[:, 0] & has[:, 1]
        vtn = ref[:, 3] + np.where(both, en * s, np.where(has[:, 0], np.copysign(_shaper(np.abs(en), kp, a_corr), en), 0.0))
        vte = ref[:, 4] + np.where(both, ee * s, np.where(has[:, 1], np.copysign(_shaper(np.abs(ee), kp, a_corr), ee), 0.0))
        sp_h = np.hypot(vtn, vte)
        xy_limit = ref[:, 12]
        over = sp_h > xy_limit
        k = xy_limit / np.where(over, sp_h, 1.0)
        vtn, vte = np.where(over, vtn * k, vtn), np.where(over, vte * k, vte)
        # ---- vertical velocity target (down positive)
        ed = target[:, 2] - d
        vtd = ref[:, 5] + np.where(has[:, 2], np.copysign(_shaper(np.abs(ed), kp, a_corr), ed), 0.0)
        vtd = _clip(vtd, -ref[:, 13], ref[:, 14])
        # ---- acceleration command, per-axis limits, then jerk limit
        fb = ref[:, 9:12] != 0.0
        vt = np.stack([vtn, vte, vtd], 1)
        cmd = ref[:, 6:9] + np.where(fb, model.KV * (vt - seen_vel), 0.0)
        lim = a_lim[:, None]
        cmd = _clip(cmd, -lim, lim)
        dj = (P.jerk_max[r] * dt_s)[:, None]
        acc2 = acc + _clip(cmd - acc, -dj, dj)
        # ---- aero.integrate: the integral, tilt-limited thrust, drag at airspeed
        tilt = P.tilt_lim[r]
        i = integral + (P.ki[r][:, None] * (vt - seen_vel)) * dt_s
        i_h = np.hypot(i[:, 0], i[:, 1])
        over = i_h > tilt
        safe_ih = np.where(over, i_h, 1.0)
        i_n = np.where(over, i[:, 0] * tilt / safe_ih, i[:, 0])
        i_e = np.where(over, i[:, 1] * tilt / safe_ih, i[:, 1])
        i_d = np.minimum(np.maximum(i[:, 2], -tilt), tilt)
        c = P.drag[r]
        thrust = acc2 + _drag(c, seen_vel) + np.stack([i_n, i_e, i_d], 1)
        th = np.hypot(thrust[:, 0], thrust[:, 1])
        over = th > tilt
        safe_th = np.where(over, th, 1.0)
        thrust[:, 0] = np.where(over, thrust[:, 0] * tilt / safe_th, thrust[:, 0])
        thrust[:, 1] = np.where(over, thrust[:, 1] * tilt / safe_th, thrust[:, 1])
        vel2 = vel + (thrust - _drag(c, vel - wind)) * dt_s
        pos2 = pos + 0.5 * (vel + vel2) * dt_s
        # ---- touchdown
        down = (pos2[:, 2] >= 0.0) & (vel2[:, 2] >= 0.0)
        pos2[:, 2] = np.where(down | (pos2[:, 2] > 0.0), 0.0, pos2[:, 2])
        vel2[down] = 0.0
        acc2[down] = 0.0
        # ---- battery, at airspeed
        airspeed = np.hypot(vel2[:, 0] - wind[:, 0], vel2[:, 1] - wind[:, 1])
        power = np.where(down, 0.0, P.power_w(airspeed, r))
        energy2 = energy + power * dt_s
        used = np.minimum(np.maximum(energy2 / P.energy_j[r], 0.0), 1.0)
        volt = P.cells[r] * (model._VOLT_FULL_CELL - model._VOLT_SAG_CELL * used)
        charge2 = charge + (power / volt) * dt_s
        integral2 = np.stack([i_n, i_e, i_d], 1)
        return np.concatenate([pos2, vel2, acc2, integral2, energy2[:, None], charge2[:, None], power[:, None],
                               down[:, None].astype(float), off, voff], 1)
