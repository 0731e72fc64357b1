"""The slow time scale of ``--control closed``: replan the remaining horizon in flight (docs/design.md §9.1).

Every ``every_slots`` slots, and at the first slot boundary after an event (a UAV lost, a link down longer
than ``link_down_s``, a tracking error above ``tracking_m``, a server backlog above ``backlog_s``), the
:class:`Replanner` builds the remaining-horizon sub-problem from the measured state and runs JTORATC on it,
warm-started from the plan in effect:

* slots ``first`` … N−1, where ``first`` is the first boundary at least one slot after the result takes effect
  (epoch + ``budget_s``) — the slot in between is the splice's transition;
* the survivors only (a lost UAV's users must be served by the others' new trajectories), each starting at its
  *measured* position carried along the plan in effect to slot ``first`` (telemetry minus setpoint at the
  epoch, plus the plan's position there) and ending at its q_F (``uav.end_pos_m``: the plan's last point);
* the forecast tasks of those slots, with every user's deadline as measured from its released tasks;
* under the queued model, the measured queues (:func:`carried_backlog`): the executor's bookings of every
  released task (a lost UAV's restarted tasks are on their devices by then), carried to slot ``first`` by the
  per-slot step on the slots in between, so the sub-problem's evaluation starts from the real backlog;
* the warm start is the whole plan in effect (Q, A, F) from ``first`` on, Q's offset to the start point
  blended out linearly over the remaining slots (which keeps the dynamics exact). JTORATC starts from it and
  keeps a step only where ρ falls, so a replan is never predicted worse than keeping the plan.

The result takes effect at epoch + ``budget_s`` on the mission clock whatever its wall time, so a flight in
virtual time is deterministic; its wall time is measured and reported. It is kept only if its predicted ρ of the
remaining horizon is below the plan in effect's on the same sub-problem, its constraints hold and every
survivor's splice (:mod:`mecflight.splice`) fits. The per-slot step (:mod:`mecflight.control`) still
decides every real task on the real queues.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from planner.constraints import check_constraints
from planner.instance import Instance
from planner.jtoratc import plan_jtoratc
from planner.model import Decisions, evaluate
from planner.plan import Plan
from planner.queued import queued_slot_step
from planner.queueing import QueueState
from planner.scenario import Scenario

__all__ = ["TRIGGERS", "Backlog", "ReplanConfig", "ReplanOutcome", "ReplanRecord", "Replanner", "carried_backlog",
           "merge", "remaining_problem", "replan_remaining", "shift_queue"]

Backlog = tuple[tuple[QueueState, ...], tuple[QueueState, ...]]  # (servers, devices), as Instance.backlog

_TRACKING_NOISE_M = 1.0  # a measured offset below this is the autopilot's tracking, not a deviation to plan for
TRIGGERS = ("periodic", "uav_lost", "link_down", "tracking", "backlog")


@dataclass(frozen=True)
class ReplanConfig:
    """When and how fast to replan. ``every_slots`` 0: only on events."""

    every_slots: int = 10
    budget_s: float = 2.0
    link_down_s: float = 4.0
    tracking_m: float = 50.0
    backlog_s: float = 30.0
    cooldown_slots: int = 2  # events closer than this to the last replan wait


@dataclass(frozen=True)
class ReplanRecord:
    """One replan as report.json's ``control.replans`` lists it."""

    version: int  # the plan version it would become
    epoch_s: float  # mission time it was started (a slot boundary)
    effect_s: float  # epoch + budget: when its result was applied
    trigger: str
    wall_s: float
    first_slot: int
    survivors: tuple[int, ...]
    rho_before: float  # predicted ρ of the remaining horizon: the plan in effect ...
    rho_after: float  # ... and the replan
    accepted: bool
    reason: str = ""
    junctions: tuple[int, ...] = ()  # per survivor, the slot its transition ends on
    speed_min_m_s: float = math.nan
    speed_max_m_s: float = math.nan
    separation_min_m: float = math.nan

    def to_json(self) -> dict[str, Any]:
        fin = lambda x: None if x is None or not math.isfinite(x) else round(float(x), 9)  # noqa: E731
        return {"version": self.version, "epoch_s": self.epoch_s, "effect_s": self.effect_s, "trigger": self.trigger,
                "wall_s": self.wall_s, "first_slot": self.first_slot, "survivors": list(self.survivors),
                "rho_before": fin(self.rho_before), "rho_after": fin(self.rho_after), "accepted": self.accepted,
                "reason": self.reason, "junctions": list(self.junctions), "speed_min_m_s": fin(self.speed_min_m_s),
                "speed_max_m_s": fin(self.speed_max_m_s), "separation_min_m": fin(self.separation_min_m)}


