"""One physics step of a whole fleet: the numeric inner loop of every airborne vehicle in one numpy pass.

:func:`sitl.model.step` is the readable single-vehicle step; with N vehicles, calling it N times costs N
times the Python overhead of the controller, the drag, the wind filters and the GPS errors. :class:`FleetStep`
splits each step in three:

1. per vehicle, in Python, what is discrete: the mission checks (``sitl.services``), the mode logic and the
   position failsafe. The GCS-loss and battery failsafes (``sitl.failsafe.check``) run only for the rows
   where they can act: a vectorised gate asks the same questions check asks first (is the GCS silent past its
   timeout, was the datalink lost, is the battery past its next level), with the same arithmetic;
2. for all vehicles at once, in numpy: the weather and sensor errors (:class:`sitl.airfleet.AirFleet`, rows
   with an environment), the offboard reference (the setpoint extrapolated, ``model._reference``; other
   modes' references stay per vehicle), the position and velocity shapers, the acceleration and jerk limits,
   then either the still-air integration of ``model.step`` or the drag and tilt-limited thrust of
   :mod:`sitl.aero`, touch-down and the battery — structure-of-arrays, one row per vehicle. Numpy's cost
   here is per operation (about a microsecond each on 40 rows), not per row, so the pass counts operations:
   where every row follows a setpoint with a position, a velocity and an acceleration (the usual step in
   flight) the references and the controller skip the masks of free axes; in still air nothing is added to the
   truth; the shaper's and the limits' per-row constants are computed once per set of inputs;
3. per vehicle again: the new state (``state.updated``, inlined; not ``dataclasses.replace``, which cost more than
   the whole numeric step), the yaw (``model.yaw_step``), auto-disarm and the STATUSTEXTs.

The rows' numbers stay in an array between steps; only the rows whose state was replaced since (a command, a
mission step) are read back from their states: a new setpoint (``Vehicle.setpoint_local``, which notes that the
state changed in its setpoints only) updates the row's setpoint in an array of their own, and a parked vehicle's
step (time on, motion zero) is written to the array. A vehicle following a live offboard setpoint skips the mode
logic's call (it would return the state itself), and a parked one the announcements' check. A row that followed
its setpoint last step, with its state unchanged since but for new setpoints, asks none of the per-vehicle
questions again: their answers are the same but the setpoint's age (and, in weather, the fix), which are
checked for all such rows at once; the others ask them in full.

A vehicle on the ground or falling takes ``model.step`` with the air its row computed; a few vehicles
(:data:`PASS_MIN`), in still air or in weather, step alone, where the pass would cost more than it saves. A
vehicle's flight equals the one it flies stepped alone: in still air to the bit (the same arithmetic in the same order; the
hypotenuses are ``math.hypot``'s, since numpy's rounds differently in about 0.5 % of cases), in weather to
floating-point tolerance (numpy's ``exp``/``log`` in the air's filters) — tests/unit/test_fleet_step.py.

The MAVLink side stays per vehicle: services, streams, failsafe announcements and missions are untouched.
"""

from __future__ import annotations

import math
from operator import attrgetter
from typing import TYPE_CHECKING

import numpy as np

from . import aero, failsafe, model, services
from .airfleet import AirFleet
from .fleetparams import FleetParams
from .mission import NO_FENCE as _NO_FENCE
from .state import AirInputs, Estimate, Mode, VehicleState as _VehicleState, updated as _updated

if TYPE_CHECKING:
    from .vehicle import Vehicle

__all__ = ["FleetStep", "PASS_MIN"]

_OK, _LOST = AirInputs(), AirInputs(position_ok=False)
_OFFBOARD = Mode.OFFBOARD
_ESTIMATED_ALTITUDE = frozenset({Mode.LAND, Mode.RTL})  # the only modes whose reference reads the (estimated) altitude
_NAN = math.nan
_new_state, _set_dict = object.__new__, object.__setattr__
_ZERO3 = (0.0, 0.0, 0.0)
_TWO_PI, _YAW_MAX = 2.0 * math.pi, model.YAW_RATE_MAX_RAD_S
_inputs_of, _state_of = attrgetter("inputs"), attrgetter("state")


