"""Offloading and CPU shares that see the backlog: JTORATC's A/F step under the queued model.

Under ``compute.occupancy = "queued"`` a slot's decisions cannot be judged on
their own: tasks from earlier slots still hold the servers and the devices.
This step goes forward in time in the order the queues book tasks (slot, then
user) and puts each task where its weighted cost is least given everything
booked before it — its own device, or a UAV server with room in that slot
(``uav.tasks_per_slot_max``) whose own service time meets the deadline:

    cost = w_T · (finish − release) + w_E · κ f² D C − w_K · D + w_X·[late]   (offloaded)
    cost = w_T · (finish − release) + w_X·[late]                               (local)

where ``late`` is finish − release > τ and w_X the miss weight (``objective.weight_miss``).

with ``finish`` from :func:`planner.queueing.admit`, the discipline the
evaluation and the dispatcher use, so the step's delays are the plan's. A
server task gets the share that minimises its own delay and energy terms,
clipped to [its deadline floor, f_max] (:func:`queued_share_hz`): at the
default weights that is the whole f_max — with FIFO service, one task at full
speed after another finishes each no later than sharing would — and an
energy-heavy weighting slows tasks down to save compute energy.

That share prices a task's own service time only. On a busy server a task
mostly waits, and the wait is set by the server's throughput, f_max, however
it is split: k tasks at f_max/k each finish the backlog as early as one after
another at f_max, for 1/k² of the compute energy per cycle, and pay in the
order within a group. ``concurrency`` = k caps the share at f_max/k, and the
planner's loop tries k = 1 … S_max and keeps the lowest ρ (docs/design.md
§5.1): at the default weights k = 1 wins, and at energy-heavy ones a higher k,
which is how a ρ-optimal plan reaches the energies of equal shares. This is
earliest-finish list scheduling: greedy, not an optimum over the horizon, but
it keeps every processor busy, which is what bounds the queues of an
overloaded mission. The outer loop keeps it only where it lowers ρ.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from planner.allocation import deadline_floor_hz
from planner.instance import Instance
from planner.model import ListQueue, Weights
from planner.queueing import CAPACITY_RTOL, QueueState, admit
from planner.scenario import Scenario

__all__ = ["QueuedSlot", "queued_offloading", "queued_offloading_levels", "queued_share_hz",
           "queued_shares_hz", "queued_slot_step"]


def queued_offloading(scenario: Scenario, instance: Instance, rate_bps: np.ndarray,
                      w: Weights, concurrency: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(offload, cpu_hz)``, both (n_slot, n_user, n_uav), chosen task by task against the backlog.

    rate_bps: (n_slot, n_user, n_uav) at the current trajectory. ``concurrency`` k caps each server
    task's share at f_max/k (:func:`queued_shares_hz`), so k tasks can run on a server at once.
    """
    return queued_offloading_levels(scenario, instance, rate_bps, w, (concurrency,))[0]


