"""A feasible closed reference loop: the start point Q⁰ and the `local` plan.

Every UAV flies the same circle shape, started from its own q_I in the same
direction, so the formation only translates: pairwise distances stay equal to
the start separations (validated ≥ D_min) at every instant. With no-fly zones the
search skips the loops that enter one; when none is left, the zone-free loop is
moved out of the zones by the feasibility phase (planner.restore).

The discrete dynamics (1a, 1b) with constant acceleration per slot admit an
exact rotating solution. With angular step φ = 2π/(N−1), radius r and
rotation R(φ): v₀ = (2/dt)·tan(φ/2)·J p₀ and a₀ = (R(φ) − I) v₀ / dt, where
p₀ is the radius vector (the Cayley transform of R). So speed at the slot
boundaries is V = 2 r tan(φ/2)/dt, acceleration magnitude 2 sin(φ/2) V/dt,
and mid-slot the speed dips to V cos(φ/2) — the reference speed is raised by
1/cos(φ/2) so the *flown* speed never drops below V_min.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from planner.keepout import hull_rows
from planner.restore import RestoreResult, RestoreStatus, restore_clearance
from planner.scenario import Scenario

__all__ = ["Infeasible", "ReferenceLoop", "circle_loop", "reference_loop"]


class Infeasible(Exception):
    """The scenario admits no plan; ``reason`` says why in one line."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


@dataclass(frozen=True, eq=False)
class ReferenceLoop:
    """pos_m, vel_m_s, acc_m_s2: (n_uav, n_slot, 2); centre_m: (n_uav, 2). ``restored``: how the feasibility
    phase moved the zone-free loop out of the no-fly zones (None: the circles themselves clear them)."""

    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    centre_m: np.ndarray
    radius_m: float
    speed_m_s: float
    restored: RestoreResult | None = None


def circle_loop(start_m: np.ndarray, direction_rad: float, speed_m_s: float, n_slot: int, slot_s: float,
                counter_clockwise: bool = True, laps: int = 1) -> ReferenceLoop:
    """``laps`` laps through each start point in n_slot − 1 slots, exact under (1a, 1b).

    start_m: (n_uav, 2). The centre lies at ``direction_rad`` from each start.
    """
    start_m = np.asarray(start_m, dtype=float).reshape(-1, 2)
    n_uav = start_m.shape[0]
    if speed_m_s <= 0:
        zeros = np.zeros((n_uav, n_slot, 2))
        return ReferenceLoop(np.repeat(start_m[:, None, :], n_slot, axis=1), zeros, zeros.copy(), start_m.copy(), 0.0, 0.0)
    phi = 2 * math.pi * laps / (n_slot - 1)
    sign = 1.0 if counter_clockwise else -1.0
    radius = speed_m_s * slot_s / (2 * math.tan(phi / 2))
    to_centre = np.array([math.cos(direction_rad), math.sin(direction_rad)])
    centre = start_m + radius * to_centre
    theta0 = direction_rad + math.pi  # angle of the start point seen from the centre
    theta = theta0 + sign * phi * np.arange(n_slot)
    radial = np.stack([np.cos(theta), np.sin(theta)], axis=-1)  # (N, 2)
    tangent = sign * np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
    pos = centre[:, None, :] + radius * radial[None]
    vel = np.broadcast_to(speed_m_s * tangent, (n_uav, n_slot, 2)).copy()
    # a[n] = (v[n+1] - v[n]) / dt with the same rotation for the last (unused) slot.
    tangent_next = sign * np.stack([-np.sin(theta + sign * phi), np.cos(theta + sign * phi)], axis=-1)
    acc = np.broadcast_to(speed_m_s * (tangent_next - tangent) / slot_s, (n_uav, n_slot, 2)).copy()
    pos[:, -1] = start_m  # exact periodicity despite round-off
    return ReferenceLoop(pos, vel, acc, centre, radius, speed_m_s)


