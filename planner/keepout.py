"""No-fly zones: clearances and the SCA step's linearised "outside" rows (docs/design.md §5, "No-fly zones").

A zone is anything with the fields of :class:`planner.scenario.NoFlyZone` (``center_m``/``radius_m``
for a circle, ``polygon_m`` for a convex polygon, ``margin_m``): the scenario's zones and the mission
export's :class:`mecflight.export.ExclusionZone` alike. Clearances are signed distances in metres,
negative inside the zone.

Keeping a trajectory out of a zone is non-convex; the SCA step states, per zone, UAV and slot n, one
half-plane uᵀx ≥ β that lies outside the zone grown by its margin, and asks three points to be in it:
q[n], q[n+1] and the control point q[n] + v[n]·dt/2. Within a slot the plan moves with constant
acceleration, a quadratic Bézier curve with exactly those three control points, so the whole flown
slot (and the chord the checker measures) lies in their convex hull, hence in the half-plane: every
point that satisfies the rows is outside (an inner approximation). The half-plane is chosen at the
current iterate:

* circle (centre c, radius R): u = (p̄ − c)/‖p̄ − c‖ with p̄ the point of the current hull nearest c,
  β = uᵀc + R + margin. The hull lies on u's side of p̄ (p̄ is its nearest point), so the current
  iterate satisfies the row iff its hull keeps the margin, and at a hull that touches the grown circle
  the row is its tangent there: exact at convergence;
* convex polygon (edges nₖᵀx ≤ bₖ inside): the edge whose outward normal puts the hull furthest out,
  u = nₖ, β = bₖ + margin — the standard SCA for a polygonal keep-out; an accepted step keeps that
  edge's row, so the next iterate satisfies its own rows too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

__all__ = ["Clearance", "KeepoutRows", "halfplanes", "hull_rows", "keepout_rows", "point_clearance_m", "segment_clearance_m",
           "touches_box", "trajectory_clearance"]


def _is_circle(zone: Any) -> bool:
    return zone.center_m is not None


def halfplanes(zone: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A polygon zone as outward unit normals n (k, 2) and offsets b (k,) (inside: nᵀx < b for every edge),
    with its counter-clockwise vertices (k, 2)."""
    p = np.asarray(zone.polygon_m, dtype=float)
    if 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]) < 0:
        p = p[::-1]
    edge = np.roll(p, -1, axis=0) - p
    normal = np.column_stack([edge[:, 1], -edge[:, 0]]) / np.linalg.norm(edge, axis=1)[:, None]
    return normal, np.sum(normal * p, axis=1), p