def queued_offloading_levels(scenario: Scenario, instance: Instance, rate_bps: np.ndarray, w: Weights,
                             concurrencies: Sequence[int]) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`queued_offloading` at each of these concurrencies, all in one walk over the tasks.

    The levels do not interact; walking them side by side prices one task at every level and server
    in one set of array operations (K, n_uav), the same floats as one walk per level.
    """
    n_slot, n_user, n_uav = rate_bps.shape
    n_level = len(concurrencies)
    bits = instance.task_bits
    work = bits * instance.cycles_per_bit[None, :]
    dt = scenario.time.slot_s
    f_user, f_max = scenario.users.cpu_hz, scenario.uav.cpu_max_hz
    kappa, cap = scenario.uav.switched_capacitance, scenario.uav.tasks_per_slot_max
    with np.errstate(divide="ignore"):
        trans_s = bits[:, :, None] / rate_bps
    own_ok = trans_s + work[:, :, None] / f_max <= instance.deadline_s[None, :, None]
    floor = deadline_floor_hz(instance, rate_bps)
    # Per task, every level's servers side by side: (N, U, K, M), so one task's block is contiguous.
    share = np.stack([queued_shares_hz(scenario, w, floor, k) for k in concurrencies], axis=2)
    energy_cost = w.energy_per_j * kappa * share**2 * work[:, :, None, None]
    bits_gain = w.bits_per_bit * bits
    tau = instance.deadline_s * (1 + 1e-9)  # evaluate's tolerance for a miss
    offload = np.zeros((n_slot, n_user, n_level, n_uav), dtype=bool)
    base = [min(queued_share_hz(scenario, w), f_max / k) for k in concurrencies]
    backlog_servers, backlog_devices = (None, None) if instance.backlog is None else instance.backlog
    servers = [_ServerQueues(n_uav, f_max, b, backlog_servers) for b in base]
    # A device runs one task at a time at its whole f_u: its measured backlog is only when it is next free.
    busy0 = [-np.inf] * n_user if backlog_devices is None else \
        [max((f for f, _ in q.running), default=-np.inf) for q in backlog_devices]
    room = np.stack([q.room for q in servers])  # (K, M): each level's R(base share), kept current below
    last_start = np.stack([q.last_start for q in servers])
    # What does not depend on the bookings, for every task and server at once (admit's own float operations).
    ready_s = (np.arange(n_slot) * dt)[:, None, None] + trans_s  # release + upload
    with np.errstate(divide="ignore"):
        service_s = work[:, :, None, None] / share  # share ≤ f_max: admit's clip changes nothing
    raised = share != np.asarray(base)[:, None]  # a deadline floor above the base share
    raised_any = raised.any(axis=(2, 3))
    local_s = work / f_user
    # A device runs one task at a time at its whole f_u, so admit books it serially: a task starts at the
    # later of its release and the device's last finish (the same floats, without admit's state tuples).
    if n_level * n_uav <= _SCALAR_UP_TO:
        _walk_scalar(bits > 0, work, local_s, own_ok, ready_s, share, service_s, raised, energy_cost, bits_gain, tau,
                     w, dt, cap, servers, offload, busy0)
        cpu_hz = np.where(offload, share, 0.0)
        return [(np.ascontiguousarray(offload[:, :, k]), np.ascontiguousarray(cpu_hz[:, :, k])) for k in range(n_level)]
    device_busy = np.repeat(np.asarray(busy0, dtype=float)[:, None], n_level, axis=1)
    levels = np.arange(n_level)
    # Each choice depends on every booking before it, so this walks the tasks in booking order; the
    # servers are priced all at once, with the same floats as admit.
    with np.errstate(invalid="ignore"):  # inf − inf where an upload never ends: never chosen
        for n in range(n_slot):
            release = n * dt
            used = np.zeros((n_level, n_uav), dtype=int)
            not_full = np.ones((n_level, n_uav), dtype=bool)
            for u in np.nonzero(bits[n] > 0)[0].tolist():
                finish = np.maximum(device_busy[u], release) + local_s[n, u]  # (K,)
                delay = finish - release
                best_cost = w.delay_per_s * delay
                if w.miss_per_task:
                    best_cost = best_cost + np.where(delay > tau[u], w.miss_per_task, 0.0)
                open_ = own_ok[n, u] & not_full  # (K, M)
                if not open_.any():
                    device_busy[u] = finish
                    continue
                r = room
                if raised_any[n, u]:
                    r = room.copy()
                    for k, m in zip(*np.nonzero(raised[n, u] & open_)):
                        r[k, m] = servers[k].room_s(int(m), float(share[n, u, k, m]))
                delay = np.maximum(np.maximum(ready_s[n, u], last_start), r) + service_s[n, u] - release
                cost = w.delay_per_s * delay
                if w.miss_per_task:
                    cost = cost + np.where(delay > tau[u], w.miss_per_task, 0.0)
                cost = np.where(open_, cost + energy_cost[n, u] - bits_gain[n, u], np.inf)
                pick = cost.argmin(axis=1)  # the first of equal costs, as a loop over servers takes it
                win = cost[levels, pick] < best_cost
                if not win.all():
                    device_busy[u] = np.where(win, device_busy[u], finish)
                for k in np.nonzero(win)[0].tolist():
                    m = int(pick[k])
                    last_start[k, m], room[k, m] = servers[k].book(m, ready_s[n, u, m], share[n, u, k, m], work[n, u])
                    used[k, m] += 1
                    if used[k, m] >= cap:
                        not_full[k, m] = False
                    offload[n, u, k, m] = True
    cpu_hz = np.where(offload, share, 0.0)
    return [(np.ascontiguousarray(offload[:, :, k]), np.ascontiguousarray(cpu_hz[:, :, k])) for k in range(n_level)]


_SCALAR_UP_TO = 12  # levels × servers priced one float at a time: numpy's per-call cost is more


def _walk_scalar(has_task, work, local_s, own_ok, ready_s, share, service_s, raised, energy_cost, bits_gain, tau,
                 w, dt, cap, servers, offload, busy0) -> None:
    """The walk of :func:`queued_offloading_levels` on Python floats, for few levels × servers: the same
    operations in the same order (the first of equal costs wins), writing ``offload`` (N, U, K, M).

    ``max(a, b)`` is spelt ``b if b > a else a``, which is what it returns, without the call. A level on
    which no two shares fit side by side (the default f_max each) is serial, as in
    :func:`planner.model.queued_finish_s`: its start is max(ready, last start, last finish) and its room
    the last finish, whatever the share, so it books on floats without its queues (idle ones only:
    a backlog goes through them)."""
    n_slot, n_user, n_level, n_uav = share.shape
    work, local, ok, ready, serv = work.tolist(), local_s.tolist(), own_ok.tolist(), ready_s.tolist(), service_s.tolist()
    shares, high, energy = share.tolist(), raised.tolist(), energy_cost.tolist()
    gain, tau = bits_gain.tolist(), tau.tolist()
    device_busy = [[b] * n_level for b in busy0]
    room = [q.room.tolist() for q in servers]
    last_start = [q.last_start.tolist() for q in servers]
    idle = all(not q.jobs for level in servers for q in level.queues)
    serial = [idle and bool(np.all(share[:, :, k, :] + share[:, :, k, :] > servers[k].limit_hz)) for k in range(n_level)]
    w_delay, w_miss = w.delay_per_s, w.miss_per_task
    inf = float("inf")
    levels, uavs = range(n_level), range(n_uav)
    for n in range(n_slot):
        release = n * dt
        used = [[0] * n_uav for _ in levels]
        ok_n, ready_n, local_n, serv_n, shares_n, high_n, energy_n, gain_n = \
            ok[n], ready[n], local[n], serv[n], shares[n], high[n], energy[n], gain[n]
        for u in np.nonzero(has_task[n])[0].tolist():
            ok_u, ready_u, tau_u, local_u, gain_u, busy_u = ok_n[u], ready_n[u], tau[u], local_n[u], gain_n[u], device_busy[u]
            for k in levels:
                busy = busy_u[k]
                finish = (release if release > busy else busy) + local_u
                delay = finish - release
                best = w_delay * delay
                if w_miss:
                    best = best + (w_miss if delay > tau_u else 0.0)
                pick, pick_cost = -1, inf
                used_k, room_k, start_k = used[k], room[k], last_start[k]
                serv_k, energy_k, high_k = serv_n[u][k], energy_n[u][k], high_n[u][k]
                for m in uavs:
                    if not ok_u[m] or used_k[m] >= cap:
                        continue
                    r = servers[k].room_s(m, shares_n[u][k][m]) if high_k[m] and not serial[k] else room_k[m]
                    t = ready_u[m]
                    if start_k[m] > t:
                        t = start_k[m]
                    d = (r if r > t else t) + serv_k[m] - release
                    cost = w_delay * d
                    if w_miss:
                        cost = cost + (w_miss if d > tau_u else 0.0)
                    cost = cost + energy_k[m] - gain_u
                    if cost < pick_cost:
                        pick, pick_cost = m, cost
                if pick >= 0 and pick_cost < best:
                    if serial[k]:
                        t = ready_u[pick]
                        if start_k[pick] > t:
                            t = start_k[pick]
                        if room_k[pick] > t:
                            t = room_k[pick]
                        start_k[pick], room_k[pick] = t, t + serv_k[pick]
                    else:
                        start_k[pick], room_k[pick] = servers[k].book(pick, ready_u[pick], shares_n[u][k][pick],
                                                                      work[n][u])
                    used_k[pick] += 1
                    offload[n, u, k, pick] = True
                else:
                    busy_u[k] = finish


class _ServerQueues:
    """One level's servers, each a :class:`planner.model.ListQueue`, priced float for float as
    :func:`planner.queueing.admit`.

    admit starts at t0 = max(ready, last start) and, while the still-running jobs' shares (summed in
    finish order) leave no room, waits for the next finish. The running jobs are sorted by finish, and
    their suffix sums (admit's own sums, left to right) fall along the list, so "room" holds from some
    finish-value group p₀ on, whatever t0 is: the start is max(t0, R(s)) with R(s) the finish before
    p₀ (−inf if the first group has room), :meth:`planner.model.ListQueue.room_s`. R depends on the
    server's state and the task's share s only, so ``room`` keeps it at the step's base share (the share
    of every task whose deadline floor is below it) and is recomputed for a server only when it books; a
    raised share is priced on its own.
    """

    def __init__(self, n_uav: int, capacity_hz: float, base_share_hz: float,
                 states: Sequence[QueueState] | None = None) -> None:
        self.base_hz = min(base_share_hz, capacity_hz)
        self.limit_hz = capacity_hz * (1.0 + CAPACITY_RTOL)
        # a replan's measured queues, else idle ones
        self.queues = [ListQueue(capacity_hz, None if states is None else states[m]) for m in range(n_uav)]
        self.last_start = np.array([q.last_start_s for q in self.queues], dtype=float)
        self.room = np.array([q.room_s(self.base_hz) for q in self.queues])  # R(base share) per server

    def room_s(self, m: int, share_hz: float) -> float:
        """R(share) of server m (share ≤ capacity)."""
        return self.queues[m].room_s(share_hz)

    def book(self, m: int, ready_s: float, share_hz: float, work_cycles: float) -> tuple[float, float]:
        """Book one task on server m; its new (last start, R(base share))."""
        queue = self.queues[m]
        queue.admit(ready_s, share_hz, work_cycles)
        return queue.last_start_s, queue.room_s(self.base_hz)


@dataclass(frozen=True, eq=False)
class QueuedSlot:
    """One slot's backlog-aware decisions: offload, cpu_hz (n_user, n_uav); the queues after its bookings."""

    offload: np.ndarray
    cpu_hz: np.ndarray
    servers: tuple[QueueState, ...]
    devices: tuple[QueueState, ...]