@dataclass(frozen=True, eq=False)
class ReplanOutcome:
    """decisions: the survivors' new (A, F, Q) on slots first … N−1 (None: no plan); before: the plan in effect
    there; sub: the sub-problem's scenario and instance; wall_s."""

    decisions: Decisions | None
    rho_before: float
    rho_after: float
    sub_scenario: Scenario
    sub_instance: Instance
    wall_s: float
    reason: str = ""


def shift_queue(q: QueueState, by_s: float) -> QueueState:
    """The same bookings on a clock ``by_s`` later in its zero (every time minus ``by_s``)."""
    return QueueState(q.last_start_s - by_s, tuple((f - by_s, share) for f, share in q.running))


def carried_backlog(plan: Plan, current: Decisions, snapshot, first: int, survivors: list[int],
                    released: Callable[[int], "tuple[np.ndarray, np.ndarray, np.ndarray] | None"]) -> Backlog:
    """The queues at slot ``first``, on its clock (slot ``first`` at 0): the survivors' servers and every device.

    snapshot: (k, servers (n_uav,), devices (n_user,)), the bookings of every task released before slot k (the
    fast step's view at k's release; None: idle at slot 0). Slots k … first−1 are walked with the planner's
    per-slot step (what the fast step will do there) on their tasks — ``released(n)``: the true (bits,
    cycles_per_bit, deadline_s), each (n_user,), of a slot already released, else None and the forecast's — at
    the plan in effect's positions, the lost servers not offered."""
    from mecflight.control import SlotStep

    s = plan.scenario
    k, servers, devices = snapshot if snapshot is not None else (0, (QueueState(),) * s.uav.count,
                                                                 (QueueState(),) * s.users.count)
    step = SlotStep.for_plan(plan)
    alive = np.zeros(s.uav.count, dtype=bool)
    alive[list(survivors)] = True
    inst = plan.instance
    for n in range(k, first):
        tasks = released(n)
        bits, cpb, tau = tasks if tasks is not None else (inst.task_bits[n], inst.cycles_per_bit, inst.deadline_s)
        booked = queued_slot_step(s, bits, cpb, tau, step.rates_bps(current.pos_m[:, n]), step.weights,
                                  n * s.time.slot_s, servers, devices, step.concurrency, alive)
        servers, devices = booked.servers, booked.devices
    t0 = first * s.time.slot_s
    return (tuple(shift_queue(servers[m], t0) for m in survivors), tuple(shift_queue(q, t0) for q in devices))


