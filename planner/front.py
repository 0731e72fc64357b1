"""Pareto fronts of plans: objectives, weight points, domination and an exact hypervolume.

Pure numpy, no I/O: :mod:`mecflight.fronts` runs the points and writes the files.

Objectives (all minimised here; ``bits`` is negated so more offloaded data is better):

    delay   -> Metrics.delay_s          energy -> Metrics.uav_energy_j
    bits    -> −Metrics.offloaded_bits  misses -> Metrics.deadline_misses

Weight points (:func:`scan_weights`) are a deterministic low-discrepancy set on the
simplex of the chosen objectives: an unscrambled Sobol sequence mapped to the
simplex by stick-breaking with Beta inverse CDFs (one-to-one, and uniform on the
simplex for uniform input, so the points stay well spread and distinct),
scaled so the weights sum to the number of chosen objectives (the default
1, 1, 1 is the centre) and floored at ``WEIGHT_FLOOR`` of that sum so no
objective is ignored outright. A term of the paper's ρ (delay, energy, bits)
that is not chosen keeps that floor weight too — with no weight on energy the
trajectory step has no reason to fly smoothly, and its plans stop being
flyable — and ``misses``, not chosen, gets 0 (the paper's ρ).

The hypervolume (:func:`hypervolume`) is exact, by slicing along the last axis
and recursing (HSO): O(n^(d−1)) for n points in d ≤ 4 dimensions, which at the
tens of points of a front is instant.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from planner.errors import InputError

__all__ = ["OBJECTIVES", "WEIGHT_FLOOR", "anchor_weights", "dominated_mask", "hypervolume", "normalise_front",
           "objective_matrix", "parse_objectives", "range_scales", "scan_weights"]

# objective name -> (metric, sign: +1 minimise, −1 maximise)
OBJECTIVES: dict[str, tuple[str, float]] = {
    "delay": ("delay_s", 1.0),
    "energy": ("uav_energy_j", 1.0),
    "bits": ("offloaded_bits", -1.0),
    "misses": ("deadline_misses", 1.0),
}
WEIGHT_FLOOR = 0.02  # share of the weight sum each chosen objective keeps at least


def parse_objectives(text: str | Sequence[str] | None) -> tuple[str, ...]:
    """``"delay,energy"`` -> ("delay", "energy") in canonical order; at least two, no unknowns."""
    if text is None:
        return tuple(OBJECTIVES)
    names = [n.strip() for n in (text.split(",") if isinstance(text, str) else text) if n.strip()]
    for name in names:
        if name not in OBJECTIVES:
            raise InputError("objectives", name, f"unknown objective (known: {', '.join(OBJECTIVES)})")
    chosen = tuple(n for n in OBJECTIVES if n in names)
    if len(chosen) < 2:
        raise InputError("objectives", ",".join(names) or "''", "a front needs at least two objectives")
    return chosen


def scan_weights(objectives: Sequence[str], count: int) -> np.ndarray:
    """(count, 4) weights (delay, energy, bits, misses) on the simplex of ``objectives`` (module docstring)."""
    k = len(objectives)
    if count <= 0:
        return np.zeros((0, 4))
    simplex = np.ones((count, 1))
    if k > 1:
        from scipy.stats import qmc

        # Skip the Sobol origin (a vertex), then take the next points: deterministic and well spread.
        u = qmc.Sobol(d=k - 1, scramble=False).random(2 ** math.ceil(math.log2(count + 1)))[1:count + 1]
        rest = np.ones(count)
        parts = []
        for j in range(k - 1):  # the share of what is left, Beta(1, k−1−j) by its inverse CDF
            share = rest * (1.0 - (1.0 - u[:, j]) ** (1.0 / (k - 1 - j)))
            parts.append(share)
            rest = rest - share
        simplex = np.column_stack([*parts, rest])  # (count, k), rows sum to 1
    return _on_objectives(objectives, simplex)


def anchor_weights(objectives: Sequence[str]) -> np.ndarray:
    """(k, 4) weights, one per chosen objective: all of it on that one but the floors (the simplex's
    vertices, floored like :func:`scan_weights`). Their plans span each objective's range."""
    return _on_objectives(objectives, np.eye(len(objectives)))


