"""Fixed trajectories for JORACT (a circle) and JORAPT (a racetrack), exact under (1a, 1b).

With a constant acceleration per slot, a[n] = (v[n+1] − v[n])/dt and
q[n+1] = q[n] + dt·(v[n] + v[n+1])/2: *any* velocity sequence defines an
exact trajectory by trapezoidal integration, and it is closed
(q[N−1] = q[0] = q_I) when Σ_{n<N−1} (v[n] + v[n+1]) = 0. Rotations and
translations keep it exact, and every UAV flies a translated copy of the same
shape from its own q_I at the same time, so pairwise distances stay equal to
the start separations (validated ≥ D_min) throughout — as for the reference
loop of :mod:`planner.reference`.

**JORACT** flies one lap of a circle through q_I at the constant speed
V_min/cos(φ/2) (φ = 2π/(N−1); the flown speed dips to V cos(φ/2) ≥ V_min
mid-slot), i.e. the reference loop's radius, but with the centre placed
towards the users' centroid (the nearest direction that keeps every UAV's
circle inside the area). If no one-lap circle is admissible it falls back to
the reference loop.

**JORAPT** flies a predefined *racetrack* (stadium) through q_I, the same for
every instance: two straight legs joined by two semicircular turns, the turns
taking about half of the N−1 transitions (t headings each, turning
ψ = π/(t+1) per slot), the straights the rest. Its start q_I is the beginning
of the first straight; the shape is rotated to the one of 16 headings that
leaves the widest margin to the area's edges. The speed is constant,
V_min/cos(Δh/2)·(1 + 10⁻³) with Δh the largest heading step (the flown
speed between slot boundaries dips to V cos(Δh/2)). When N−1 is odd one
straight has one more slot than the other, and the least-norm heading
correction that makes the unit velocities sum to zero (a few Gauss–Newton
steps; ≈4° at most for N = 50) closes the loop at the same constant speed — the
straights bow very slightly.
Each candidate is checked against V_max, a_max, the acceleration-jump bound,
the mid-slot speed and the area; the first admissible one wins, else
:class:`~planner.reference.Infeasible`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.model import Decisions
from planner.reference import Infeasible, ReferenceLoop, circle_loop, reference_loop
from planner.scenario import Scenario

__all__ = ["Route", "decisions_from", "racetrack_loop", "route_from_velocities", "users_circle"]

_MARGIN = 1e-3  # relative speed margin above V_min, as in the reference loop


@dataclass(frozen=True, eq=False)
class Route:
    """pos_m, vel_m_s, acc_m_s2: (n_uav, n_slot, 2); details: JSON-safe description."""

    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    details: dict = field(default_factory=dict)


def decisions_from(route: Route | ReferenceLoop) -> Decisions:
    """A trajectory-only Decisions (offload and cpu are filled in by the loop)."""
    return Decisions(route.pos_m, route.vel_m_s, route.acc_m_s2, None, None)  # type: ignore[arg-type]


def route_from_velocities(vel_m_s: np.ndarray, slot_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions (from 0) and accelerations of the exact trajectory with these slot-boundary velocities.

    vel_m_s: (n_slot, 2). Returns pos_m (n_slot, 2) and acc_m_s2 (n_slot, 2), the last
    acceleration (which drives no transition) repeating the first, as for a closed loop.
    """
    steps = 0.5 * slot_s * (vel_m_s[:-1] + vel_m_s[1:])
    pos = np.vstack([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
    acc = np.vstack([np.diff(vel_m_s, axis=0), vel_m_s[1:2] - vel_m_s[0:1]]) / slot_s
    return pos, acc


def _min_chord_speed(vel: np.ndarray) -> float:
    """The least speed on the straight segments between consecutive velocities (the flown speed)."""
    a, b = vel[:-1], vel[1:]
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    lam = np.clip(np.where(dd > 0, -np.einsum("ij,ij->i", a, d) / np.where(dd > 0, dd, 1.0), 0.0), 0.0, 1.0)
    return float(np.linalg.norm(a + lam[:, None] * d, axis=1).min())


def _area_margin(shape_m: np.ndarray, start_m: np.ndarray, size_m: np.ndarray) -> float:
    """Least distance to the area's edges of every UAV's copy; shape_m (n, 2) relative to the start."""
    pts = start_m[:, None, :] + shape_m[None]
    return float(min(pts.min(), (size_m - pts).min()))


def _rotation(alpha: float) -> np.ndarray:
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[c, -s], [s, c]])


def users_circle(scenario: Scenario, user_pos_m: np.ndarray) -> ReferenceLoop:
    """JORACT's circle: one lap through q_I at ≈V_min, centred towards the users' centroid."""
    uav, n_slot, slot_s = scenario.uav, scenario.time.n_slots, scenario.time.slot_s
    start = np.asarray(uav.start_pos_m, dtype=float)
    if n_slot < 3 or uav.speed_min_m_s <= 0:
        return reference_loop(scenario)
    phi = 2 * math.pi / (n_slot - 1)
    speed = uav.speed_min_m_s / math.cos(phi / 2) * (1 + _MARGIN)
    accel = 2 * math.sin(phi / 2) * speed / slot_s
    if speed > uav.speed_max_m_s or accel > uav.accel_max_m_s2 or accel * 2 * math.sin(phi / 2) > 0.5 * uav.jerk_max_m_s3 * slot_s:
        return reference_loop(scenario)
    radius = speed * slot_s / (2 * math.tan(phi / 2))
    toward = np.asarray(user_pos_m, dtype=float).mean(axis=0) - start.mean(axis=0)
    preferred = math.atan2(toward[1], toward[0]) if np.any(toward) else 0.0
    size = np.array([scenario.area.size_x_m, scenario.area.size_y_m])
    # The preferred direction, then the 64 compass directions nearest to it.
    candidates = [preferred] + sorted((2 * math.pi * k / 64 for k in range(64)),
                                      key=lambda a: abs(math.remainder(a - preferred, 2 * math.pi)))
    for direction in candidates:
        centre = start + radius * np.array([math.cos(direction), math.sin(direction)])
        if min((centre - radius).min(), (size - centre - radius).min()) >= 0:
            return circle_loop(start, direction, speed, n_slot, slot_s)
    return reference_loop(scenario)


