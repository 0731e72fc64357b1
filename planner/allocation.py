"""P1.2: UAV CPU allocation by KKT conditions and bisection on λ.

For each UAV m and slot n, over the tasks S offloaded to it,

    min Σ_u  w_d·W_u/f_u + w_e·κ·f_u²·W_u     s.t.  Σ_u f_u ≤ f_max,  f_u ≥ l_u,

with W = D·C and w_d, w_e the (normalised) delay and energy weights. The
deadline floor l_u = W_u / (τ_u − D_u/R) keeps offloaded tasks on time (the
paper's P1.2 leaves it implicit). Stationarity gives, with μ_u ≥ 0 for the
floors, f_u(λ) = max(l_u, root of 2 w_e κ W f³ + λ f² − w_d W = 0) — the
paper's eq. 33 — and Σ f(λ) is decreasing in λ, so λ = 0 when Σ f(0) ≤ f_max,
else bisection on λ until Σ f = f_max (the sum, not a single f as in the
paper's Algorithm 1). All UAVs and slots are solved at once, vectorised.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Allocation", "allocate_cpu", "cubic_root_f"]


def cubic_root_f(a: np.ndarray, lam: np.ndarray, b: np.ndarray, iterations: int = 60) -> np.ndarray:
    """Positive root of a f³ + λ f² − b = 0 (a ≥ 0, λ ≥ 0, b > 0), elementwise.

    Newton from the right converges monotonically: the cubic is increasing and
    convex on f > 0. The start is the larger of the two single-term roots.
    """
    a = np.asarray(a, dtype=float)
    lam = np.asarray(lam, dtype=float)
    b = np.asarray(b, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        f_cubic = np.where(a > 0, np.cbrt(b / np.where(a > 0, a, 1.0)), np.inf)
        f_square = np.where(lam > 0, np.sqrt(b / np.where(lam > 0, lam, 1.0)), np.inf)
    f = np.minimum(f_cubic, f_square)
    f = np.where(np.isfinite(f), f, 1.0)
    for _ in range(iterations):
        g = a * f**3 + lam * f**2 - b
        dg = 3 * a * f**2 + 2 * lam * f
        step = np.where(dg > 0, g / np.where(dg > 0, dg, 1.0), 0.0)
        f_next = f - step
        if np.all(np.abs(step) <= 1e-12 * np.abs(f)):
            f = f_next
            break
        f = np.where(f_next > 0, f_next, 0.5 * f)
    return f


@dataclass(frozen=True, eq=False)
class Allocation:
    """cpu_hz: (n_slot, n_user, n_uav); lam: (n_slot, n_uav) multipliers; feasible: (n_slot, n_uav)."""

    cpu_hz: np.ndarray
    lam: np.ndarray
    feasible: np.ndarray
    bisection_steps: int


def allocate_cpu(
    offload: np.ndarray,
    work_cycles: np.ndarray,
    cpu_max_hz: float,
    w_delay: float,
    w_energy: float,
    kappa: float,
    floor_hz: np.ndarray | None = None,
    tol_rel: float = 1e-7,
) -> Allocation:
    """KKT allocation for every (slot, UAV) at once.

    offload: (n_slot, n_user, n_uav) bool. work_cycles: (n_slot, n_user) W = D·C.
    floor_hz: (n_slot, n_user, n_uav) lower bounds l (deadline floors), or None.
    Where the floors alone exceed f_max the group is marked infeasible and gets
    its floors scaled to fit (the caller moves a task off that UAV).
    """
    off = offload.astype(bool)
    W = np.where(off, work_cycles[:, :, None], 0.0)
    floor = np.zeros_like(W) if floor_hz is None else np.where(off, np.maximum(floor_hz, 0.0), 0.0)
    a = 2.0 * w_energy * kappa * W
    b = w_delay * W
    active = off & (W > 0)

    def f_of(lam: np.ndarray) -> np.ndarray:
        lam_b = np.broadcast_to(lam[:, None, :], W.shape)
        if w_delay <= 0:
            root = np.zeros_like(W)
        else:
            root = cubic_root_f(np.where(active, a, 1.0), lam_b, np.where(active, b, 1.0))
        return np.where(active, np.maximum(root, floor), 0.0)

    n_slot, _, n_uav = W.shape
    floor_sum = floor.sum(axis=1)
    feasible = floor_sum <= cpu_max_hz * (1 + 1e-12)
    lam0 = np.zeros((n_slot, n_uav))
    if w_delay > 0 and w_energy * kappa <= 0:
        # No energy term: f(0) is unbounded, the sum constraint is always active.
        f0_sum = np.where(active.any(axis=1), np.inf, 0.0)
    else:
        f0_sum = f_of(lam0).sum(axis=1)
    need = (f0_sum > cpu_max_hz) & feasible
    lam = lam0.copy()
    steps = 0
    if need.any():
        # Σ sqrt(b/λ) ≤ f_max bounds the root part from above.
        hi = np.where(need, (np.sqrt(b).sum(axis=1) / cpu_max_hz) ** 2 * 1.0001 + 1e-300, 0.0)
        for _ in range(200):
            too_low = need & (f_of(hi).sum(axis=1) > cpu_max_hz)
            if not too_low.any():
                break
            hi = np.where(too_low, hi * 4.0, hi)
        lo = np.zeros_like(hi)
        sum_hi = f_of(hi).sum(axis=1)
        for steps in range(1, 201):
            mid = 0.5 * (lo + hi)
            sum_mid = f_of(mid).sum(axis=1)
            over = sum_mid > cpu_max_hz
            lo = np.where(need & over, mid, lo)
            hi = np.where(need & ~over, mid, hi)
            sum_hi = np.where(need & ~over, sum_mid, sum_hi)
            if np.all(~need | (cpu_max_hz - sum_hi <= tol_rel * cpu_max_hz)):
                break
        lam = np.where(need, hi, 0.0)
    f = f_of(lam)
    # Where floors alone do not fit, scale them into the budget (caller repairs).
    scale = np.where(feasible, 1.0, cpu_max_hz / np.where(floor_sum > 0, floor_sum, 1.0))
    f = np.where(feasible[:, None, :], f, floor * scale[:, None, :])
    # Guard round-off so Σ f ≤ f_max holds exactly.
    total = f.sum(axis=1)
    shrink = np.where(total > cpu_max_hz, cpu_max_hz / np.where(total > 0, total, 1.0), 1.0)
    f = f * shrink[:, None, :]
    return Allocation(cpu_hz=f, lam=lam, feasible=feasible, bisection_steps=steps)
