"""Conic data assembled row block by row block (the SCA step of planner.trajectory and its feasibility
phase, planner.restore): rows of A x + s = b with s in the zero, nonnegative and second-order cones, in
that order, as Clarabel and SCS take them."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["Conic", "add_cones3", "add_difference_cones", "affine"]


class Conic:
    """Rows of A x + s = b, s ∈ K, gathered block by block in cone order."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.b: list[np.ndarray] = []
        self.n_rows = 0

    def add(self, cols: np.ndarray, vals: np.ndarray, b: np.ndarray) -> None:
        """cols, vals: (n_rows, k) terms per row (val 0 = absent); b: (n_rows,)."""
        cols = np.asarray(cols).reshape(len(b), -1)
        vals = np.broadcast_to(np.asarray(vals, dtype=float).reshape(len(b), -1) if np.ndim(vals) else vals, cols.shape)
        rows = np.broadcast_to(self.n_rows + np.arange(len(b))[:, None], cols.shape)
        keep = np.abs(vals) > 1e-12  # round-off coefficients (e.g. of a unit vector) are dropped
        self.rows.append(rows[keep])
        self.cols.append(cols[keep])
        self.vals.append(vals[keep])
        self.b.append(np.asarray(b, dtype=float))
        self.n_rows += len(b)

    def matrix(self, n_var: int) -> tuple[sp.csc_matrix, np.ndarray]:
        A = sp.csc_matrix((np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
                          shape=(self.n_rows, n_var))
        return A, np.concatenate(self.b)




def add_difference_cones(con: Conic, index: np.ndarray, bound: float) -> list[int]:
    """‖x[n+1] − x[n]‖ ≤ bound for an (M, T, 2) index array; returns the cone dims."""
    nxt, prev = index[:, 1:], index[:, :-1]
    pairs = [np.stack([nxt[..., 0], prev[..., 0]], -1), np.stack([nxt[..., 0], prev[..., 0]], -1),
             np.stack([nxt[..., 1], prev[..., 1]], -1)]
    cols = np.stack(pairs, axis=2).reshape(-1, 2)  # rows: bound (no terms), dx, dy
    count = nxt.shape[0] * nxt.shape[1]
    vals = np.tile([[0.0, 0.0], [-1.0, 1.0], [-1.0, 1.0]], (count, 1))
    con.add(cols, vals, np.tile([bound, 0.0, 0.0], count))
    return [3] * count


def affine(const, *terms):
    """An affine expression per UAV-slot, const + Σ coef·x[index] for terms (index, coef) of shape
    (M, N); returned flat as (cols (n, k), coefs (n, k), const (n,))."""
    if not terms:
        return np.zeros((np.size(const), 0), dtype=int), np.zeros((np.size(const), 0)), np.atleast_1d(const)
    cols = np.stack([np.asarray(i) for i, _ in terms], -1)
    coefs = np.stack([np.broadcast_to(c, cols.shape[:-1]) for _, c in terms], -1)
    const = np.broadcast_to(const, cols.shape[:-1])
    return cols.reshape(-1, len(terms)), coefs.reshape(-1, len(terms)), const.reshape(-1).astype(float)


def add_cones3(con: Conic, e0, e1, e2) -> None:
    """The cones ‖(e1, e2)‖ ≤ e0, one per row of the affine expressions (scalar ones broadcast)."""
    n = max(len(e[2]) for e in (e0, e1, e2))
    k = max(e[0].shape[1] for e in (e0, e1, e2))
    cols = np.zeros((n, 3, k), dtype=int)
    vals = np.zeros((n, 3, k))
    b = np.zeros((n, 3))
    for j, (c, v, const) in enumerate((e0, e1, e2)):
        cols[:, j, :c.shape[1]] = c
        vals[:, j, :c.shape[1]] = -v  # s = b − A x is the expression
        b[:, j] = const
    con.add(cols.reshape(n * 3, k), vals.reshape(n * 3, k), b.reshape(-1))
