"""The baselines' fixed rules for offloading (A) and CPU allocation (F).

Each rule is a pure function of arrays, so its defining property can be
tested on its own:

* :func:`random_offload` — per slot, users in a random order each pick
  uniformly among staying local and the UAVs that still have a free slot and
  could meet the task's deadline (ROJRATC);
* :func:`nearest_offload` — per slot, (user, UAV) pairs in increasing
  distance; a user goes to the nearest admissible UAV that still has a free
  slot (NOJRATC: "nearest UAV, capacity by distance order");
* :func:`deferred_acceptance` — many-to-one user-proposing deferred
  acceptance with quotas S_max; users rank UAVs by their offloading cost and
  only propose where it beats computing locally, UAVs rank users by the rate
  they hear them at; the result is stable (MOJRATC);
* :func:`equal_shares` — every task on a server in a slot gets f_max/|S|
  (ERJOTC).

Array conventions as in :mod:`planner.model`: (n_slot, n_user, n_uav).
The assignment rules loop over slots and users: they are sequential
algorithms on a handful of users per slot, not a vectorisable formula.
"""

from __future__ import annotations

import numpy as np

__all__ = ["admissible_pairs", "blocking_pairs", "deferred_acceptance", "equal_shares", "nearest_offload",
           "random_offload"]


def admissible_pairs(task_bits: np.ndarray, floor_hz: np.ndarray, cpu_max_hz: float) -> np.ndarray:
    """(n_slot, n_user, n_uav) bool: a task exists and the whole server could meet its deadline.

    task_bits: (n_slot, n_user); floor_hz: (n_slot, n_user, n_uav) least CPU for T_off ≤ τ (inf: none).
    """
    return (task_bits[:, :, None] > 0) & np.isfinite(floor_hz) & (floor_hz <= cpu_max_hz)


def random_offload(admissible: np.ndarray, capacity: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform choice among {local} ∪ {admissible UAVs with a free slot}, users in random order."""
    n_slot, n_user, n_uav = admissible.shape
    offload = np.zeros(admissible.shape, dtype=bool)
    for n in range(n_slot):
        load = np.zeros(n_uav, dtype=int)
        for u in rng.permutation(n_user):
            options = np.nonzero(admissible[n, u] & (load < capacity))[0]
            if options.size == 0:
                continue
            pick = int(rng.integers(options.size + 1))  # the last choice is "local"
            if pick < options.size:
                m = options[pick]
                offload[n, u, m] = True
                load[m] += 1
    return offload


def nearest_offload(distance_m: np.ndarray, admissible: np.ndarray, capacity: int) -> np.ndarray:
    """Each user to its nearest admissible UAV with a free slot, pairs taken in distance order.

    distance_m: (n_slot, n_user, n_uav). Ties go to the lower user, then UAV, index.
    """
    n_slot, n_user, n_uav = distance_m.shape
    offload = np.zeros(distance_m.shape, dtype=bool)
    for n in range(n_slot):
        d = np.where(admissible[n], distance_m[n], np.inf).reshape(-1)
        order = np.argsort(d, kind="stable")
        load = np.zeros(n_uav, dtype=int)
        taken = np.zeros(n_user, dtype=bool)
        for k in order[: int(np.isfinite(d).sum())]:
            u, m = divmod(int(k), n_uav)
            if not taken[u] and load[m] < capacity:
                offload[n, u, m] = True
                taken[u] = True
                load[m] += 1
    return offload


def deferred_acceptance(user_cost: np.ndarray, local_cost: np.ndarray, uav_preference: np.ndarray,
                        capacity: int) -> np.ndarray:
    """User-proposing deferred acceptance (Gale–Shapley, many-to-one) in every slot.

    user_cost: (n_slot, n_user, n_uav), lower is better, +inf where the pair is inadmissible;
    local_cost: (n_slot, n_user), a user only proposes to UAVs it prefers to staying local;
    uav_preference: (n_slot, n_user, n_uav), higher is better (ties: lower user index wins).
    """
    n_slot, n_user, n_uav = user_cost.shape
    offload = np.zeros(user_cost.shape, dtype=bool)
    for n in range(n_slot):
        acceptable = np.isfinite(user_cost[n]) & (user_cost[n] < local_cost[n][:, None])
        prefs = [[int(m) for m in np.argsort(user_cost[n, u], kind="stable") if acceptable[u, m]] for u in range(n_user)]
        nxt = [0] * n_user
        held: list[list[int]] = [[] for _ in range(n_uav)]
        free = list(range(n_user - 1, -1, -1))  # a stack; the result does not depend on the order
        while free:
            u = free.pop()
            if nxt[u] >= len(prefs[u]):
                continue  # rejected everywhere it would go: stays local
            m = prefs[u][nxt[u]]
            nxt[u] += 1
            held[m].append(u)
            if len(held[m]) > capacity:
                worst = min(held[m], key=lambda i: (uav_preference[n, i, m], -i))
                held[m].remove(worst)
                free.append(worst)
        for m in range(n_uav):
            offload[n, held[m], m] = True
    return offload


def blocking_pairs(offload: np.ndarray, user_cost: np.ndarray, local_cost: np.ndarray,
                   uav_preference: np.ndarray, capacity: int) -> list[tuple[int, int, int]]:
    """(slot, user, uav) pairs that would both rather be matched to each other; [] means stable."""
    n_slot, n_user, n_uav = user_cost.shape
    found = []
    for n in range(n_slot):
        for u in range(n_user):
            matched = np.nonzero(offload[n, u])[0]
            current = user_cost[n, u, matched[0]] if matched.size else local_cost[n, u]
            for m in range(n_uav):
                if offload[n, u, m] or not np.isfinite(user_cost[n, u, m]) or not user_cost[n, u, m] < current:
                    continue
                members = np.nonzero(offload[n, :, m])[0]
                rank = lambda i: (uav_preference[n, i, m], -i)  # noqa: E731
                if members.size < capacity or any(rank(u) > rank(i) for i in members):
                    found.append((n, u, m))
    return found


def equal_shares(offload: np.ndarray, cpu_max_hz: float) -> np.ndarray:
    """(n_slot, n_user, n_uav) f_max/|S| for every task a server holds in a slot, 0 elsewhere."""
    count = offload.sum(axis=1, keepdims=True)
    return np.where(offload, cpu_max_hz / np.maximum(count, 1), 0.0)