def _on_objectives(objectives: Sequence[str], simplex: np.ndarray) -> np.ndarray:
    """(n, k) rows on the unit simplex of the chosen objectives -> (n, 4) floored weights summing to k."""
    k = len(objectives)
    simplex = WEIGHT_FLOOR + (1.0 - k * WEIGHT_FLOOR) * simplex
    out = np.zeros((len(simplex), 4))
    out[:, :3] = k * WEIGHT_FLOOR
    for j, name in enumerate(objectives):
        out[:, list(OBJECTIVES).index(name)] = k * simplex[:, j]
    return out


def range_scales(values: np.ndarray, refs: np.ndarray) -> np.ndarray:
    """(k,) factors for the chosen objectives' weights so that equal weights trade equal shares of each
    objective's range over ``values`` (n, k) instead of equal shares of ρ's normalisers ``refs`` (k,).

    ρ's weight w_i multiplies value_i/ref_i, so w_i ∝ ref_i/range_i gives every range the same
    pull. Scaled to geometric mean 1; an objective with a flat or unknown range gets 1 before that.
    """
    v = np.asarray(values, dtype=float).reshape(-1, len(refs))
    span = v.max(axis=0) - v.min(axis=0) if len(v) else np.zeros(len(refs))
    ok = np.isfinite(span) & (span > 0)
    raw = np.where(ok, np.asarray(refs, dtype=float) / np.where(ok, span, 1.0), np.nan)
    if not ok.any():
        return np.ones(len(refs))
    centre = math.exp(float(np.mean(np.log(raw[ok]))))
    return np.where(ok, raw / centre, 1.0)


def objective_matrix(rows: Sequence[dict], objectives: Sequence[str]) -> np.ndarray:
    """(n, d) values to minimise, from rows with the metric columns."""
    return np.array([[OBJECTIVES[o][1] * float(r[OBJECTIVES[o][0]]) for o in objectives] for r in rows],
                    dtype=float).reshape(len(rows), len(objectives))


def dominated_mask(values: np.ndarray) -> np.ndarray:
    """(n,) bool: row i is dominated (another row is ≤ everywhere and < somewhere), or repeats an
    earlier identical row. values: (n, d), minimised."""
    v = np.asarray(values, dtype=float)
    le = (v[:, None, :] <= v[None, :, :]).all(axis=2)  # le[j, i]: j ≤ i everywhere
    lt = (v[:, None, :] < v[None, :, :]).any(axis=2)
    dominated = (le & lt).any(axis=0)
    same = le & le.T
    earlier_twin = np.triu(same, k=1).any(axis=0)  # an identical row with a smaller index
    return dominated | earlier_twin


def normalise_front(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(values − lo)/(hi − lo) per axis; a flat axis (hi = lo) maps to 0."""
    span = np.where(hi > lo, hi - lo, 1.0)
    return np.where(hi > lo, (np.asarray(values, dtype=float) - lo) / span, 0.0)


def hypervolume(points: np.ndarray, reference: Sequence[float]) -> float:
    """Exact volume dominated by ``points`` (n, d), minimised, and bounded by ``reference`` (d,).

    Points not strictly better than the reference on every axis add nothing.
    """
    ref = np.asarray(reference, dtype=float)
    p = np.asarray(points, dtype=float).reshape(-1, len(ref))
    p = p[(p < ref).all(axis=1)]
    if len(p) == 0:
        return 0.0
    return _hso(p, ref)


def _hso(p: np.ndarray, ref: np.ndarray) -> float:
    d = p.shape[1]
    if d == 1:
        return float(ref[0] - p[:, 0].min())
    if d == 2:
        order = np.lexsort((p[:, 1], p[:, 0]))
        x, y = p[order, 0], p[order, 1]
        best = np.minimum.accumulate(y)  # the lowest y among points with x ≤ this x
        widths = np.diff(np.append(x, ref[0]))
        return float(np.sum(widths * (ref[1] - best)))
    order = np.argsort(p[:, -1], kind="stable")
    p = p[order]
    total = 0.0
    for i in range(len(p)):
        top = p[i + 1, -1] if i + 1 < len(p) else ref[-1]
        height = top - p[i, -1]
        if height > 0:
            total += height * _hso(p[: i + 1, :-1], ref[:-1])
    return total