def _closest_on_segment(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The point of each segment a→b (…, 2) nearest p (…, 2 or 2,)."""
    d = b - a
    t = np.clip(np.sum((p - a) * d, axis=-1) / np.maximum(np.sum(d * d, axis=-1), 1e-300), 0.0, 1.0)
    return a + t[..., None] * d


def point_clearance_m(zone: Any, xy_m) -> np.ndarray:
    """Signed distance (n,) of points xy_m (n, 2) from the zone (without its margin)."""
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    if _is_circle(zone):
        return np.linalg.norm(xy - np.asarray(zone.center_m, dtype=float), axis=1) - zone.radius_m
    normal, offset, verts = halfplanes(zone)
    depth = (xy @ normal.T - offset).max(axis=1)  # < 0 inside: minus the distance to the nearest edge line
    nxt = np.roll(verts, -1, axis=0)
    near = _closest_on_segment(verts[None], nxt[None], xy[:, None])  # (n, k, 2)
    outside = np.linalg.norm(near - xy[:, None], axis=2).min(axis=1)
    return np.where(depth < 0, depth, outside)


def segment_clearance_m(zone: Any, a_m: np.ndarray, b_m: np.ndarray) -> np.ndarray:
    """Signed distance (…) of the straight segments a_m→b_m (…, 2) from the zone: the minimum over the
    whole segment, not only its ends (negative: the segment enters the zone)."""
    a, b = np.asarray(a_m, dtype=float), np.asarray(b_m, dtype=float)
    shape = a.shape[:-1]
    a, b = a.reshape(-1, 2), b.reshape(-1, 2)
    if _is_circle(zone):
        c = np.asarray(zone.center_m, dtype=float)
        return (np.linalg.norm(_closest_on_segment(a, b, c) - c, axis=1) - zone.radius_m).reshape(shape)
    normal, offset, verts = halfplanes(zone)
    # Inside depth along the segment, f(t) = max_k (nₖᵀ(a + t(b − a)) − bₖ): convex and piecewise linear in t,
    # so its minimum over [0, 1] is at an end or where two pieces cross.
    alpha = a @ normal.T - offset  # (s, k)
    beta = (b - a) @ normal.T
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = (alpha[:, None, :] - alpha[:, :, None]) / (beta[:, :, None] - beta[:, None, :])
    cand = np.concatenate([np.zeros((len(a), 1)), np.ones((len(a), 1)),
                           np.clip(np.nan_to_num(cross, nan=0.0, posinf=0.0, neginf=0.0), 0, 1).reshape(len(a), -1)], 1)
    depth = (alpha[:, None, :] + cand[..., None] * beta[:, None, :]).max(axis=2).min(axis=1)
    # Disjoint: the nearest pair is an end of the segment and an edge, or a vertex and the segment.
    ends = np.minimum(point_clearance_m(zone, a), point_clearance_m(zone, b))
    vert = np.linalg.norm(_closest_on_segment(a[:, None], b[:, None], verts[None]) - verts[None], axis=2).min(axis=1)
    return np.where(depth < 0, depth, np.minimum(ends, vert)).reshape(shape)


def touches_box(zone: Any, size_m: Sequence[float]) -> bool:
    """Whether the zone meets the area rectangle [0, size_x] × [0, size_y]."""
    size = np.asarray(size_m, dtype=float)
    if _is_circle(zone):
        c = np.asarray(zone.center_m, dtype=float)
        return bool(np.linalg.norm(np.clip(c, 0, size) - c) <= zone.radius_m)
    normal, offset, verts = halfplanes(zone)
    if (verts.max(axis=0) < 0).any() or (verts.min(axis=0) > size).any():
        return False
    corners = np.array([[0, 0], [size[0], 0], size, [0, size[1]]], dtype=float)
    return not bool((corners @ normal.T - offset > 0).all(axis=0).any())  # separating axes of two convex sets


def _hull_points(pos: np.ndarray, vel: np.ndarray, dt: float) -> np.ndarray:
    """(3, M, N − 1, 2): each slot's q[n], q[n+1] and Bézier control point q[n] + v[n]·dt/2."""
    return np.stack([pos[:, :-1], pos[:, 1:], pos[:, :-1] + 0.5 * dt * vel[:, :-1]])


def hull_rows(zone: Any, pos_m: np.ndarray, vel_m_s: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One zone's rows at the current trajectory (pos_m, vel_m_s: (M, N, 2)): unit u (M, N − 1, 2), β (M, N − 1)
    (metres, margin included) and the current slack min over the three hull points of uᵀx − β (M, N − 1)."""
    pts = _hull_points(np.asarray(pos_m, dtype=float), np.asarray(vel_m_s, dtype=float), dt_s)
    if _is_circle(zone):
        c = np.asarray(zone.center_m, dtype=float)
        edges = [(pts[0], pts[1]), (pts[1], pts[2]), (pts[2], pts[0])]
        near = np.stack([_closest_on_segment(a, b, c) for a, b in edges])  # (3, M, N − 1, 2)
        dist = np.linalg.norm(near - c, axis=-1)
        pick = np.take_along_axis(near, np.argmin(dist, axis=0)[None, ..., None], axis=0)[0]
        # c inside a (non-degenerate) hull: no nearest point apart from c; point away from the hull's centroid
        rel = pts - c
        turn = [rel[i][..., 0] * rel[(i + 1) % 3][..., 1] - rel[i][..., 1] * rel[(i + 1) % 3][..., 0] for i in range(3)]
        inside = ((turn[0] > 0) & (turn[1] > 0) & (turn[2] > 0)) | ((turn[0] < 0) & (turn[1] < 0) & (turn[2] < 0))
        away = np.where(inside[..., None], pts.mean(axis=0) - c, pick - c)
        norm = np.linalg.norm(away, axis=-1)
        unit = np.where(norm[..., None] > 1e-9, away / np.maximum(norm, 1e-300)[..., None], np.array([1.0, 0.0]))
        beta = unit @ c + zone.radius_m + zone.margin_m
    else:
        normal, offset, _ = halfplanes(zone)
        edge_slack = (pts @ normal.T).min(axis=0) - offset  # (M, N − 1, k)
        best = np.argmax(edge_slack, axis=-1)
        unit = normal[best]
        beta = offset[best] + zone.margin_m
    slack = np.einsum("pmnk,mnk->pmn", pts, unit).min(axis=0) - beta
    return unit, beta, slack


@dataclass(frozen=True, eq=False)
class KeepoutRows:
    """Rows uᵀx ≥ β (metres) for x in {q[n], q[n+1], q[n] + v[n]·dt/2} of UAV m in slot n.

    uav, slot: (r,) indices; unit: (r, 2); beta: (r,); zone: (r,) zone index (from 0)."""

    uav: np.ndarray
    slot: np.ndarray
    unit: np.ndarray
    beta: np.ndarray
    zone: np.ndarray

    def __len__(self) -> int:
        return len(self.beta)


def keepout_rows(zones: Sequence[Any], pos_m: np.ndarray, vel_m_s: np.ndarray, dt_s: float,
                 reach_m: float = np.inf) -> KeepoutRows:
    """Every zone's rows at the current trajectory, less those whose current slack exceeds ``reach_m`` (the
    farthest a hull point can move in the step: those rows cannot bind). No zones: no rows."""
    parts = []
    for k, zone in enumerate(zones):  # a handful of zones; each is vectorised over UAVs × slots
        unit, beta, slack = hull_rows(zone, pos_m, vel_m_s, dt_s)
        m, n = np.nonzero(slack <= reach_m)
        parts.append((m, n, unit[m, n], beta[m, n], np.full(len(m), k)))
    if not parts:
        return KeepoutRows(np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2)), np.zeros(0), np.zeros(0, int))
    return KeepoutRows(*(np.concatenate([p[i] for p in parts]) for i in range(5)))


@dataclass(frozen=True)
class Clearance:
    """The smallest margin-relative clearance of a trajectory's straight slot chords over all zones."""

    clearance_m: float  # the chord's signed distance from the zone itself
    margin_m: float
    zone: int  # from 0
    uav: int
    slot: int  # the chord from slot boundary ``slot`` to ``slot + 1``

    @property
    def shortfall_m(self) -> float:
        """How far inside the margin (> 0: a violation)."""
        return self.margin_m - self.clearance_m


def trajectory_clearance(zones: Sequence[Any], pos_m: np.ndarray) -> Clearance | None:
    """The chord (pos_m: (M, N, 2)) that comes closest to its zone's margin; None without zones."""
    pos = np.asarray(pos_m, dtype=float)
    worst: Clearance | None = None
    for k, zone in enumerate(zones):
        clear = segment_clearance_m(zone, pos[:, :-1], pos[:, 1:])  # (M, N − 1)
        m, n = np.unravel_index(int(np.argmin(clear - zone.margin_m)), clear.shape)
        cand = Clearance(float(clear[m, n]), float(zone.margin_m), k, int(m), int(n))
        if worst is None or cand.shortfall_m > worst.shortfall_m:
            worst = cand
    return worst
