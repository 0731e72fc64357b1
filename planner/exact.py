"""Exact offloading and CPU allocation at a fixed trajectory.

With Q fixed the rates are fixed, flight energy is a constant, and every other
term of ρ and every constraint on (A, F) is per slot or per (slot, UAV): the
joint problem in (A, F) splits into one problem per slot. Relative to running
every task locally, a UAV m serving the user set S in slot n costs

    Δ_m(S) = Σ_{u∈S} [w_d·(D_u/R_um + W_u/f_u) + w_e·κ·f_u²·W_u − w_k·D_u − w_d·W_u/f_loc − w_x·[W_u/f_loc > τ_u]]

at the KKT shares f of S (:func:`planner.allocation.allocate_groups`, deadline
floors included), +∞ when |S| > S_max or the floors do not fit. A slot's optimum
is the least Σ_m Δ_m(S_m) over disjoint S_1 … S_M, found by a DP over UAVs on
bit masks of the users:

    F_M(T) = min_{S ⊆ T} Δ_M(S)                              (a subset-minimum transform)
    F_m(T) = min_{S ⊆ T, |S| ≤ S_max} Δ_m(S) + F_{m+1}(T \\ S)  (subset convolution, m = 2 … M−1)
    optimum = min_{|S| ≤ S_max} Δ_1(S) + F_2(all \\ S)

All slots go at once: the tables are (n_slot, 2^U). Cost, with K = Σ_{k ≤ S_max} C(U, k)
subsets: N·M·K small KKT solves, N·U·2^U for the last UAV, N·K·2^U for each middle
UAV, and N·K for the first; memory N·2^U·8·M bytes (one float table per UAV after the
first, kept to read the optimal sets back without argmin tables).

Where it stops being practical (``python tools/bench_planner.py --exact-scaling``:
one call at the reference loop, N = 50, S_max = 4, on the shared 2-core machine
at load ≈3–4): with M = 2 a call takes 0.05 s at U = 8, 0.3 s at 12, 1.6 s at 16
and 2.3 s at 18, where the tables reach 210 MB per call and grow 4× per two
users (2^U masks × N slots × 8 bytes × M); each middle UAV (M ≥ 3) adds a pass
over the K subsets, 0.8 s at M = 3, U = 12 and 2.9 s at U = 14. :func:`exact_fits`
caps the estimate at EXACT_MAX_OPS table operations and EXACT_MAX_BYTES of
tables (U ≤ 16 with two UAVs, U ≤ 12 with three); beyond it the planner uses
:mod:`planner.search`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from math import comb

import numpy as np

from planner.allocation import allocate_groups

__all__ = ["EXACT_MAX_BYTES", "EXACT_MAX_OPS", "MAX_EXACT_USERS", "ExactResult", "OffloadProblem", "exact_cost_estimate",
           "exact_fits", "exact_offloading", "offload_problem", "subset_table"]

# Budget for the exact method (elementary table operations and table bytes per call).
EXACT_MAX_OPS = 2.0e8
EXACT_MAX_BYTES = 2.0e8
MAX_EXACT_USERS = 24  # past this the (n_slot, 2^U) tables alone are gigabytes


@dataclass(frozen=True, eq=False)
class OffloadProblem:
    """The per-slot (A, F) problem at fixed rates.

    work_cycles: (n_slot, n_user) W = D·C; floor_hz: (n_slot, n_user, n_uav) deadline floors
    (inf where the deadline cannot be met); pair_cost: (n_slot, n_user, n_uav) the CPU-free
    part of Δ, w_d·D/R − w_k·D − local; ok: (n_slot, n_user, n_uav) pairs that may offload;
    local: (n_slot, n_user) the local cost w_d·W/f_loc, plus the miss weight where the device
    misses the deadline (0 without a task).
    """

    work_cycles: np.ndarray
    floor_hz: np.ndarray
    pair_cost: np.ndarray
    ok: np.ndarray
    local: np.ndarray
    capacity: int
    cpu_max_hz: float
    w_delay: float
    w_energy: float
    kappa: float

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.pair_cost.shape  # type: ignore[return-value]

    def group_cost(self, slot: np.ndarray, uav: np.ndarray, members: np.ndarray) -> np.ndarray:
        """Δ of each group: slot, uav (n_group,), members (n_group, k) user indices, −1 = empty.

        +inf where a member may not offload there or the floors do not fit.
        """
        members = np.asarray(members)
        slot_b = np.asarray(slot)[:, None]
        uav_b = np.asarray(uav)[:, None]
        present = members >= 0
        user = np.where(present, members, 0)
        ok = np.where(present, self.ok[slot_b, user, uav_b], True).all(axis=1)
        cost = np.full(len(members), np.inf)
        cost[ok & ~present.any(axis=1)] = 0.0
        solve = ok & present.any(axis=1)
        if not solve.any():
            return cost
        s_b, u_b, m_b, p_b = slot_b[solve], user[solve], uav_b[solve], present[solve]
        work = np.where(p_b, self.work_cycles[s_b, u_b], 0.0)
        floor = np.where(p_b, self.floor_hz[s_b, u_b, m_b], 0.0)
        alloc = allocate_groups(work, floor, self.cpu_max_hz, self.w_delay, self.w_energy, self.kappa)
        f = np.where(p_b, alloc.cpu_hz, 1.0)
        cpu_term = np.where(p_b, self.w_delay * work / f + self.w_energy * self.kappa * f**2 * work, 0.0)
        fixed = np.where(p_b, self.pair_cost[s_b, u_b, m_b], 0.0)
        cost[solve] = np.where(alloc.feasible, (cpu_term + fixed).sum(axis=1), np.inf)
        return cost


def offload_problem(
    task_bits: np.ndarray,
    work_cycles: np.ndarray,
    floor_hz: np.ndarray,
    rate_bps: np.ndarray,
    capacity: int,
    cpu_max_hz: float,
    user_cpu_hz: float,
    kappa: float,
    w_delay: float,
    w_energy: float,
    w_bits: float,
    deadline_s: np.ndarray | None = None,
    w_miss: float = 0.0,
) -> OffloadProblem:
    """Build the problem; shapes as in :class:`OffloadProblem`, task_bits (n_slot, n_user).

    With ``deadline_s`` (n_user,) and ``w_miss``, a task whose device alone misses its deadline
    costs w_miss more at home; an offloaded task meets it (its floor), so Δ prices the miss exactly.
    """
    late = np.zeros_like(work_cycles, dtype=bool)
    if deadline_s is not None:
        late = (task_bits > 0) & (work_cycles / user_cpu_hz > np.asarray(deadline_s)[None, :] * (1 + 1e-9))
    local = np.where(task_bits > 0, w_delay * work_cycles / user_cpu_hz + np.where(late, w_miss, 0.0), 0.0)
    ok = (task_bits[:, :, None] > 0) & (rate_bps > 0) & np.isfinite(floor_hz) & (floor_hz <= cpu_max_hz)
    with np.errstate(divide="ignore", invalid="ignore"):
        pair = w_delay * task_bits[:, :, None] / rate_bps - w_bits * task_bits[:, :, None] - local[:, :, None]
    return OffloadProblem(work_cycles, np.where(ok, floor_hz, np.inf), np.where(ok, pair, np.inf), ok, local,
                          int(capacity), float(cpu_max_hz), float(w_delay), float(w_energy), float(kappa))


def subset_table(n_user: int, capacity: int) -> tuple[np.ndarray, np.ndarray]:
    """All non-empty user sets of size ≤ capacity: masks (K,) int64 and members (K, capacity), −1 padded."""
    size = min(capacity, n_user)
    rows = [c + (-1,) * (size - len(c)) for k in range(1, size + 1) for c in itertools.combinations(range(n_user), k)]
    members = np.array(rows, dtype=np.int64).reshape(-1, size)
    masks = np.where(members >= 0, np.left_shift(1, np.maximum(members, 0)), 0).sum(axis=1).astype(np.int64)
    return masks, members


def exact_cost_estimate(n_slot: int, n_user: int, n_uav: int, capacity: int) -> tuple[float, float]:
    """(table operations, table bytes) of one :func:`exact_offloading` call."""
    k = sum(comb(n_user, j) for j in range(1, min(capacity, n_user) + 1))
    masks = 2.0**n_user
    ops = n_slot * n_uav * k * min(capacity, n_user) * 40.0  # KKT solves, ~40 ops per member
    if n_uav >= 2:
        # A middle UAV's convolution step costs about a quarter of a subset-minimum step (measured).
        ops += n_slot * n_user * masks + 0.25 * n_slot * (n_uav - 2) * k * masks
    table_bytes = n_slot * masks * 8.0 * max(n_uav, 1) if n_uav >= 2 else 0.0
    return ops, table_bytes


def exact_fits(n_slot: int, n_user: int, n_uav: int, capacity: int) -> bool:
    """Whether the exact method fits the budget (EXACT_MAX_OPS, EXACT_MAX_BYTES)."""
    if n_user > MAX_EXACT_USERS:
        return False
    ops, table_bytes = exact_cost_estimate(n_slot, n_user, n_uav, capacity)
    return ops <= EXACT_MAX_OPS and table_bytes <= EXACT_MAX_BYTES


@dataclass(frozen=True, eq=False)
class ExactResult:
    """offload: (n_slot, n_user, n_uav) bool; delta: (n_slot,) least Σ Δ per slot (≤ 0)."""

    offload: np.ndarray
    delta: np.ndarray

    @property
    def cost(self) -> float:
        return float(self.delta.sum())


def _subset_min(table: np.ndarray, n_user: int) -> np.ndarray:
    """G(T) = min_{S ⊆ T} table(S) over the last axis (2^U), in place, one bit at a time."""
    n_slot = table.shape[0]
    for i in range(n_user):
        lo, step = 2**i, 2 ** (n_user - i - 1)
        b = table.reshape(n_slot, step, 2, lo)
        np.minimum(b[:, :, 1, :], b[:, :, 0, :], out=b[:, :, 1, :])
    return table


def _best_subset(delta_m: np.ndarray, masks: np.ndarray, rest: np.ndarray,
                 after: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Per slot, the small S ⊆ rest (or ∅) minimising Δ_m(S) + after(rest \\ S); after None means 0.

    delta_m: (n_slot, K); rest: (n_slot,) masks; after: (n_slot, 2^U) or None.
    Returns the chosen masks (n_slot,) and their Δ_m (0 for ∅).
    """
    rows = np.arange(len(rest))
    inside = (masks[None, :] & ~rest[:, None]) == 0  # (n_slot, K)
    cand = np.where(inside, delta_m, np.inf)
    empty = np.zeros(len(rest))
    if after is not None:
        cand = cand + after[rows[:, None], rest[:, None] ^ np.where(inside, masks[None, :], 0)]
        empty = after[rows, rest]
    pick = np.argmin(cand, axis=1)
    use = cand[rows, pick] < empty
    return np.where(use, masks[pick], 0), np.where(use, delta_m[rows, pick], 0.0)