def remaining_problem(plan: Plan, current: Decisions, first: int, start_m: np.ndarray, survivors: list[int],
                      deadline_s: np.ndarray, backlog: Backlog | None = None) -> tuple[Scenario, Instance, Decisions]:
    """(scenario, instance, warm start (Q⁰ and the plan in effect's A/F)) of slots ``first`` … N−1 for ``survivors``.

    current: the plan in effect over the whole horizon (all UAVs); start_m: (n_survivor, 2) measured start
    points; deadline_s: (n_user,) the deadlines known now; backlog: the queues at ``first`` on its clock
    (:func:`carried_backlog`; None: idle)."""
    s, n_slot = plan.scenario, plan.scenario.time.n_slots
    n_rest = n_slot - first
    keep = np.asarray(survivors)
    ends = current.pos_m[keep, -1]
    sub = s.replace(time={"n_slots": n_rest, "horizon_s": n_rest * s.time.slot_s},
                    uav={"count": len(keep), "start_pos_m": [[float(x), float(y)] for x, y in start_m],
                         "end_pos_m": [[float(x), float(y)] for x, y in ends]})
    inst = replace(plan.instance, task_bits=plan.instance.task_bits[first:].copy(),
                   deadline_s=np.asarray(deadline_s, dtype=float), backlog=backlog)
    pos, vel, acc = (x[keep, first:].copy() for x in (current.pos_m, current.vel_m_s, current.acc_m_s2))
    delta = np.asarray(start_m, dtype=float) - pos[:, 0]  # (S, 2), blended out by the last slot
    fade = 1.0 - np.arange(n_rest) / max(n_rest - 1, 1)
    pos = pos + delta[:, None, :] * fade[None, :, None]
    vel = vel - delta[:, None, :] / (max(n_rest - 1, 1) * s.time.slot_s)
    offload = current.offload[first:][:, :, keep].copy()
    cpu = np.where(offload, current.cpu_hz[first:][:, :, keep], 0.0)
    return sub, inst, Decisions(pos, vel, acc, offload, cpu)


def replan_remaining(plan: Plan, current: Decisions, first: int, start_m: np.ndarray, survivors: list[int],
                     deadline_s: np.ndarray, backlog: Backlog | None = None) -> ReplanOutcome:
    """JTORATC on :func:`remaining_problem`, warm-started from the whole plan in effect; timed."""
    t0 = time.perf_counter()
    sub, inst, warm = remaining_problem(plan, current, first, start_m, survivors, deadline_s, backlog)
    before = evaluate(sub, inst, warm).metrics.objective
    result = plan_jtoratc(sub, inst, warm_start=warm)
    wall = time.perf_counter() - t0
    if not result.status.has_plan or result.decisions is None:
        return ReplanOutcome(None, before, math.nan, sub, inst, wall, f"{result.status.value}: {result.reason}")
    # The speed bounds hold up to the flight's tolerance (the band the setpoints and the splice are held to).
    tol = sub.flight.speed_tolerance_m_s
    bad = [v for v in check_constraints(sub, inst, result.decisions).violations
           if not (v.family in ("speed_min", "speed_max") and v.amount <= tol)]
    if bad:
        return ReplanOutcome(None, before, result.metrics.objective, sub, inst, wall, f"violates {bad[0]}")
    return ReplanOutcome(result.decisions, before, result.metrics.objective, sub, inst, wall)


def merge(current: Decisions, first: int, survivors: list[int], new: Decisions) -> Decisions:
    """The plan in effect with the survivors' slots ``first`` … replaced by ``new`` (a lost UAV keeps its
    old path, which no one flies, and offloads nothing from ``first`` on)."""
    pos, vel, acc = (x.copy() for x in (current.pos_m, current.vel_m_s, current.acc_m_s2))
    offload, cpu = current.offload.copy(), current.cpu_hz.copy()
    keep = np.asarray(survivors)
    pos[keep, first:], vel[keep, first:], acc[keep, first:] = new.pos_m, new.vel_m_s, new.acc_m_s2
    offload[first:], cpu[first:] = False, 0.0
    offload[first:, :, keep], cpu[first:, :, keep] = new.offload, new.cpu_hz
    return Decisions(pos, vel, acc, offload, cpu)