def queued_slot_step(scenario: Scenario, task_bits: np.ndarray, cycles_per_bit: np.ndarray, deadline_s: np.ndarray,
                     rate_bps: np.ndarray, w: Weights, release_s: float, servers: Sequence[QueueState],
                     devices: Sequence[QueueState], concurrency: int = 1,
                     available: np.ndarray | None = None) -> QueuedSlot:
    """One slot of :func:`queued_offloading` from given queues (the flight's, mid-mission) instead of empty ones.

    task_bits, cycles_per_bit, deadline_s: (n_user,), bits 0 where a user has no task; rate_bps: (n_user, n_uav);
    servers (n_uav,) and devices (n_user,): each processor's bookings before this slot; available: (n_uav,) bool,
    False for a server that may not take tasks (a lost UAV). Walking the slots of a horizon with this step from
    empty queues, each slot's queues fed to the next, gives :func:`queued_offloading`'s decisions exactly.
    """
    bits = np.asarray(task_bits, dtype=float)
    n_user, n_uav = rate_bps.shape
    one = Instance(0, np.zeros((n_user, 2)), bits[None, :], np.asarray(cycles_per_bit, dtype=float),
                   np.asarray(deadline_s, dtype=float))
    work = bits * one.cycles_per_bit
    f_user, f_max = scenario.users.cpu_hz, scenario.uav.cpu_max_hz
    kappa, cap = scenario.uav.switched_capacitance, scenario.uav.tasks_per_slot_max
    with np.errstate(divide="ignore"):
        trans_s = bits[:, None] / rate_bps
    own_ok = trans_s + work[:, None] / f_max <= one.deadline_s[:, None]
    if available is not None:
        own_ok = own_ok & np.asarray(available, dtype=bool)[None, :]
    share = queued_shares_hz(scenario, w, deadline_floor_hz(one, rate_bps[None]), concurrency)[0]  # (U, M)
    energy_cost = w.energy_per_j * kappa * share**2 * work[:, None]
    bits_gain = w.bits_per_bit * bits
    tau = one.deadline_s * (1 + 1e-9)
    offload = np.zeros((n_user, n_uav), dtype=bool)
    cpu_hz = np.zeros((n_user, n_uav))
    servers, devices = list(servers), list(devices)
    used = np.zeros(n_uav, dtype=int)
    # The same walk as queued_offloading's inner loop, so both book alike.
    for u in np.nonzero(bits > 0)[0]:
        _, finish, device_after = admit(devices[u], f_user, release_s, f_user, work[u])
        best_cost, best_m, best_state = _timed_cost(w, finish - release_s, tau[u]), -1, device_after
        for m in range(n_uav):
            if used[m] >= cap or not own_ok[u, m]:
                continue
            _, finish, server_after = admit(servers[m], f_max, release_s + trans_s[u, m], share[u, m], work[u])
            cost = _timed_cost(w, finish - release_s, tau[u]) + energy_cost[u, m] - bits_gain[u]
            if cost < best_cost:
                best_cost, best_m, best_state = cost, m, server_after
        if best_m < 0:
            devices[u] = best_state
        else:
            servers[best_m] = best_state
            used[best_m] += 1
            offload[u, best_m] = True
            cpu_hz[u, best_m] = share[u, best_m]
    return QueuedSlot(offload, cpu_hz, tuple(servers), tuple(devices))


