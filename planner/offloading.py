"""P1.1: task offloading with F and Q fixed, two strategies behind one interface.

Per slot the problem is a bipartite b-matching of users to UAV servers
(capacity S_max each) or to their own device. With a CPU share fixed per
(slot, user, UAV) pair the cost is linear in the decision:

    c[n,u,m]   = w_d·(D/R + W/f) + w_e·κ f² W − w_k·D     (offload; +∞ if T_off > τ)
    c_loc[n,u] = w_d·W/f_u + w_x·[W/f_u > τ]              (local; w_x the miss weight)

``assignment`` solves it exactly (min-cost assignment on S_max copies of each
UAV plus one local column per user; the LP is totally unimodular so this is
the LP optimum). ``rounding`` is the paper's: solve the LP relaxation with a
convex solver (Clarabel's interior point, or OSQP), threshold at δ, report the
violation Δ and repair it. Interior-point and ADMM solutions of a degenerate
LP can be fractional, which is where rounding loses to the exact assignment.

Pairs not yet assigned need a CPU estimate: the share they would get joining
the UAV, f_max / (|S| + 1), since the KKT shares of equal tasks are equal.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from planner.solvers import SolveStatus, solve_lp

__all__ = ["OffloadCosts", "OffloadResult", "Strategy", "cpu_estimate", "local_cost", "marginal_offload_costs",
           "offload_costs", "solve_offloading"]

_BIG = 1e18  # stands for +∞ in the assignment matrix (scipy rejects rows of all-inf)


class Strategy(enum.Enum):
    """How P1.1 is solved. ``assignment``/``rounding`` work on the linear costs of this module;
    ``exact``/``search`` price every decision with exact KKT shares (:mod:`planner.exact`,
    :mod:`planner.search`); ``auto`` is exact where :func:`planner.exact.exact_fits`, else search."""

    ASSIGNMENT = "assignment"
    ROUNDING = "rounding"
    EXACT = "exact"
    SEARCH = "search"
    AUTO = "auto"

    @property
    def linear(self) -> bool:
        return self in (Strategy.ASSIGNMENT, Strategy.ROUNDING)


@dataclass(frozen=True, eq=False)
class OffloadCosts:
    """offload: (n_slot, n_user, n_uav) with inf where infeasible; local: (n_slot, n_user).

    per_copy: optional (n_slot, n_user, n_uav, S_max) cost of being the k-th task
    on the server (non-decreasing in k); the assignment then prices congestion.
    """

    offload: np.ndarray
    local: np.ndarray
    per_copy: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class OffloadResult:
    """offload: (n_slot, n_user, n_uav) bool; cost: the linear objective Σ c of the decision."""

    offload: np.ndarray
    cost: float
    violation: float  # rounding's Δ before repair (0 for assignment)
    solver_s: float


def cpu_estimate(current_offload: np.ndarray, current_cpu_hz: np.ndarray, cpu_max_hz: float) -> np.ndarray:
    """(n_slot, n_user, n_uav): the current share where assigned, else f_max/(|S|+1)."""
    count = current_offload.sum(axis=1, keepdims=True)  # (N, 1, M)
    newcomer = cpu_max_hz / (count + 1.0)
    return np.where(current_offload, current_cpu_hz, np.broadcast_to(newcomer, current_offload.shape))


def offload_costs(
    task_bits: np.ndarray,
    work_cycles: np.ndarray,
    deadline_s: np.ndarray,
    rate_bps: np.ndarray,
    cpu_hz: np.ndarray,
    user_cpu_hz: float,
    kappa: float,
    w_delay: float,
    w_energy: float,
    w_bits: float,
    w_miss: float = 0.0,
) -> OffloadCosts:
    """Linear costs of each decision; shapes as in the module docstring."""
    D = task_bits[:, :, None]
    W = work_cycles[:, :, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_off = D / rate_bps + W / cpu_hz
    cost = w_delay * t_off + w_energy * kappa * cpu_hz**2 * W - w_bits * D
    ok = (task_bits[:, :, None] > 0) & (cpu_hz > 0) & np.isfinite(t_off) & (t_off <= deadline_s[None, :, None])
    return OffloadCosts(np.where(ok, cost, np.inf), local_cost(work_cycles, deadline_s, user_cpu_hz, w_delay, w_miss))


def local_cost(work_cycles: np.ndarray, deadline_s: np.ndarray, user_cpu_hz: float, w_delay: float,
               w_miss: float = 0.0) -> np.ndarray:
    """(n_slot, n_user): w_d·W/f_u, plus w_x where the device alone misses the deadline (n_user,); 0 without a task."""
    local_s = work_cycles / user_cpu_hz
    late = (work_cycles > 0) & (local_s > deadline_s[None, :] * (1 + 1e-9))
    return w_delay * local_s + np.where(late, w_miss, 0.0)


def marginal_offload_costs(
    task_bits: np.ndarray,
    work_cycles: np.ndarray,
    deadline_s: np.ndarray,
    rate_bps: np.ndarray,
    cpu_max_hz: float,
    capacity: int,
    user_cpu_hz: float,
    kappa: float,
    w_delay: float,
    w_energy: float,
    w_bits: float,
    w_miss: float = 0.0,
) -> OffloadCosts:
    """Costs with congestion priced in: the k-th task on a server adds its marginal delay.

    With k equal tasks sharing f_max, the server's total compute delay is
    k²·W/f_max, so the k-th adds (2k−1)·W/f_max (for KKT shares ∝ √W the
    marginal is (2·Σ√W_others·√W + W)/f_max, the same for equal tasks). The
    k-th copy is feasible when the deadline holds at the share f_max/k.
    """
    k = np.arange(1, capacity + 1, dtype=float)  # (S,)
    D = task_bits[:, :, None, None]
    W = work_cycles[:, :, None, None]
    share = cpu_max_hz / k
    with np.errstate(divide="ignore", invalid="ignore"):
        trans = D / rate_bps[..., None]
        t_off = trans + W / share
        cost = w_delay * (trans + (2 * k - 1) * W / cpu_max_hz) + w_energy * kappa * share**2 * W - w_bits * D
    ok = (D > 0) & np.isfinite(t_off) & (t_off <= deadline_s[None, :, None, None])
    per_copy = np.where(ok, cost, np.inf)
    return OffloadCosts(per_copy[..., 0], local_cost(work_cycles, deadline_s, user_cpu_hz, w_delay, w_miss), per_copy)


def _assignment(costs: OffloadCosts, capacity: int) -> tuple[np.ndarray, float]:
    # Imported here: scipy.optimize pulls in scipy.special, fft, linalg and spatial (about 0.25 s of CPU), and a
    # flight of a plan file never calls this unless it re-routes tasks.
    from scipy.optimize import linear_sum_assignment

    n_slot, n_user, n_uav = costs.offload.shape
    if costs.per_copy is not None:
        capacity = costs.per_copy.shape[3]
        copies = costs.per_copy
    else:
        copies = np.repeat(costs.offload[..., None], capacity, axis=3)
    offload = np.zeros((n_slot, n_user, n_uav), dtype=bool)
    local_block = np.full((n_user, n_user), _BIG)
    diag = np.arange(n_user)
    total = 0.0
    for n in range(n_slot):  # one small assignment per slot; scipy's LAPJV is C
        block = copies[n].reshape(n_user, n_uav * capacity)  # columns: UAV-major, copy-minor
        uav_block = np.where(np.isfinite(block), block, _BIG)
        local_block[diag, diag] = costs.local[n]
        rows, cols = linear_sum_assignment(np.hstack([uav_block, local_block]))
        chosen = cols < n_uav * capacity
        users, picked = rows[chosen], cols[chosen]
        real = np.isfinite(block[users, picked])
        offload[n, users[real], picked[real] // capacity] = True
        total += float(block[users[real], picked[real]].sum())
        home = np.setdiff1d(np.arange(n_user), users[real])
        total += float(costs.local[n, home].sum())
    return offload, total


def _relaxation_constraints(n_slot: int, n_user: int, n_uav: int) -> sp.csc_matrix:
    """Rows: Σ_m x ≤ 1 per (slot, user), then Σ_u x ≤ S_max per (slot, UAV); x is (n, u, m) in C order."""
    per_user = sp.kron(sp.eye(n_slot * n_user), np.ones((1, n_uav)))
    per_uav = sp.kron(sp.eye(n_slot), sp.kron(np.ones((1, n_user)), sp.eye(n_uav)))
    return sp.vstack([per_user, per_uav], format="csc")


def _solve_lp(c: np.ndarray, upper: np.ndarray, capacity: int, shape: tuple[int, int, int], solver: str) -> tuple[np.ndarray, float]:
    """min cᵀx, 0 ≤ x ≤ upper, assignment rows ≤ 1 and capacity rows ≤ S_max. Returns (x, solve s)."""
    n_slot, n_user, n_uav = shape
    G = _relaxation_constraints(n_slot, n_user, n_uav)
    rhs = np.concatenate([np.ones(n_slot * n_user), np.full(n_slot * n_uav, float(capacity))])
    sol = solve_lp(c, G, rhs, upper, solver)
    if sol.status is SolveStatus.FAILED:
        raise RuntimeError(f"rounding LP ({sol.backend}): {sol.text}")
    return sol.x, sol.solve_s


def _rounding(costs: OffloadCosts, capacity: int, threshold: float, solver: str) -> tuple[np.ndarray, float, float]:
    shape = costs.offload.shape
    feasible = np.isfinite(costs.offload)
    delta_cost = np.where(feasible, costs.offload - costs.local[:, :, None], 0.0)
    scale = max(float(np.abs(delta_cost).max(initial=0.0)), 1e-300)
    x, solve_s = _solve_lp((delta_cost / scale).reshape(-1), feasible.reshape(-1).astype(float), capacity, shape, solver)
    relaxed = np.clip(x.reshape(shape), 0.0, 1.0)
    rounded = (relaxed >= threshold) & feasible
    # Δ: worst excess of the rounded decision over the relaxed constraints.
    violation = float(max((rounded.sum(axis=2) - 1).max(initial=0), (rounded.sum(axis=1) - capacity).max(initial=0), 0))
    # Repair: keep each user's best UAV, then each server's S_max best tasks; drop non-improving ones.
    cost_off = np.where(rounded, costs.offload, np.inf)
    best = np.argmin(cost_off, axis=2)
    keep = np.zeros_like(rounded)
    n_idx, u_idx = np.nonzero(rounded.any(axis=2))
    keep[n_idx, u_idx, best[n_idx, u_idx]] = True
    keep &= costs.offload < costs.local[:, :, None]
    for n, m in zip(*np.nonzero(keep.sum(axis=1) > capacity)):
        users = np.nonzero(keep[n, :, m])[0]
        saving = costs.local[n, users] - costs.offload[n, users, m]
        keep[n, users[np.argsort(-saving)[capacity:]], m] = False
    return keep, violation, solve_s


def solve_offloading(
    costs: OffloadCosts,
    capacity: int,
    strategy: Strategy = Strategy.ASSIGNMENT,
    threshold: float = 0.5,
    solver: str = "clarabel",
) -> OffloadResult:
    if not strategy.linear:
        raise ValueError(f"{strategy.value} offloading needs the KKT problem (planner.exact), not linear costs")
    start = time.perf_counter()
    if strategy is Strategy.ASSIGNMENT:
        offload, cost = _assignment(costs, capacity)
        return OffloadResult(offload, cost, 0.0, time.perf_counter() - start)
    offload, violation, solve_s = _rounding(costs, capacity, threshold, solver)
    cost = float(np.where(offload, costs.offload, 0.0).sum() + np.where(offload.any(axis=2), 0.0, costs.local).sum())
    return OffloadResult(offload, cost, violation, solve_s)