class Replanner:
    """Runs the replans of one flight on the mission clock (``clock.now() == 0`` at slot 0).

    ``flown_xy(m)``: the latest telemetry (x, y) or None; ``lost()``: the UAVs given up; ``link_down_since()``:
    {uav: mission time its link went down}; ``backlog_s(now)``: the longest server backlog; ``deadlines()``:
    (n_user,) the deadlines known now; ``frames``: per UAV (ned arrays, frame) or None, for the bridge's copy of
    the setpoints; ``on_version(record, old, new)``: called when a replan takes effect. ``snapshot()``: the fast
    step's last view of the queues (``SlotController.snapshot``) and ``released(n)``: a released slot's true
    tasks, for :func:`carried_backlog`. ``blocking``: compute on the loop (virtual time: the clock does not
    move while it runs) rather than in a worker thread.
    """

    def __init__(self, plan: Plan, config: ReplanConfig, clock, setpoints, *, flown_xy: Callable, lost: Callable,
                 link_down_since: Callable, backlog_s: Callable, deadlines: Callable, frames: Callable,
                 on_version: Callable | None = None, blocking: bool = True, say: Callable[[str], None] | None = None,
                 snapshot: Callable[[], Any] = lambda: None, released: Callable[[int], Any] = lambda n: None):
        self.plan, self.config, self.clock, self.sp = plan, config, clock, setpoints
        self.flown_xy, self.lost, self.link_down_since = flown_xy, lost, link_down_since
        self.backlog_s, self.deadlines, self.frames = backlog_s, deadlines, frames
        self.on_version, self.blocking, self.say = on_version, blocking, say or (lambda line: None)
        self.snapshot, self.released = snapshot, released
        self.current = plan.decisions
        self.version = 0
        self.records: list[ReplanRecord] = []
        self._events: list[str] = []
        self._link_fired: set[int] = set()

    def request(self, trigger: str) -> None:
        """An event (``uav_lost``): replan at the next slot boundary."""
        self._events.append(trigger)

    def _sample(self, mission_s: float) -> int:
        k = int(math.ceil((self.sp.mission_start_s + mission_s) * self.sp.rate_hz - 1e-9))
        return min(max(k, 0), len(self.sp.t_s) - 1)

    def _trigger(self, n: int, last: int) -> str | None:
        c, now = self.config, n * self.plan.scenario.time.slot_s
        if self._events:
            if n - last >= c.cooldown_slots or "uav_lost" in self._events:
                return self._events.pop(0) if "uav_lost" not in self._events else self._pop("uav_lost")
        down = self.link_down_since()
        for m, since in sorted(down.items()):
            if m not in self._link_fired and now - since >= c.link_down_s:
                self._link_fired.add(m)
                return "link_down"
        self._link_fired &= set(down)
        if n - last >= c.cooldown_slots:
            k = self._sample(now)
            for m in range(self.plan.scenario.uav.count):
                xy = self.flown_xy(m)
                if m in self.lost() or m in down or xy is None:
                    continue
                if float(np.linalg.norm(np.asarray(xy) - self.sp.pos_m[m, k, :2])) > c.tracking_m:
                    return "tracking"
            if self.backlog_s(now) > c.backlog_s:
                return "backlog"
        if c.every_slots > 0 and n % c.every_slots == 0:
            return "periodic"
        return None

    def _pop(self, trigger: str) -> str:
        self._events = [e for e in self._events if e != trigger]
        return trigger

    async def run(self) -> None:
        s = self.plan.scenario
        last = -10**9
        for n in range(1, s.time.n_slots - 2):
            await self.clock.sleep_until(n * s.time.slot_s)
            trigger = self._trigger(n, last)
            if trigger is not None:
                last = n
                await self.replan(n, trigger)

    async def replan(self, n: int, trigger: str) -> ReplanRecord | None:
        import asyncio

        s, c = self.plan.scenario, self.config
        dt, n_slot = s.time.slot_s, s.time.n_slots
        epoch = n * dt
        effect = epoch + c.budget_s
        first = int(math.ceil(effect / dt - 1e-9)) + 1
        lost = self.lost()
        survivors = [m for m in range(s.uav.count) if m not in lost]
        if first > n_slot - 3 or not survivors:
            return None
        k_e = self._sample(epoch)
        start = np.empty((len(survivors), 2))
        for i, m in enumerate(survivors):
            xy = self.flown_xy(m)
            offset = np.zeros(2) if xy is None or m in self.link_down_since() else np.asarray(xy) - self.sp.pos_m[m, k_e, :2]
            if np.linalg.norm(offset) <= _TRACKING_NOISE_M:
                offset = np.zeros(2)  # tracking noise: start on the plan in effect, whose Q⁰ is then feasible
            start[i] = np.clip(self.current.pos_m[m, first] + offset, 0.0, [s.area.size_x_m, s.area.size_y_m])
        backlog = None
        if s.compute.occupancy == "queued":
            backlog = carried_backlog(self.plan, self.current, self.snapshot(), first, survivors, self.released)
        args = (self.plan, self.current, first, start, survivors, self.deadlines(), backlog)
        record = dict(version=self.version + 1, epoch_s=epoch, effect_s=effect, trigger=trigger, first_slot=first,
                      survivors=tuple(survivors))
        try:
            if self.blocking:
                outcome = replan_remaining(*args)
            else:
                outcome = await asyncio.get_running_loop().run_in_executor(None, replan_remaining, *args)
        except Exception as exc:  # noqa: BLE001 — a failed replan keeps the plan in effect; the report says why
            rec = ReplanRecord(**record, wall_s=math.nan, rho_before=math.nan, rho_after=math.nan, accepted=False,
                               reason=f"{type(exc).__name__}: {exc}")
            self.records.append(rec)
            return rec
        await self.clock.sleep_until(max(effect, self.clock.now()))
        base = dict(**record, wall_s=outcome.wall_s, rho_before=outcome.rho_before, rho_after=outcome.rho_after)
        if outcome.decisions is None or not outcome.rho_after < outcome.rho_before:
            reason = outcome.reason or "no lower predicted ρ than the plan in effect"
            rec = ReplanRecord(**base, accepted=False, reason=reason)
            self.records.append(rec)
            return rec
        rec = self._splice(outcome.decisions, base, survivors, self._sample(self.clock.now()) + 1)
        self.records.append(rec)
        if rec.accepted:
            old = self.current
            self.current = merge(self.current, first, survivors, outcome.decisions)
            self.version += 1
            if self.on_version is not None:
                self.on_version(rec, old, self.current)
        self.say(f"t={epoch:.1f}s: replan ({trigger}) {'accepted' if rec.accepted else 'rejected: ' + rec.reason}; "
                 f"predicted rho {outcome.rho_before:.4f} -> {outcome.rho_after:.4f}, wall {outcome.wall_s:.2f} s")
        return rec

    def _splice(self, new: Decisions, base: dict, survivors: list[int], k_from: int) -> ReplanRecord:
        from mecflight.splice import SpliceFailed, apply_splice, splice_uav

        s = self.plan.scenario
        try:
            splices = [splice_uav(self.sp, s, m, k_from, base["first_slot"], new.pos_m[i], new.vel_m_s[i],
                                  new.acc_m_s2[i]) for i, m in enumerate(survivors)]
        except SpliceFailed as exc:
            return ReplanRecord(**base, accepted=False, reason=str(exc))
        sep = math.inf
        for i in range(len(splices)):
            for j in range(i + 1, len(splices)):
                gap = np.linalg.norm(splices[i].pos_m[:, :2] - splices[j].pos_m[:, :2], axis=1)
                sep = min(sep, float(gap.min()))
        extra = dict(junctions=tuple(x.junction for x in splices), separation_min_m=sep,
                     speed_min_m_s=min(x.speed_min_m_s for x in splices),
                     speed_max_m_s=max(x.speed_max_m_s for x in splices))
        if sep < s.uav.separation_min_m:
            return ReplanRecord(**base, **extra, accepted=False, reason=f"the splice comes {sep:.1f} m close")
        for x in splices:
            ned, frame = self.frames(x.uav) or (None, None)
            apply_splice(self.sp, x, ned, frame)
        return ReplanRecord(**base, **extra, accepted=True)