def _ref_row(ref) -> tuple:
    """A reference as one row: position (NaN where free), velocity, acceleration, feedback, limits."""
    p = ref.pos
    return (_NAN if p[0] is None else p[0], _NAN if p[1] is None else p[1], _NAN if p[2] is None else p[2],
            *ref.vel, *ref.acc, *ref.vel_fb, ref.xy_limit, ref.z_up, ref.z_dn)


def _sp_row(sp) -> tuple:
    """An offboard setpoint as one row: its time, position, velocity, acceleration (NaN where ignored)."""
    row = (sp.t_s, *sp.pos_ned_m, *sp.vel_ned_m_s, *sp.acc_ned_m_s2)
    return tuple(_NAN if x is None else x for x in row) if None in row else row


def _hypot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``math.hypot`` per element: numpy's rounds differently in the last bit in about 0.5 % of cases."""
    return np.fromiter(map(math.hypot, x.tolist(), y.tolist()), float, len(x))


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


def _sub(r, idx, m: int):
    """Rows ``r`` (an index array, or ``slice(None)``: all ``m``) at positions ``idx`` (a list or an index array)."""
    if isinstance(r, slice):
        return r if len(idx) == m else np.asarray(idx, dtype=np.intp)
    return r[idx]


PASS_MIN = 24
"""Fewer vehicles than this step alone (``Vehicle.advance``, each with its own environment): the numpy pass costs
about 0.6 ms a step in still air and 1-1.7 ms in weather (the air's filters) whatever its size, which one
vehicle's scalar step (about 30 µs in still air, 60-100 µs in weather) only repays from about 20 vehicles on
(measured in-process), and a few vehicles at a high speed-up or in virtual time must stay fast. In still air the
flight is the same to the bit either way, in weather to floating-point tolerance (see the module docstring)."""


