"""Local search over offloading with exact KKT costs, for sizes the exact DP cannot take.

The moves, all priced by :meth:`planner.exact.OffloadProblem.group_cost` (exact
KKT shares with deadline floors), in every slot at once:

* single-user moves: a task to another UAV with a free slot, to its device, or
  from its device to a UAV;
* swaps: two tasks on different UAVs exchange servers, or a task on a UAV
  trades places with a task on its device (the way into a full server).

Each round applies the best improving move of every slot that has one (slots
are independent at a fixed trajectory); a slot whose single moves do not
improve is priced for swaps, and a slot with neither is finished. Every
applied move lowers the slot's cost, so the result is never worse than the
start, and it is a local optimum: no single move or swap improves it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.exact import OffloadProblem

__all__ = ["SearchResult", "best_single_moves", "current_cost", "local_search"]

_TOL = 1e-12  # a move must gain more than this (relative to the slot's scale) to count


@dataclass(frozen=True, eq=False)
class SearchResult:
    """offload: (n_slot, n_user, n_uav) bool; delta: (n_slot,) Σ Δ per slot; moves applied."""

    offload: np.ndarray
    delta: np.ndarray
    moves: int
    rounds: int

    @property
    def cost(self) -> float:
        return float(self.delta.sum())


class _State:
    """assign (n_slot, n_user): UAV index or −1 (local); members (n_slot, n_uav, S), −1 padded."""

    def __init__(self, problem: OffloadProblem, offload: np.ndarray) -> None:
        self.p = problem
        n_slot, n_user, n_uav = problem.shape
        off = offload.astype(bool) & problem.ok
        self.assign = np.where(off.any(axis=2), np.argmax(off, axis=2), -1)
        self.members = np.full((n_slot, n_uav, problem.capacity), -1, dtype=np.int64)
        for n, m in zip(*np.nonzero(np.ones((n_slot, n_uav), dtype=bool))):
            users = np.nonzero(self.assign[n] == m)[0][: problem.capacity]
            self.assign[n, np.nonzero(self.assign[n] == m)[0][problem.capacity:]] = -1
            self.members[n, m, : len(users)] = users
        slots = np.repeat(np.arange(n_slot), n_uav)
        uavs = np.tile(np.arange(n_uav), n_slot)
        self.group = problem.group_cost(slots, uavs, self.members.reshape(n_slot * n_uav, -1)).reshape(n_slot, n_uav)
        # A start group that cannot be served (floors do not fit) goes home whole.
        bad = ~np.isfinite(self.group)
        if bad.any():
            for n, m in zip(*np.nonzero(bad)):
                self.assign[n, self.members[n, m][self.members[n, m] >= 0]] = -1
                self.members[n, m] = -1
            self.group[bad] = 0.0

    def offload(self) -> np.ndarray:
        n_slot, n_user, n_uav = self.p.shape
        out = np.zeros((n_slot, n_user, n_uav), dtype=bool)
        n_idx, u_idx = np.nonzero(self.assign >= 0)
        out[n_idx, u_idx, self.assign[n_idx, u_idx]] = True
        return out


def _remove_gain(st: _State, slots: np.ndarray) -> np.ndarray:
    """(len(slots), n_uav, S): gain of sending member position p of UAV m home."""
    p = st.p
    mem = st.members[slots]  # (A, M, S)
    a, n_uav, cap = mem.shape
    trial = np.repeat(mem[:, :, None, :], cap, axis=2)  # (A, M, S, S): drop position j
    idx = np.arange(cap)
    trial[:, :, idx, idx] = -1
    s_idx = np.broadcast_to(slots[:, None, None], (a, n_uav, cap)).reshape(-1)
    m_idx = np.broadcast_to(np.arange(n_uav)[None, :, None], (a, n_uav, cap)).reshape(-1)
    valid = (mem >= 0).reshape(-1)
    cost = np.full(s_idx.shape, np.inf)
    cost[valid] = p.group_cost(s_idx[valid], m_idx[valid], trial.reshape(-1, cap)[valid])
    return st.group[slots][:, :, None] - cost.reshape(a, n_uav, cap)


def _add_gain(st: _State, slots: np.ndarray) -> np.ndarray:
    """(len(slots), n_uav, n_user): gain for UAV m of also serving user v (−inf where not possible)."""
    p = st.p
    _, n_user, n_uav = p.shape
    mem = st.members[slots]
    a, _, cap = mem.shape
    count = (mem >= 0).sum(axis=2)  # (A, M)
    assign = st.assign[slots]  # (A, U)
    room = count < cap
    possible = room[:, :, None] & (assign[:, None, :] != np.arange(n_uav)[None, :, None]) & \
        p.ok[slots].transpose(0, 2, 1)
    gain = np.full((a, n_uav, n_user), -np.inf)
    ai, mi, vi = np.nonzero(possible)
    if len(ai):
        trial = mem[ai, mi].copy()
        trial[np.arange(len(ai)), count[ai, mi]] = vi
        cost = p.group_cost(slots[ai], mi, trial)
        gain[ai, mi, vi] = st.group[slots[ai], mi] - cost
    return gain


def _replace_gain(st: _State, slots: np.ndarray) -> np.ndarray:
    """(len(slots), n_uav, S, n_user): gain for UAV m of serving v instead of member position j."""
    p = st.p
    _, n_user, n_uav = p.shape
    mem = st.members[slots]
    a, _, cap = mem.shape
    assign = st.assign[slots]
    possible = (mem >= 0)[:, :, :, None] & (assign[:, None, None, :] != np.arange(n_uav)[None, :, None, None]) & \
        p.ok[slots].transpose(0, 2, 1)[:, :, None, :]
    gain = np.full((a, n_uav, cap, n_user), -np.inf)
    ai, mi, ji, vi = np.nonzero(possible)
    if len(ai):
        trial = mem[ai, mi].copy()
        trial[np.arange(len(ai)), ji] = vi
        cost = p.group_cost(slots[ai], mi, trial)
        gain[ai, mi, ji, vi] = st.group[slots[ai], mi] - cost
    return gain


def _single_moves(st: _State, slots: np.ndarray):
    """Best single-user move per slot: (gain (A,), user (A,), target UAV or −1 (A,))."""
    _, n_user, n_uav = st.p.shape
    a = len(slots)
    remove = _remove_gain(st, slots)  # (A, M, S)
    add = _add_gain(st, slots)  # (A, M, U)
    assign = st.assign[slots]
    # Gain of taking each user off its current server (0 for local users).
    off_gain = np.zeros((a, n_user))
    ai, mi, ji = np.nonzero(st.members[slots] >= 0)
    off_gain[ai, st.members[slots][ai, mi, ji]] = remove[ai, mi, ji]
    # Targets: each UAV (gain off + add), or home (gain off, only for offloaded users).
    to_uav = off_gain[:, None, :] + add  # (A, M, U)
    to_home = np.where(assign >= 0, off_gain, -np.inf)  # (A, U)
    options = np.concatenate([to_uav, to_home[:, None, :]], axis=1)  # (A, M+1, U)
    flat = options.reshape(a, -1)
    best = np.argmax(flat, axis=1)
    target, user = np.divmod(best, n_user)
    return flat[np.arange(a), best], user, np.where(target == n_uav, -1, target)


def _swap_moves(st: _State, slots: np.ndarray):
    """Best swap per slot: (gain (A,), user u, user v) — u and v exchange places (one may be local)."""
    _, n_user, n_uav = st.p.shape
    a = len(slots)
    rep = _replace_gain(st, slots)  # (A, M, S, U)
    mem = st.members[slots]
    assign = st.assign[slots]
    # Per (slot, u, v): gain for u's server of serving v instead of u (−inf if u is local).
    g = np.full((a, n_user, n_user), -np.inf)
    ai, mi, ji = np.nonzero(mem >= 0)
    g[ai, mem[ai, mi, ji], :] = rep[ai, mi, ji, :]
    home = assign < 0
    # Local users have no server: their side of the swap costs nothing (Δ is relative to local).
    g = np.where(home[:, :, None], 0.0, g)
    total = g + g.transpose(0, 2, 1)
    same = assign[:, :, None] == assign[:, None, :]  # same server (or both local): no swap
    total = np.where(same, -np.inf, total)
    flat = total.reshape(a, -1)
    best = np.argmax(flat, axis=1)
    u, v = np.divmod(best, n_user)
    return flat[np.arange(a), best], u, v


def _apply_move(st: _State, slot: np.ndarray, user: np.ndarray, target: np.ndarray) -> None:
    """Move user to target (UAV or −1) in each given slot; groups are re-priced after."""
    for n, u, t in zip(slot, user, target):
        old = st.assign[n, u]
        if old >= 0:
            row = st.members[n, old]
            row[row == u] = -1
        if t >= 0:
            row = st.members[n, t]
            row[np.argmax(row < 0)] = u
        st.assign[n, u] = t


def _reprice(st: _State, slots: np.ndarray) -> None:
    n_uav = st.p.shape[2]
    s = np.repeat(slots, n_uav)
    m = np.tile(np.arange(n_uav), len(slots))
    st.group[slots] = st.p.group_cost(s, m, st.members[slots].reshape(len(slots) * n_uav, -1)).reshape(len(slots), n_uav)


def current_cost(problem: OffloadProblem, offload: np.ndarray) -> np.ndarray:
    """(n_slot,) Σ Δ of an offloading (tasks it cannot serve go home, as the allocation does)."""
    return _State(problem, offload).group.sum(axis=1)


def best_single_moves(problem: OffloadProblem, offload: np.ndarray) -> np.ndarray:
    """(n_slot,) the largest gain of one single-user move in each slot (≤ 0: none improves)."""
    st = _State(problem, offload)
    gain, _, _ = _single_moves(st, np.arange(problem.shape[0]))
    return gain


def local_search(problem: OffloadProblem, start: np.ndarray, max_rounds: int = 10_000) -> SearchResult:
    """Descend from ``start`` (n_slot, n_user, n_uav) by single moves and swaps until none improves."""
    st = _State(problem, start)
    n_slot = problem.shape[0]
    scale = np.maximum(np.abs(problem.local).sum(axis=1), 1e-300)  # per-slot tolerance scale
    active = np.arange(n_slot)
    moves = rounds = 0
    while len(active) and rounds < max_rounds:
        rounds += 1
        gain, user, target = _single_moves(st, active)
        good = gain > _TOL * scale[active]
        swap_slots = active[~good]
        if len(swap_slots):
            s_gain, u, v = _swap_moves(st, swap_slots)
            s_good = s_gain > _TOL * scale[swap_slots]
            s_slots, u, v = swap_slots[s_good], u[s_good], v[s_good]
            tu, tv = st.assign[s_slots, v].copy(), st.assign[s_slots, u].copy()
            # u goes to v's place and v to u's: take both out first so capacity is never exceeded.
            _apply_move(st, s_slots, u, np.full(len(u), -1))
            _apply_move(st, s_slots, v, np.full(len(v), -1))
            _apply_move(st, s_slots, u, tu)
            _apply_move(st, s_slots, v, tv)
            moves += len(s_slots)
        else:
            s_slots = swap_slots
        g_slots = active[good]
        _apply_move(st, g_slots, user[good], target[good])
        moves += len(g_slots)
        active = np.sort(np.concatenate([g_slots, s_slots]))
        if len(active):
            _reprice(st, active)
    return SearchResult(st.offload(), st.group.sum(axis=1), moves, rounds)