def queued_shares_hz(scenario: Scenario, w: Weights, floor_hz: np.ndarray, concurrency: int = 1) -> np.ndarray:
    """Each server task's share under the queued model: :func:`queued_share_hz`, at most f_max/concurrency,
    raised to its deadline floor, at most f_max. floor_hz: (n_slot, n_user, n_uav), e.g.
    :func:`planner.allocation.deadline_floor_hz`."""
    f_max = scenario.uav.cpu_max_hz
    return np.clip(np.maximum(min(queued_share_hz(scenario, w), f_max / concurrency), floor_hz), None, f_max)


def queued_share_hz(scenario: Scenario, w: Weights) -> float:
    """The share a server task runs at under the queued model, before its deadline floor.

    A task's own terms, w_T·W/f + w_E·κ·f²·W, are least at f* = (w_T / (2·w_E·κ))^(1/3)
    (E29 with λ = 0); above f_max, or without an energy price, the whole f_max. At the
    default weights f* ≈ 2 GHz > f_max, so tasks run at full speed one after another;
    an energy-heavy weighting (a Pareto scan) slows them down to save compute energy.
    """
    f_max = scenario.uav.cpu_max_hz
    price = 2.0 * w.energy_per_j * scenario.uav.switched_capacitance
    if price <= 0.0 or w.delay_per_s <= 0.0:
        return f_max if price <= 0.0 else 0.0
    return min(f_max, (w.delay_per_s / price) ** (1.0 / 3.0))


def _timed_cost(w: Weights, delay_s: float, deadline_s: float) -> float:
    """w_T·delay plus the miss weight when the delay passes the deadline."""
    return w.delay_per_s * delay_s + (w.miss_per_task if delay_s > deadline_s else 0.0)