def _racetrack_velocities(n_entries: int, turn: int, speed_floor: float) -> tuple[np.ndarray, float]:
    """Racetrack velocities (n_entries, 2), first straight along +x, and the largest heading step.

    Headings: k₁ straight at 0, ``turn`` turning by ψ = π/(turn+1), k₂ straight at π,
    ``turn`` more. With k₁ = k₂ the unit vectors sum to zero and the loop closes; with
    k₂ = k₁ + 1 (N−1 odd) the least-norm heading correction (Gauss–Newton on
    Σ u(h) = 0, a few steps) closes it and keeps the speed constant.
    """
    psi = math.pi / (turn + 1)
    k_first = (n_entries - 2 * turn) // 2
    k_second = n_entries - 2 * turn - k_first
    h = np.concatenate([
        np.zeros(k_first),
        psi * np.arange(1, turn + 1),
        np.full(k_second, math.pi),
        math.pi + psi * np.arange(1, turn + 1),
    ])
    for _ in range(20):
        residual = np.array([np.cos(h).sum(), np.sin(h).sum()])
        if np.abs(residual).max() <= 1e-13 * n_entries:
            break
        jac = np.stack([-np.sin(h), np.cos(h)])  # (2, n_entries)
        h = h - jac.T @ np.linalg.solve(jac @ jac.T, residual)
    step = float(np.abs(np.diff(np.append(h, h[0] + 2 * math.pi))).max())
    speed = speed_floor / math.cos(step / 2) * (1 + _MARGIN)
    return speed * np.stack([np.cos(h), np.sin(h)], axis=1), step


def racetrack_loop(scenario: Scenario) -> Route:
    """JORAPT's predefined racetrack (see the module docstring), or :class:`Infeasible`."""
    uav, n_slot, slot_s = scenario.uav, scenario.time.n_slots, scenario.time.slot_s
    start = np.asarray(uav.start_pos_m, dtype=float)
    n_entries = n_slot - 1
    if n_slot < 3 or uav.speed_min_m_s <= 0:
        # Without a speed floor there is nothing to fly; hover like the reference loop.
        loop = reference_loop(scenario)
        return Route(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, {"route": "hover"})
    size = np.array([scenario.area.size_x_m, scenario.area.size_y_m])
    preferred = max(1, round(n_entries / 4))
    turns = sorted(range(1, (n_entries - 2) // 2 + 1), key=lambda t: (abs(t - preferred), t))
    reason = f"a racetrack needs at least 4 slots, got {n_slot}"
    for turn in turns:
        entries, psi = _racetrack_velocities(n_entries, turn, uav.speed_min_m_s)
        vel = np.vstack([entries, entries[:1]])  # v[N−1] = v[0]: the loop closes on itself
        pos, acc = route_from_velocities(vel, slot_s)
        speed = np.linalg.norm(vel, axis=1)
        accel = np.linalg.norm(acc[:-1], axis=1)
        jump = np.linalg.norm(np.diff(acc[:-1], axis=0), axis=1)
        if speed.max() > uav.speed_max_m_s:
            reason = f"the racetrack needs {speed.max():.2f} m/s > V_max"
            continue
        if accel.max() > uav.accel_max_m_s2 or (jump.size and jump.max() > 0.5 * uav.jerk_max_m_s3 * slot_s):
            reason = reason if "area" in reason else f"no racetrack in {n_entries} slots keeps a_max and the jump bound"
            continue
        if _min_chord_speed(vel) < uav.speed_min_m_s:  # cannot happen by construction (ψ-step headings)
            reason = "the racetrack dips below V_min between slots"
            continue
        best = None
        for k in range(16):
            rot = _rotation(2 * math.pi * k / 16)
            margin = _area_margin(pos @ rot.T, start, size)
            if best is None or margin > best[0]:
                best = (margin, k, rot)
        margin, k, rot = best
        if margin < 0:
            reason = "the racetrack does not fit the area from every UAV start"
            continue
        shape_pos, shape_vel, shape_acc = pos @ rot.T, vel @ rot.T, acc @ rot.T
        pos_m = start[:, None, :] + shape_pos[None]
        pos_m[:, -1] = start  # exact closure despite round-off
        n_uav = start.shape[0]
        details = {
            "route": "racetrack",
            "turn_slots": turn + 1,
            "straight_slots": n_entries - 2 * turn,
            "heading_deg": 360.0 * k / 16,
            "speed_min_m_s": float(speed.min()),
            "speed_max_m_s": float(speed.max()),
            "length_m": float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()),
            "turn_step_deg": math.degrees(psi),
        }
        return Route(pos_m, np.broadcast_to(shape_vel, (n_uav, n_slot, 2)).copy(),
                     np.broadcast_to(shape_acc, (n_uav, n_slot, 2)).copy(), details)
    raise Infeasible(f"jorapt: {reason}")