def exact_offloading(problem: OffloadProblem) -> ExactResult:
    """The optimal offloading of every slot (module docstring); raises ValueError past 24 users."""
    n_slot, n_user, n_uav = problem.shape
    if n_user > MAX_EXACT_USERS:
        raise ValueError(f"exact offloading over {n_user} users needs 2^{n_user} masks per slot; use search")
    masks, members = subset_table(n_user, problem.capacity)
    k = len(masks)
    slot = np.repeat(np.arange(n_slot), n_uav * k)
    uav = np.tile(np.repeat(np.arange(n_uav), k), n_slot)
    delta = problem.group_cost(slot, uav, np.tile(members, (n_slot * n_uav, 1))).reshape(n_slot, n_uav, k)
    full = np.full(n_slot, 2**n_user - 1, dtype=np.int64)
    # tables[m] = F_{m+1} for m = 1 … M−1 (F of the UAVs after m), built from the last UAV back.
    tables: list[np.ndarray | None] = [None] * n_uav
    if n_uav >= 2:
        table = np.full((n_slot, 2**n_user), np.inf)
        table[:, 0] = 0.0
        table[:, masks] = delta[:, n_uav - 1]
        tables[n_uav - 2] = table = _subset_min(table, n_user)
        all_masks = np.arange(2**n_user, dtype=np.int64)
        for m in range(n_uav - 2, 0, -1):
            # F_m(T) = min over small S ⊆ T of Δ_m(S) + F_{m+1}(T \ S); S = ∅ keeps F_{m+1}.
            new = table.copy()
            for j in range(k):
                rest = all_masks[(all_masks & masks[j]) == 0]
                target = rest | masks[j]
                new[:, target] = np.minimum(new[:, target], delta[:, m, j, None] + table[:, rest])
            tables[m - 1] = table = new
    chosen = np.zeros((n_slot, n_uav), dtype=np.int64)
    total = np.zeros(n_slot)
    rest = full
    for m in range(n_uav):
        chosen[:, m], value = _best_subset(delta[:, m], masks, rest, tables[m])
        total += value
        rest = rest ^ chosen[:, m]
    return ExactResult(_to_offload(chosen, n_user), total)


def _to_offload(chosen: np.ndarray, n_user: int) -> np.ndarray:
    """(n_slot, n_uav) masks -> (n_slot, n_user, n_uav) bool."""
    bits = (chosen[:, None, :] >> np.arange(n_user)[None, :, None]) & 1
    return bits.astype(bool)
