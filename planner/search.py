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
        n_idx, u_idx = np.nonzero(self.assign >= 0)  # row-major: users ascending within a slot
        m_idx = self.assign[n_idx, u_idx]
        order = np.lexsort((u_idx, m_idx, n_idx))
        n_idx, u_idx, m_idx = n_idx[order], u_idx[order], m_idx[order]
        key = n_idx * n_uav + m_idx
        first = np.searchsorted(key, key, side="left")
        rank = np.arange(len(key)) - first
        over = rank >= problem.capacity  # beyond capacity: back home (lowest user indices stay)
        self.assign[n_idx[over], u_idx[over]] = -1
        keep = ~over
        self.members[n_idx[keep], m_idx[keep], rank[keep]] = u_idx[keep]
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
        cap = problem.capacity
        self.rem = np.zeros((n_slot, n_uav, cap))
        self.add = np.zeros((n_slot, n_uav, n_user))
        self.rep = np.zeros((n_slot, n_uav, cap, n_user))
        self.stale = np.ones((n_slot, n_uav), dtype=bool)  # move gains not yet priced
        self.stale_rep = np.ones((n_slot, n_uav), dtype=bool)

    def offload(self) -> np.ndarray:
        n_slot, n_user, n_uav = self.p.shape
        out = np.zeros((n_slot, n_user, n_uav), dtype=bool)
        n_idx, u_idx = np.nonzero(self.assign >= 0)
        out[n_idx, u_idx, self.assign[n_idx, u_idx]] = True
        return out


def _remove_gain(st: _State, n: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(P, S): gain for UAV m[p] in slot n[p] of sending its member position j home."""
    mem = st.members[n, m]  # (P, S)
    pairs, cap = mem.shape
    trial = np.repeat(mem[:, None, :], cap, axis=1)  # (P, S, S): drop position j
    idx = np.arange(cap)
    trial[:, idx, idx] = -1
    valid = mem >= 0
    pi, ji = np.nonzero(valid)
    cost = np.full((pairs, cap), np.inf)
    if len(pi):
        cost[pi, ji] = st.p.group_cost(n[pi], m[pi], trial[pi, ji])
    return st.group[n, m][:, None] - cost


def _add_gain(st: _State, n: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(P, U): gain for UAV m[p] in slot n[p] of also serving user v (−inf where it cannot)."""
    mem = st.members[n, m]
    pairs, cap = mem.shape
    hole = mem < 0
    possible = hole.any(axis=1)[:, None] & (st.assign[n] != m[:, None]) & st.p.ok[n, :, m]
    gain = np.full((pairs, st.p.shape[1]), -np.inf)
    pi, vi = np.nonzero(possible)
    if len(pi):
        trial = mem[pi].copy()
        trial[np.arange(len(pi)), np.argmax(hole[pi], axis=1)] = vi
        gain[pi, vi] = st.group[n[pi], m[pi]] - st.p.group_cost(n[pi], m[pi], trial)
    return gain


def _replace_gain(st: _State, n: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(P, S, U): gain for UAV m[p] in slot n[p] of serving v instead of member position j."""
    mem = st.members[n, m]
    pairs, cap = mem.shape
    possible = (mem >= 0)[:, :, None] & ((st.assign[n] != m[:, None]) & st.p.ok[n, :, m])[:, None, :]
    gain = np.full((pairs, cap, st.p.shape[1]), -np.inf)
    pi, ji, vi = np.nonzero(possible)
    if len(pi):
        trial = mem[pi].copy()
        trial[np.arange(len(pi)), ji] = vi
        gain[pi, ji, vi] = st.group[n[pi], m[pi]] - st.p.group_cost(n[pi], m[pi], trial)
    return gain


def _refresh(st: _State, slots: np.ndarray, swaps: bool) -> None:
    """Re-price the move gains of the (slot, UAV) groups in ``slots`` that changed since last priced.

    A gain depends only on its own group and the moving user, so groups that did not
    change keep their gains.
    """
    stale = st.stale_rep if swaps else st.stale
    n, m = np.nonzero(stale[slots])
    n = slots[n]
    if len(n) == 0:
        return
    if swaps:
        st.rep[n, m] = _replace_gain(st, n, m)
    else:
        st.rem[n, m] = _remove_gain(st, n, m)
        st.add[n, m] = _add_gain(st, n, m)
    stale[n, m] = False


def _single_moves(st: _State, slots: np.ndarray):
    """Best single-user move per slot: (gain (A,), user (A,), target UAV or −1 (A,))."""
    _, n_user, n_uav = st.p.shape
    a = len(slots)
    _refresh(st, slots, swaps=False)
    remove = st.rem[slots]  # (A, M, S)
    add = st.add[slots]  # (A, M, U)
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
    _refresh(st, slots, swaps=True)
    rep = st.rep[slots]  # (A, M, S, U)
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
            st.stale[n, old] = st.stale_rep[n, old] = True
        if t >= 0:
            row = st.members[n, t]
            row[np.argmax(row < 0)] = u
            st.stale[n, t] = st.stale_rep[n, t] = True
        st.assign[n, u] = t


def _reprice(st: _State, slots: np.ndarray) -> None:
    """Re-price the changed groups' own costs (before their move gains)."""
    n, m = np.nonzero(st.stale[slots])
    n = slots[n]
    if len(n):
        st.group[n, m] = st.p.group_cost(n, m, st.members[n, m])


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