def reference_loop(scenario: Scenario) -> ReferenceLoop:
    """The slowest admissible common circle that fits the area, or :class:`Infeasible`."""
    uav, n_slot, slot_s = scenario.uav, scenario.time.n_slots, scenario.time.slot_s
    start = np.asarray(uav.start_pos_m, dtype=float)
    if n_slot < 3 or uav.speed_min_m_s <= 0:
        return circle_loop(start, 0.0, 0.0, n_slot, slot_s)
    size = np.array([scenario.area.size_x_m, scenario.area.size_y_m])
    reason = ""
    # More laps make a smaller circle at the same speed, at the cost of more acceleration.
    for laps in range(1, max(2, (n_slot - 1) // 4)):
        phi = 2 * math.pi * laps / (n_slot - 1)
        speed = uav.speed_min_m_s / math.cos(phi / 2) * (1 + 1e-3)
        accel = 2 * math.sin(phi / 2) * speed / slot_s
        if speed > uav.speed_max_m_s:
            reason = f"a closed loop at V_min = {uav.speed_min_m_s:g} m/s needs {speed:.2f} m/s > V_max = {uav.speed_max_m_s:g} m/s"
            break
        if accel > uav.accel_max_m_s2:
            reason = reason or (f"a closed loop at V_min in {n_slot - 1} slots needs {accel:.2f} m/s² > a_max = {uav.accel_max_m_s2:g} m/s²")
            break
        if accel * 2 * math.sin(phi / 2) > 0.5 * uav.jerk_max_m_s3 * slot_s:
            reason = reason or "a closed loop at V_min breaks the acceleration-jump bound 0.5·j_max·dt"
            break
        radius = speed * slot_s / (2 * math.tan(phi / 2))
        best_dir, best_margin = 0.0, -math.inf
        fits = np.zeros((16, len(start)), dtype=bool)  # [direction, uav]: in the area and clear of the zones
        for k in range(16):
            direction = 2 * math.pi * k / 16
            centre = start + radius * np.array([math.cos(direction), math.sin(direction)])
            inside = np.minimum((centre - radius).min(axis=1), (size - centre - radius).min(axis=1))
            fits[k] = (inside >= 0) & _clear(scenario, circle_loop(start, direction, speed, n_slot, slot_s, laps=laps))
            margin = float(inside.min())
            if margin > best_margin and fits[k].all():
                best_dir, best_margin = direction, margin
        if best_margin >= 0:
            return circle_loop(start, best_dir, speed, n_slot, slot_s, laps=laps)
        if scenario.no_fly and fits.any(axis=0).all():  # a direction per UAV, if the loops keep their separation
            loop = _own_directions(scenario, start, fits, speed, laps)
            if loop is not None:
                return loop
        reason = f"the V_min loop (radius {radius:.0f} m) does not fit the area from every UAV start" + (
            " clear of the no-fly zones" if scenario.no_fly else "")
    if scenario.no_fly:  # no loop clears the zones: move the zone-free one out (the feasibility phase)
        return _restored(scenario, reason)
    raise Infeasible(reason)


def _restored(scenario: Scenario, reason: str) -> ReferenceLoop:
    """The zone-free reference loop moved out of the zones by :func:`planner.restore.restore_clearance`, or
    :class:`Infeasible` (``reason`` and how far the phase got). centre_m and radius_m stay the zone-free loop's."""
    free = reference_loop(dataclasses.replace(scenario, no_fly=()))  # Infeasible without zones: propagates
    out = restore_clearance(scenario, free.pos_m, free.vel_m_s, free.acc_m_s2)
    if out.status is not RestoreStatus.CLEAR:
        raise Infeasible(f"{reason}, and moving the zone-free loop out of them ended {out.status.value} "
                         f"{out.shortfall_m:.1f} m inside a zone's margin after {out.steps} steps")
    return ReferenceLoop(out.pos_m, out.vel_m_s, out.acc_m_s2, free.centre_m, free.radius_m, free.speed_m_s, out)


def _clear(scenario: Scenario, loop: ReferenceLoop) -> np.ndarray:
    """(n_uav,) whether each UAV's loop satisfies the SCA's keep-out rows at their own point (planner.keepout):
    the SCA starts from a feasible trajectory. No zones: all true."""
    ok = np.ones(loop.pos_m.shape[0], dtype=bool)
    for zone in scenario.no_fly:
        ok &= (hull_rows(zone, loop.pos_m, loop.vel_m_s, scenario.time.slot_s)[2] >= 0).all(axis=1)
    return ok


def _own_directions(scenario: Scenario, start: np.ndarray, fits: np.ndarray, speed: float,
                    laps: int) -> ReferenceLoop | None:
    """The same circle for each UAV in the first direction that fits it, or None if two come closer than
    D_min at a slot boundary (the formation no longer only translates)."""
    n_slot, slot_s = scenario.time.n_slots, scenario.time.slot_s
    loops = [circle_loop(start[m:m + 1], 2 * math.pi * int(np.argmax(fits[:, m])) / 16, speed, n_slot, slot_s,
                         laps=laps) for m in range(len(start))]
    pos = np.concatenate([lp.pos_m for lp in loops])
    gap = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    gap[np.arange(len(start)), np.arange(len(start))] = np.inf
    if gap.min() < scenario.uav.separation_min_m + 1.0:
        return None
    return ReferenceLoop(pos, np.concatenate([lp.vel_m_s for lp in loops]), np.concatenate([lp.acc_m_s2 for lp in loops]),
                         np.concatenate([lp.centre_m for lp in loops]), loops[0].radius_m, speed)