class FleetStep:
    """Steps ``vehicles`` by ``dt_s``: in one numpy pass (rows with an environment also step their air), or,
    for a few vehicles (fewer than ``pass_min``), each alone."""

    def __init__(self, vehicles: list["Vehicle"], pass_min: int = PASS_MIN) -> None:
        vehicles = list(vehicles)
        few = len(vehicles) < pass_min
        self.alone = vehicles if few else []
        self.vehicles = [] if few else vehicles
        self._weather = np.array([v.env is not None for v in self.vehicles], dtype=bool)
        self._wrows = np.flatnonzero(self._weather)
        self.air = AirFleet([self.vehicles[k].env for k in self._wrows.tolist()]) if len(self._wrows) else None
        self._params = FleetParams(self.vehicles)
        # (N, 10) each row's offboard setpoint (_sp_row) where spobj[k] is not None: the setpoint it holds
        self._sp = np.full((len(self.vehicles), 10), np.nan)
        self._spobj: list = [None] * len(self.vehicles)
        # per row, whether its setpoint leaves a position, velocity or acceleration free (NaN); how many such rows
        self._sp_part = [True] * len(self.vehicles)
        self._sp_partial = len(self.vehicles)
        # (N,) rows that followed their live setpoint last step (no mode logic, not landed): while their state is
        # the one written then, or it with new setpoints, they skip the per-vehicle questions of part 1b
        self._follow = np.zeros(len(self.vehicles), dtype=bool)
        # (N, 18) numbers of each row's state (see advance), valid for the rows whose state is still the one
        # written there last step: most rows most steps, so only the others are read back from their states
        self._x = np.zeros((len(self.vehicles), 18))
        self._wrote: list = [None] * len(self.vehicles)

    def advance(self, dt_s: float) -> None:
        for v in self.alone:
            v.advance(dt_s)
        vehicles, air, n = self.vehicles, self.air, len(self.vehicles)
        if not n:
            return
        if self._params.key != list(map(_inputs_of, vehicles)):  # inputs equal in value give the same parameters
            self._params = FleetParams(vehicles)
        P = self._params
        # ---- 1. per vehicle: mission; the failsafes where the gate says they may act
        for v in vehicles:  # a vehicle's mission touches only its own state and links
            if v.upload is not None:  # both return at once otherwise
                services.mission_tick(v)
            if v.run is not None or (v.fence is not _NO_FENCE and not v.fence.empty):
                services.mission_step(v)
        before = list(map(_state_of, vehicles))
        # the rows' numbers: those written last step where the state is still that one (or that one with new
        # setpoints only, Vehicle.setpoint_local: the setpoint's row is updated), else read from the state (a
        # command, a mission step replaced it), as one flat list of floats (numpy takes it in a quarter of the
        # time of a list of mixed-type tuples)
        x, wrote, follow = self._x, self._wrote, self._follow
        dirty = [k for k, b in enumerate(before) if b is not wrote[k]]
        if dirty:
            kept = [k for k in dirty if wrote[k] is not None and vehicles[k].sp_from is wrote[k]
                    and vehicles[k].sp_to is before[k]]
            if kept:
                self._set_sp(kept, [before[k].setpoint for k in kept])
                kept_set = set(kept)
                dirty = [k for k in dirty if k not in kept_set]
        if dirty:
            follow[dirty] = False
            x[dirty] = np.array([c for k in dirty for b in (before[k],)
                                 for c in (b.t_s, *b.pos_ned_m, *b.vel_ned_m_s, *b.acc_ned_m_s2, *b.vel_integral_ned_m_s2,
                                           b.energy_used_j, b.charge_used_c, b.landed, b.battery_level,
                                           b.datalink_lost)], dtype=float).reshape(len(dirty), 18)
        heard = np.array([_NAN if v.gcs_heard_s is None else v.gcs_heard_s for v in vehicles], dtype=float)
        notes: list = [()] * n
        act = np.flatnonzero(P.failsafe_may_act(x[:, 13], x[:, 16], x[:, 0] - heard, x[:, 17])).tolist()
        if act:
            follow[act] = False
        for k in act:
            v = vehicles[k]
            silence = None if v.gcs_heard_s is None else before[k].t_s - v.gcs_heard_s
            before[k], notes[k] = failsafe.check(before[k], v.inputs, silence)
            v.state = b = before[k]
            x[k] = (b.t_s, *b.pos_ned_m, *b.vel_ned_m_s, *b.acc_ned_m_s2, *b.vel_integral_ned_m_s2,
                    b.energy_used_j, b.charge_used_c, b.landed, b.battery_level, b.datalink_lost)
        t, pos, vel, acc, integral = x[:, 0], x[:, 1:4], x[:, 4:7], x[:, 7:10], x[:, 10:13]
        energy, charge = x[:, 13], x[:, 14]
        wind = off = voff = None  # still air: the numeric pass adds no offsets
        ok = [True] * n
        # the rows that followed a live setpoint last step and still do: their state is the one written then
        # (or it with new setpoints), so the questions below would have the same answers, but the setpoint's age
        quick = follow & ~(t - self._sp[:, 0] > P.offboard_loss_s)
        if air is not None:
            w = self._wrows
            air.advance(t[w], pos[w], vel[w], energy[w], x[w, 15] == 0.0, dt_s)
            wind, off, voff = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
            wind[w], off[w], voff[w] = air.wind, air.offset, air.vel_offset
            good = air.position_ok
            quick[w] &= good  # a fix lost: the position failsafe's question
            for k, g in zip(w.tolist(), good.tolist()):
                ok[k] = g
        quick_l = quick.tolist()
        follow[:] = False  # set again for the rows that follow this step (part 3)
        # ---- 1b. per vehicle: mode logic, position failsafe, the reference (offboard's below); the rest alone
        rows, states, refs, fol, parked = [], [], [], [], []
        spobj = self._spobj
        if quick.all():  # every row follows its setpoint still (the usual step in flight): the loop's quick branch
            rows, states, refs, fol = list(range(n)), before, [None] * n, list(range(n))
            quick_l = ()
        for k, (v, b) in enumerate(zip(vehicles, before) if quick_l else ()):
            if quick_l[k]:
                fol.append(len(rows))
                rows.append(k)
                states.append(b)
                refs.append(None)
                continue
            env = v.env
            sp = b.setpoint
            # Following a live offboard setpoint, in good air: _mode_logic and position_failsafe would return the
            # state itself (no loss to act on, no fix lost), so neither is called (their own tests, in the same order)
            if (b.mode is _OFFBOARD and b.armed and not b.landed and not b.guided_takeoff and sp is not None
                    and (b.setpoint_in_mode or not v.inputs.ardupilot)
                    and not b.t_s - sp.t_s > v.inputs.params.offboard_loss_s
                    and (env is None or (ok[k] and b.position_lost_since_s is None))):
                if spobj[k] is not sp:
                    self._set_sp([k], [sp])
                fol.append(len(rows))
                rows.append(k)
                states.append(b)
                refs.append(None)
                continue
            if not b.armed and b.landed and env is None and not notes[k]:  # parked: nothing to announce (_finish's)
                t2 = b.t_s + dt_s  # model.step's first branch (on the ground, disarmed), inlined
                v.state = v.seen = wrote[k] = b if t2 == b.t_s else _updated(
                    b, {"t_s": t2, "vel_ned_m_s": _ZERO3, "acc_ned_m_s2": _ZERO3, "power_w": 0.0})
                parked.append(k)  # its row follows below, so it is not read back next step
                continue
            if not b.armed or b.landed:  # on the ground or falling: the single step, in this row's air
                self._finish(v, b, model.step(b, v.inputs, dt_s, None if env is None else env.air), notes[k])
                continue
            s = model._mode_logic(b, v.inputs)
            if env is not None:
                s = aero.position_failsafe(s, v.inputs, _OK if ok[k] else _LOST, model._enter)
            if not s.armed:  # a failsafe stopped the motors
                self._finish(v, b, model._integrate_free_fall(s, dt_s), notes[k])
                continue
            sp = s.setpoint
            if (s.mode is Mode.OFFBOARD and not s.guided_takeoff and sp is not None
                    and (s.setpoint_in_mode or not v.inputs.ardupilot)):
                if spobj[k] is not sp:
                    self._set_sp([k], [sp])
                refs.append(None)
            else:
                seen = aero.estimated(s, env.air) if env is not None and s.mode in _ESTIMATED_ALTITUDE else s
                refs.append(_ref_row(model._reference(seen, v.inputs)))
            rows.append(k)
            states.append(s)
        if parked:  # model.step on the ground, disarmed: the time on, velocity and acceleration zero, the rest kept
            x[parked, 0] += dt_s
            x[parked, 4:10] = 0.0
        if not rows:
            return
        # every row stepping (the usual case): slices, i.e. views, instead of some thirty gathers of the arrays
        r = slice(None) if len(rows) == n else np.array(rows)
        ref = self._references(r, rows, refs, t[r])
        out = self._numeric(r, ref, pos[r], vel[r], acc[r], integral[r], energy[r], charge[r],
                            None if air is None else (wind[r], off[r], voff[r]), dt_s)
        # ---- 3. per vehicle: the new state; its numbers also stay in x for the next step
        t2_ = t[r] + dt_s
        new_t = t2_.tolist()
        x[r, 0] = t2_
        x[r, 1:15] = out[:, 0:14]  # position, velocity, acceleration, integral, energy, charge
        x[r, 15] = out[:, 15]  # landed (a landed row is read back from its state: its integral is zeroed there)
        on = np.zeros(len(rows), dtype=bool)
        on[fol] = True
        on &= out[:, 15] == 0.0  # following, not landed: the new state differs from the old in the numbers only
        follow[np.asarray(rows)[on]] = True
        yaw_step, _new, VehicleState, rem = model.yaw_step, _new_state, _VehicleState, math.remainder
        for k, s, o, t2, same in zip(rows, states, out.tolist(), new_t, on.tolist()):
            v = vehicles[k]
            if same:  # model.yaw_step for OFFBOARD with a setpoint, not landed, inlined
                sp = s.setpoint
                yaw, sy = s.yaw_rad, sp.yaw_rad
                if sy is not None:
                    yaw_rate = rem(sy - yaw, _TWO_PI) / dt_s
                else:
                    yaw_rate = sp.yaw_rate_rad_s if sp.yaw_rate_rad_s is not None else 0.0
                yaw_rate = -_YAW_MAX if yaw_rate < -_YAW_MAX else _YAW_MAX if yaw_rate > _YAW_MAX else yaw_rate
                # state.updated, inlined (it runs for every row and step): a dict's copy is a block copy, and
                # item by item costs less than a display that merges (2.5 times less) or an update from one
                d = s.__dict__.copy()
                d["t_s"], d["pos_ned_m"], d["vel_ned_m_s"] = t2, (o[0], o[1], o[2]), (o[3], o[4], o[5])
                d["acc_ned_m_s2"], d["yaw_rad"] = (o[6], o[7], o[8]), rem(yaw + yaw_rate * dt_s, _TWO_PI)
                d["yaw_rate_rad_s"], d["energy_used_j"], d["charge_used_c"], d["power_w"] = yaw_rate, o[12], o[13], o[14]
                d["vel_integral_ned_m_s2"], d["landed"], d["landed_since_s"] = (o[9], o[10], o[11]), False, None
                new = _new(VehicleState)
                _set_dict(new, "__dict__", d)
                v.state = wrote[k] = new  # s is before[k]: x's row is new's numbers
                v.seen = new if v.env is None else Estimate((o[0] + o[16], o[1] + o[17], o[2] + o[18]),
                                                             (o[3] + o[19], o[4] + o[20], o[5] + o[21]))
                if notes[k]:
                    for severity, text in failsafe.announce(s, new, list(notes[k])):
                        v.statustext(severity, text)
                continue
            landed = o[15] != 0.0
            yaw, yaw_rate = yaw_step(s, landed, dt_s)
            d = s.__dict__.copy()  # as above
            d["t_s"], d["pos_ned_m"], d["vel_ned_m_s"] = t2, (o[0], o[1], o[2]), (o[3], o[4], o[5])
            d["acc_ned_m_s2"], d["yaw_rad"], d["yaw_rate_rad_s"] = (o[6], o[7], o[8]), yaw, yaw_rate
            d["landed"], d["landed_since_s"] = landed, t2 if landed else None
            d["energy_used_j"], d["charge_used_c"], d["power_w"] = o[12], o[13], o[14]
            d["vel_integral_ned_m_s2"] = (o[9], o[10], o[11]) if not landed else _ZERO3
            new = _new(VehicleState)
            _set_dict(new, "__dict__", d)
            b = before[k]
            if landed:
                new = model._auto_disarm(new, v.inputs)
                wrote[k] = None
            else:  # x's row is new's numbers (and b's battery level and datalink flag, which the step kept) ...
                wrote[k] = new if s is b else None  # ... unless the mode logic changed more than the numbers
            v.state = new
            v.seen = new if v.env is None else Estimate((o[0] + o[16], o[1] + o[17], o[2] + o[18]),
                                                         (o[3] + o[19], o[4] + o[20], o[5] + o[21]))
            # s is b and not landed: new differs from b in the numbers only (no failsafe, mode or arming to announce)
            if notes[k] or ((s is not b or landed) and (b.failsafe_count != new.failsafe_count or b.mode is not new.mode
                            or b.position_failsafe != new.position_failsafe or b.armed != new.armed)):
                for severity, text in failsafe.announce(b, new, list(notes[k])):
                    v.statustext(severity, text)

    def _set_sp(self, ks: list, sps: list) -> None:
        """Rows ``ks`` of the setpoint array become the setpoints ``sps`` (:func:`_sp_row`)."""
        self._sp[ks] = np.array([c for sp in sps for c in _sp_row(sp)], dtype=float).reshape(len(ks), 10)
        part = self._sp_part
        for k, sp in zip(ks, sps):
            self._spobj[k] = sp
            free = None in sp.pos_ned_m or None in sp.vel_ned_m_s or None in sp.acc_ned_m_s2
            if free != part[k]:
                part[k] = free
                self._sp_partial += 1 if free else -1

    @staticmethod
    def _finish(v: "Vehicle", before, after, notes) -> None:
        v.state = after
        v.seen = after if v.env is None else aero.estimated(after, v.env.air)
        for severity, text in failsafe.announce(before, after, list(notes)):
            v.statustext(severity, text)

    def _references(self, r, rows: list, refs: list, t: np.ndarray) -> tuple:
        """The references of rows ``r`` (the vehicles ``rows``, M of them): ``refs[j]`` where given, else the
        offboard setpoint of row ``rows[j]`` (the setpoint array) extrapolated as ``model._reference`` does
        (``p + v·τ + ½·a·τ²``, τ clipped to MAX_EXTRAPOLATION_S). Returns (target (M, 3) with 0 where free,
        velocity and acceleration feed-forward (M, 3), feedback (M, 3) bool, xy limit, up and down limits (M,),
        has (M, 3) bool: a position on the axis); feedback and has are None when all true: every row follows a
        setpoint with a position, a velocity and an acceleration (the usual step in flight, and fewer
        operations below)."""
        m = len(refs)
        P = self._params
        slow = [j for j, x in enumerate(refs) if x is not None]
        fast = slice(None) if not slow else [j for j, x in enumerate(refs) if x is None]
        rr = r if not slow else _sub(r, fast, m)
        sp = self._sp[rr]
        p, v, a = sp[:, 1:4], sp[:, 4:7], sp[:, 7:10]
        tau = np.minimum(np.maximum(t[fast] - sp[:, 0], 0.0), model.MAX_EXTRAPOLATION_S)[:, None]
        if not slow and not (self._sp_partial if isinstance(rr, slice) else any(self._sp_part[k] for k in rows)):
            return (p + v * tau + 0.5 * a * tau * tau, v + a * tau, a, None, P.xy_max[rr], P.z_up[rr], P.z_dn[rr],
                    None)
        out = np.empty((m, 15))
        if slow:
            out[slow] = np.array([c for j in slow for c in refs[j]], dtype=float).reshape(len(slow), 15)
        if len(slow) < m:
            has_p, has_v, has_a = ~np.isnan(p), ~np.isnan(v), ~np.isnan(a)
            a0, v0 = np.where(has_a, a, 0.0), np.where(has_v, v, 0.0)
            block = np.empty((len(sp), 15))
            block[:, 0:3] = p + v0 * tau + 0.5 * a0 * tau * tau  # NaN where the position is free, as _ref_row's
            block[:, 3:6] = np.where(has_p | has_v, v0 + a0 * tau, 0.0)
            block[:, 6:9] = a0
            block[:, 9:12] = np.where(~has_p & ~has_v & has_a, 0.0, 1.0)  # acceleration only: open loop
            block[:, 12], block[:, 13], block[:, 14] = P.xy_max[rr], P.z_up[rr], P.z_dn[rr]
            out[fast] = block
        has = ~np.isnan(out[:, 0:3])
        return (np.where(has, out[:, 0:3], 0.0), out[:, 3:6], out[:, 6:9], out[:, 9:12] != 0.0, out[:, 12],
                out[:, 13], out[:, 14], has)

    def _numeric(self, r, ref: tuple, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, integral: np.ndarray,
                 energy: np.ndarray, charge: np.ndarray, air: tuple | None, dt_s: float) -> np.ndarray:
        """The controller, the physics and the battery of rows ``r`` (M,); ``ref`` from :meth:`_references`,
        state arrays (M,) / (M, 3), ``air`` (wind, position and velocity offsets of the estimate, (M, 3) each)
        or None when no row of the pass is in weather. Returns (M, 22): position, velocity, acceleration,
        integral (3 each), energy, charge, power, landed (0/1), the estimate's position and velocity offsets
        (3 each, zero in still air)."""
        P = self._params
        target, vel_ff, acc_ff, fb, xy_limit, z_up, z_dn, has = ref
        m = len(pos)
        if air is None:  # the controller flies on the truth: model.step's still air (nothing added, not even 0.0)
            seen_pos, seen_vel = pos, vel
        else:
            wind, off, voff = air
            seen_pos, seen_vel = pos + off, vel + voff  # what the controller flies on
        n, e, d = seen_pos[:, 0], seen_pos[:, 1], seen_pos[:, 2]
        kp = model.KP_POS
        # ---- horizontal velocity target: a joint shaper when both axes have a position, else per axis
        en, ee, ed = target[:, 0] - n, target[:, 1] - e, target[:, 2] - d
        err = _hypot(en, ee)
        # the joint horizontal and the vertical shaper in one pass (each element's arithmetic is unchanged)
        shaped = P.shaper2(np.concatenate((err, np.abs(ed))), r, m)
        big = err > 1e-9
        s = np.divide(shaped[:m], err, out=np.zeros(m), where=big)
        if has is None or (has[:, 0] & has[:, 1]).all():  # a horizontal position: the per-axis shapers go unused
            vtn, vte = vel_ff[:, 0] + en * s, vel_ff[:, 1] + ee * s
        else:
            both = has[:, 0] & has[:, 1]
            a_corr = model.CORR_ACCEL_FRACTION * P.acc_max[r]
            vtn = vel_ff[:, 0] + np.where(both, en * s, np.where(has[:, 0], np.copysign(_shaper(np.abs(en), kp, a_corr), en), 0.0))
            vte = vel_ff[:, 1] + np.where(both, ee * s, np.where(has[:, 1], np.copysign(_shaper(np.abs(ee), kp, a_corr), ee), 0.0))
        # over the limit: scaled by limit / speed; else by exactly 1.0 (so unchanged)
        sp_h = _hypot(vtn, vte)
        k = np.divide(xy_limit, sp_h, out=np.ones(m), where=sp_h > xy_limit)
        vt = np.empty((m, 3))
        vt[:, 0], vt[:, 1] = vtn * k, vte * k
        # ---- vertical velocity target (down positive)
        vtd = np.copysign(shaped[m:], ed)
        vtd = vel_ff[:, 2] + (vtd if has is None else np.where(has[:, 2], vtd, 0.0))
        # the limits are positive (parameter bounds) in a setpoint's reference: min/max is _clip to the bit
        vt[:, 2] = np.minimum(np.maximum(vtd, -z_up), z_dn) if has is None and P.z_positive else _clip(vtd, -z_up, z_dn)
        # ---- acceleration command, per-axis limits, then jerk limit
        feedback = model.KV * (vt - seen_vel)
        cmd = acc_ff + (feedback if fb is None or fb.all() else np.where(fb, feedback, 0.0))
        lim, neg_lim, dj, neg_dj = P.accel_limits(r, dt_s)
        if P.limits_positive and dt_s > 0.0:  # -lim < 0 < lim: min/max is _clip to the bit (ties are equal values)
            cmd = np.minimum(np.maximum(cmd, neg_lim), lim)
            acc2 = acc + np.minimum(np.maximum(cmd - acc, neg_dj), dj)
        else:
            cmd = _clip(cmd, neg_lim, lim)
            acc2 = acc + _clip(cmd - acc, neg_dj, dj)
        integral2 = integral  # still air: the integral is not stepped
        if air is None:
            pos2, vel2, speed = self._still_air(r, acc, acc2, pos, vel, dt_s)
        else:
            weather = self._weather[r]
            pos2, vel2, integral2 = np.empty_like(pos), np.empty_like(vel), integral.copy()
            w = np.flatnonzero(weather)
            if not len(w):  # these rows in still air, others of the fleet in weather
                pos2, vel2, _ = self._still_air(r, acc, acc2, pos, vel, dt_s)
            elif len(w) == m:  # all in weather
                pos2, vel2, integral2 = self._moving_air(r, acc2, vt - seen_vel, seen_vel, pos, vel, wind, integral,
                                                         dt_s)
            else:
                pos2[w], vel2[w], integral2[w] = self._moving_air(_sub(r, w, m), acc2[w], vt[w] - seen_vel[w],
                                                                  seen_vel[w], pos[w], vel[w], wind[w], integral[w], dt_s)
                c = np.flatnonzero(~weather)
                pos2[c], vel2[c], _ = self._still_air(_sub(r, c, m), acc[c], acc2[c], pos[c], vel[c], dt_s)
            speed = None
        # ---- touchdown (none in most steps of a flight)
        low = pos2[:, 2] >= 0.0
        down = low & (vel2[:, 2] >= 0.0) if low.any() else None
        if down is not None:
            pos2[:, 2] = np.where(down | (pos2[:, 2] > 0.0), 0.0, pos2[:, 2])
            vel2[down] = 0.0
            acc2[down] = 0.0
        # ---- battery, at airspeed
        if speed is None:
            speed = _hypot(vel2[:, 0] - wind[:, 0], vel2[:, 1] - wind[:, 1])
        power = P.power_w(speed, r)
        if down is not None:
            power[down] = 0.0
        energy2 = energy + power * dt_s
        used = np.minimum(np.maximum(energy2 / P.energy_j[r], 0.0), 1.0)
        volt = P.cells[r] * (model._VOLT_FULL_CELL - model._VOLT_SAG_CELL * used)
        charge2 = charge + (power / volt) * dt_s
        out = np.empty((m, 22))
        out[:, 0:3], out[:, 3:6], out[:, 6:9], out[:, 9:12] = pos2, vel2, acc2, integral2
        out[:, 12], out[:, 13], out[:, 14] = energy2, charge2, power
        out[:, 15] = 0.0 if down is None else down
        if air is None:
            out[:, 16:22] = 0.0
        else:
            out[:, 16:19], out[:, 19:22] = off, voff
        return out

    def _still_air(self, r, acc, acc2, pos, vel, dt_s):
        """``model.step``'s ideal point mass: trapezoidal velocity, the speed limits, trapezoidal position. Returns
        position, velocity and the horizontal speed (the airspeed, in still air)."""
        P = self._params
        vel2 = vel + 0.5 * (acc + acc2) * dt_s
        sp2 = _hypot(vel2[:, 0], vel2[:, 1])
        xy_max = P.xy_max[r]
        over = sp2 > xy_max
        if over.any():
            k = np.divide(xy_max, sp2, out=np.ones(len(sp2)), where=over)
            vel2[:, 0] *= k
            vel2[:, 1] *= k
            sp2 = _hypot(vel2[:, 0], vel2[:, 1])
        vel2[:, 2] = _clip(vel2[:, 2], P.neg_z_up_abs[r], P.z_dn_abs[r])
        return pos + 0.5 * (vel + vel2) * dt_s, vel2, sp2

    def _moving_air(self, r, acc2, vel_error, seen_vel, pos, vel, wind, integral, dt_s):
        """``aero.integrate``: the integral, tilt-limited thrust, drag at airspeed."""
        P = self._params
        tilt = P.tilt_lim[r]
        i = integral + (P.ki[r][:, None] * vel_error) * dt_s
        i_h = _hypot(i[:, 0], i[:, 1])
        over = i_h > tilt
        safe_ih = np.where(over, i_h, 1.0)
        i_n = np.where(over, i[:, 0] * tilt / safe_ih, i[:, 0])
        i_e = np.where(over, i[:, 1] * tilt / safe_ih, i[:, 1])
        i_d = np.minimum(np.maximum(i[:, 2], -tilt), tilt)
        c = P.drag[r]
        integral2 = np.stack([i_n, i_e, i_d], 1)
        thrust = acc2 + _drag(c, seen_vel) + integral2
        th = _hypot(thrust[:, 0], thrust[:, 1])
        over = th > tilt
        safe_th = np.where(over, th, 1.0)
        thrust[:, 0] = np.where(over, thrust[:, 0] * tilt / safe_th, thrust[:, 0])
        thrust[:, 1] = np.where(over, thrust[:, 1] * tilt / safe_th, thrust[:, 1])
        vel2 = vel + (thrust - _drag(c, vel - wind)) * dt_s
        return pos + 0.5 * (vel + vel2) * dt_s, vel2, integral2
