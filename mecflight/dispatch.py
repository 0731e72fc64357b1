"""Edge-compute job dispatch that follows the offload plan (docs/design.md §9).

On the mission clock, at each slot every generated task is routed where the
plan says: the user's device, or UAV m's edge server with the planned CPU
share. Executors are pluggable (``submit(task, route) -> awaitable result``);
the default emulates:

* device: ``D·C / f_u``, one task at a time: a device's tasks queue;
* UAV server: upload at the rate of the *sampled* channel (Nakagami fading,
  shadowing, LoS probability) at the UAV's *flown* position at release, then
  compute ``D·C / f`` with the planned share f. A server has f_max in all;
  a task starts computing only when its share is free, so tasks that outlast
  their slot make later ones queue.

Both book through :func:`planner.queueing.admit`, the implementation the
planner evaluates ``compute.occupancy = "queued"`` plans with, so with the
average channel and perfect tracking the flight realises what such a plan
promised. A ``"per-slot"`` plan (the paper's eq. 4) did not see the queues:
its realised delay shows what it missed.

In a world file's flight (:mod:`mecflight.world`) the tasks are the world's true ones, each routed by the
plan's decision for its (slot, user) with its true size; a task the plan did not foresee (no planned task
there) runs on its device, and a lost UAV's server (``dead_from_s``) never returns a result due after its loss.

Every task ends in exactly one terminal state — ``done_local``, ``done_uav``
(deadline met) or ``missed_deadline`` — and ``rerouted`` tags tasks whose UAV
was lost: queued ones restart on their device, future ones are re-assigned by
the planner's exact slot assignment over the remaining UAVs (or go local).
"""

from __future__ import annotations

import asyncio
import enum
import hashlib
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Awaitable, Callable, Mapping, Protocol

import numpy as np

from planner.jtoratc import feasible_allocation
from planner.model import channel_gain, evaluate, objective_weights, rate_bps, uav_user_distance_m
from planner.offloading import Strategy, cpu_estimate, offload_costs, solve_offloading
from planner.instance import Instance
from planner.plan import Plan
from planner.queueing import QueueState, admit

if TYPE_CHECKING:
    from mecflight.journal import Journal, JournalState

__all__ = [
    "DaskExecutor",
    "Dispatcher",
    "EmulatedExecutor",
    "Executor",
    "JobState",
    "Ledger",
    "Task",
    "TaskResult",
    "tasks_from_plan",
]

# (uav index, mission time s) -> flown (x, y) in the area frame, or None if unknown.
PositionSource = Callable[[int, float], "np.ndarray | None"]


class JobState(enum.Enum):
    DONE_LOCAL = "done_local"
    DONE_UAV = "done_uav"
    MISSED_DEADLINE = "missed_deadline"


@dataclass(frozen=True)
class Task:
    task_id: int
    slot: int
    user: int
    bits: float
    cycles_per_bit: float
    deadline_s: float
    release_s: float
    planned_uav: int | None
    planned_cpu_hz: float
    planned_delay_s: float  # NaN for a task the plan did not foresee
    foreseen: bool = True  # the plan had a task at this (slot, user)

    @property
    def work_cycles(self) -> float:
        return self.bits * self.cycles_per_bit


@dataclass(frozen=True)
class Route:
    uav: int | None  # None: the user's device
    cpu_hz: float
    rerouted: bool = False
    not_before_s: float = 0.0  # a rerouted task restarts no earlier than the loss
    plan_version: int = 0  # the plan in effect when it was routed: 0 the flown plan, k its k-th replan
    routed_by: str = "plan"  # "plan" (its decision for the slot and user), "slot_step" (closed loop), "reroute"


@dataclass(frozen=True)
class TaskResult:
    task: Task
    uav: int | None  # the UAV whose server ran it; None: the user's device
    start_s: float  # when it was (re)started — later than release for rerouted tasks
    finish_s: float
    rate_bps: float = 0.0
    queue_wait_s: float = 0.0
    compute_energy_j: float = 0.0
    rerouted: bool = False
    proof: str = ""  # set by executors that really ran a payload

    @property
    def where(self) -> str:
        """``"local"`` or ``"uav<i>"``, as jobs.csv writes it."""
        return "local" if self.uav is None else f"uav{self.uav}"

    @property
    def delay_s(self) -> float:
        return self.finish_s - self.task.release_s

    @property
    def met_deadline(self) -> bool:
        return self.delay_s <= self.task.deadline_s * (1 + 1e-9)

    @property
    def state(self) -> JobState:
        if not self.met_deadline:
            return JobState.MISSED_DEADLINE
        return JobState.DONE_LOCAL if self.uav is None else JobState.DONE_UAV


def tasks_from_plan(plan: Plan, instance: Instance | None = None) -> list[Task]:
    """Every task (bits > 0) of ``instance`` (default: the plan's), in (slot, user) order, with its planned route.

    With another instance (a world's true tasks) a task where the plan had one takes the plan's route, CPU
    share and delay; one where it had none is unforeseen: planned on its device, planned delay NaN.
    """
    ev = evaluate(plan.scenario, plan.instance, plan.decisions)
    dt = plan.scenario.time.slot_s
    inst, d = instance if instance is not None else plan.instance, plan.decisions
    foreseen = plan.instance.task_bits > 0
    tasks = []
    for n, u in zip(*np.nonzero(inst.task_bits > 0)):
        uavs = np.nonzero(d.offload[n, u])[0] if foreseen[n, u] else ()
        m = int(uavs[0]) if len(uavs) else None
        tasks.append(Task(
            task_id=len(tasks), slot=int(n), user=int(u), bits=float(inst.task_bits[n, u]),
            cycles_per_bit=float(inst.cycles_per_bit[u]), deadline_s=float(inst.deadline_s[u]),
            release_s=float(n * dt), planned_uav=m, planned_cpu_hz=float(d.cpu_hz[n, u, m]) if m is not None else 0.0,
            planned_delay_s=float(ev.delay_s[n, u]) if foreseen[n, u] else math.nan, foreseen=bool(foreseen[n, u]),
        ))
    return tasks


class Executor(Protocol):
    """Where tasks run. ``submit`` returns when the task has finished (on the mission clock)."""

    def submit(self, task: Task, route: Route) -> Awaitable[TaskResult]: ...

    def cancel_uav(self, uav: int, now_s: float) -> list[Task]:
        """Drop the UAV's unfinished tasks; return them for rerouting."""
        ...


class DispatchClock(Protocol):
    """What the dispatcher needs of a clock: mission time and a sleep until a mission time."""

    def now(self) -> float: ...

    async def sleep_until(self, t_s: float) -> None: ...


class EmulatedExecutor:
    """Device and UAV-server emulation; results are a pure function of seed, routes and positions.

    ``dead_from_s``: UAV -> mission time its server died (a world's ``uav_loss``); a task that would finish there
    later never returns and waits for :meth:`cancel_uav` (the dispatcher's reroute once the loss is detected).
    """

    def __init__(self, plan: Plan, positions: PositionSource, clock: DispatchClock, seed: int = 0,
                 fading: bool = True, shadowing: bool = True, dead_from_s: Mapping[int, float] | None = None) -> None:
        self.scenario = plan.scenario
        self.dead_from_s = dict(dead_from_s or {})
        self.plan = plan
        self.positions = positions
        self.clock = clock
        self.fading, self.shadowing = fading, shadowing
        self._seed = seed
        self._servers: dict[int, QueueState] = {}
        self._devices: dict[int, QueueState] = {}
        self._pending: dict[int, dict[int, tuple[Task, float]]] = {}  # uav -> task_id -> (task, finish)
        self._cancelled: set[int] = set()

    def _rng(self, task: Task) -> np.random.Generator:
        # One stream per task: results do not depend on the order tasks complete in.
        return np.random.default_rng([self._seed, task.slot, task.user])

    def plan_result(self, task: Task, route: Route, now_s: float) -> TaskResult:
        """Compute where/when the task finishes, and book it on the server."""
        s = self.scenario
        if route.uav is None:
            f_user = s.users.cpu_hz
            start, finish, self._devices[task.user] = admit(self._devices.get(task.user, QueueState()), f_user, now_s,
                                                            f_user, task.work_cycles)
            return TaskResult(task, None, now_s, finish, queue_wait_s=start - now_s, rerouted=route.rerouted)
        m = route.uav
        pos = self.positions(m, now_s)
        if pos is None:
            pos = self.plan.decisions.pos_m[m, task.slot]
        pos = np.asarray(pos, dtype=float).reshape(1, 1, 2)
        dist = uav_user_distance_m(pos, self.plan.instance.user_pos_m[task.user:task.user + 1], s.uav.altitude_m)
        rng = self._rng(task) if (self.fading or self.shadowing) else None
        gain = channel_gain(dist, s.uav.altitude_m, s.channel, rng, fading=self.fading, shadowing=self.shadowing)
        rate = float(rate_bps(gain, s).reshape(()))
        uploaded = now_s + task.bits / rate
        share = min(route.cpu_hz, s.uav.cpu_max_hz)
        start, finish, self._servers[m] = admit(self._servers.get(m, QueueState()), s.uav.cpu_max_hz, uploaded, share,
                                                task.work_cycles)
        energy = s.uav.switched_capacitance * share**2 * task.work_cycles
        if finish > self.dead_from_s.get(m, math.inf):
            finish = math.inf  # the UAV went down with the result on board: only a reroute ends this task
        self._pending.setdefault(m, {})[task.task_id] = (task, finish)
        return TaskResult(task, m, now_s, finish, rate, start - uploaded, energy, route.rerouted)

    def queue_states(self) -> tuple[list[QueueState], list[QueueState]]:
        """Every server's and device's bookings now, (n_uav,) and (n_user,): what the closed loop decides on."""
        s = self.scenario
        return ([self._servers.get(m, QueueState()) for m in range(s.uav.count)],
                [self._devices.get(u, QueueState()) for u in range(s.users.count)])

    def queue_length(self, uav: int, now_s: float) -> int:
        return sum(1 for _, finish in self._pending.get(uav, {}).values() if finish > now_s)

    async def submit(self, task: Task, route: Route) -> TaskResult:
        # Scheduled, not observed, times: the ledger must not depend on event-loop latency.
        result = self.plan_result(task, route, max(task.release_s, route.not_before_s))
        if math.isinf(result.finish_s):
            await asyncio.get_running_loop().create_future()  # never set: cancel_uav cancels this job
        await self.clock.sleep_until(result.finish_s)
        if route.uav is not None:
            self._pending.get(route.uav, {}).pop(task.task_id, None)
            if task.task_id in self._cancelled:
                raise asyncio.CancelledError
        return result

    def cancel_uav(self, uav: int, now_s: float) -> list[Task]:
        lost = [task for task, finish in self._pending.pop(uav, {}).values() if finish > now_s]
        self._cancelled.update(t.task_id for t in lost)
        self._servers[uav] = QueueState()
        return lost


def _payload(task_id: int, bits: float, cycles_per_bit: float) -> str:
    """A real (scaled-down) compute job: hash a buffer sized by the task's work."""
    size = max(1, int(bits * cycles_per_bit / 1e6))  # 1 byte per Mcycle
    return hashlib.sha256(bytes(size) + task_id.to_bytes(8, "little")).hexdigest()[:16]


class DaskExecutor(EmulatedExecutor):
    """Runs each offloaded task's payload on a Dask cluster; timing follows the emulator.

    The ledger is the emulator's for the same seed (the cluster's own run time
    is not the UAV's), and each result carries the worker's proof of execution.
    """

    def __init__(self, plan: Plan, positions: PositionSource, clock: DispatchClock, client, seed: int = 0,
                 fading: bool = True, shadowing: bool = True, dead_from_s: Mapping[int, float] | None = None) -> None:
        super().__init__(plan, positions, clock, seed, fading, shadowing, dead_from_s)
        self.client = client

    async def submit(self, task: Task, route: Route) -> TaskResult:
        result = await super().submit(task, route)
        future = self.client.submit(_payload, task.task_id, task.bits, task.cycles_per_bit, pure=False)
        proof = await asyncio.wrap_future(_as_concurrent(future))
        return replace(result, proof=proof)


def _has_result(job: asyncio.Future | None) -> bool:
    return job is not None and job.done() and not job.cancelled() and job.exception() is None


def _as_concurrent(dask_future):
    import concurrent.futures

    out: concurrent.futures.Future = concurrent.futures.Future()

    def done(f):
        try:
            out.set_result(f.result())
        except BaseException as exc:  # noqa: BLE001 — handed to the awaiting task
            out.set_exception(exc)

    dask_future.add_done_callback(done)
    return out


@dataclass
class Ledger:
    """Terminal results by task id; each task appears exactly once."""

    tasks: list[Task]
    results: dict[int, TaskResult] = field(default_factory=dict)
    rerouted: set[int] = field(default_factory=set)
    routes: dict[int, Route] = field(default_factory=dict)  # the route each task last started on

    def record(self, result: TaskResult) -> None:
        if result.task.task_id in self.results:
            raise RuntimeError(f"task {result.task.task_id} finished twice")
        self.results[result.task.task_id] = result

    def summary(self) -> dict[str, int]:
        states = [r.state for r in self.results.values()]
        return {
            "total": len(self.tasks),
            "done_local": sum(s is JobState.DONE_LOCAL for s in states),
            "done_uav": sum(s is JobState.DONE_UAV for s in states),
            "missed_deadline": sum(s is JobState.MISSED_DEADLINE for s in states),
            "rerouted": len(self.rerouted),
            "lost": len(self.tasks) - len(self.results),
        }

    def realized(self, flown_energy_j: float | None = None) -> dict[str, float]:
        done = list(self.results.values())
        compute = sum(r.compute_energy_j for r in done)
        return {
            "delay_s": float(sum(r.delay_s for r in done)),
            "compute_energy_j": float(compute),
            "uav_energy_j": float(compute + (flown_energy_j or 0.0)),
            "offloaded_bits": float(sum(r.task.bits for r in done if r.uav is not None)),
            "deadline_misses": sum(not r.met_deadline for r in done),
        }

    def write_csv(self, path: str | Path) -> None:
        """The compacted ledger: one row per task in (slot, user) order, written atomically over the journal."""
        from mecflight.atomic import write_text
        from mecflight.journal import COLUMNS, csv_line, jobs_row

        lines = [csv_line(COLUMNS)]
        for task in self.tasks:
            r = self.results.get(task.task_id)
            lines.append(csv_line(jobs_row(task, r, self.routes.get(task.task_id), task.task_id in self.rerouted)))
        write_text(path, "".join(lines))


class Dispatcher:
    """Routes each slot's tasks on the mission clock; reroutes when a UAV is lost.

    ``tasks`` (default: the plan's, :func:`tasks_from_plan`) are the tasks that really arrive; a reroute still
    prices future slots with the plan's forecast, which is all the dispatcher knows of them.

    ``controller`` (``--control closed``, :class:`mecflight.control.SlotController`): at each release it routes
    the slot's tasks (``route(slot, tasks) -> {task_id: (uav, cpu_hz)}``) instead of the plan; a lost UAV's
    future tasks then need no re-assignment, the controller no longer offers them its server.
    ``plan_version`` is the version routes are stamped with (a replan raises it).
    """

    def __init__(self, plan: Plan, executor: Executor, clock: DispatchClock,
                 on_result: Callable[[TaskResult], None] | None = None, tasks: list[Task] | None = None,
                 controller=None, journal: Journal | None = None) -> None:
        self.controller = controller
        self.journal = journal
        self.resumed_at_s: float | None = None  # fly --resume: the mission time this dispatcher took over
        self.resumed: set[int] = set()  # tasks it re-ran from there (released before it, no terminal row)
        self.plan_version = 0
        self.plan = plan
        self.executor = executor
        self.clock = clock
        self.on_result = on_result
        self.ledger = Ledger(tasks_from_plan(plan) if tasks is None else list(tasks))
        self.lost_uavs: set[int] = set()
        self.lost_at_s: dict[int, float] = {}  # mission time each UAV was declared lost
        self._by_slot: dict[int, list[Task]] = {}
        for task in self.ledger.tasks:
            self._by_slot.setdefault(task.slot, []).append(task)
        self._routes: dict[int, Route] = {
            t.task_id: Route(t.planned_uav, t.planned_cpu_hz) for t in self.ledger.tasks
        }
        self._jobs: dict[int, asyncio.Task] = {}
        self.events: list[str] = []

    async def run(self) -> Ledger:
        """Release every slot at its start time; returns when every task has a terminal state."""
        dt = self.plan.scenario.time.slot_s
        try:
            for slot in range(self.plan.scenario.time.n_slots):
                await self.clock.sleep_until(slot * dt)
                todo = [t for t in self._by_slot.get(slot, []) if t.task_id not in self.ledger.results]
                if self.resumed_at_s is not None and slot * dt < self.resumed_at_s:
                    for task in todo:  # released before the resume point: see resume_from
                        self._start(task, self._routes[task.task_id])
                    continue
                due = [t for t in todo if not self._routes[t.task_id].rerouted]
                if self.controller is not None and due:
                    for task_id, (m, cpu) in self.controller.route(slot, due).items():
                        self._routes[task_id] = Route(m, cpu, plan_version=self.plan_version, routed_by="slot_step")
                for task in todo:
                    self._start(task, self._routes[task.task_id])
            while self._jobs:
                await asyncio.gather(*list(self._jobs.values()), return_exceptions=True)
        finally:
            for job in self._jobs.values():
                job.cancel()
        return self.ledger

    def resume_from(self, state: JournalState, at_s: float) -> None:
        """Take over a mission whose controller died (``fly --resume``), before :meth:`run`.

        Tasks with a terminal row in the journal keep it and are not run again. A task released before ``at_s``
        (mission time of the take-over) without one was in flight at the crash or due in the gap: its upload and
        the server's queue died with the old controller, its input is still on the user's device, so it runs again
        there from ``at_s`` (``routed_by`` ``resume``), and its delay counts from its release, gap included.
        Later tasks go as the plan (or the closed loop) routes them."""
        self.resumed_at_s = at_s
        for task_id, result in state.results.items():
            self.ledger.record(result)
        self.ledger.routes.update({i: r for i, r in state.routes.items() if i in state.results})
        self.ledger.rerouted.update(state.rerouted)
        for task in self.ledger.tasks:
            if task.task_id not in state.results and task.release_s < at_s:
                self.resumed.add(task.task_id)
                self._routes[task.task_id] = Route(None, 0.0, rerouted=task.task_id in state.rerouted,
                                                   not_before_s=at_s, plan_version=self.plan_version,
                                                   routed_by="resume")

    def _start(self, task: Task, route: Route) -> None:
        self.ledger.routes[task.task_id] = route
        if self.journal is not None:
            self.journal.routed(task, route)
        job = asyncio.ensure_future(self.executor.submit(task, route))
        self._jobs[task.task_id] = job

        def done(fut: asyncio.Future, task_id: int = task.task_id) -> None:
            if self._jobs.get(task_id) is not fut:
                return  # rerouted: the job that replaced this one owns the task's one terminal record
            del self._jobs[task_id]
            if fut.cancelled() or fut.exception() is not None:
                return  # failed: never recorded
            result = fut.result()
            self.ledger.record(result)
            if self.journal is not None:
                self.journal.finished(result, self.ledger.routes.get(task_id))
            if self.on_result is not None:
                self.on_result(result)

        job.add_done_callback(done)

    def uav_lost(self, uav: int) -> None:
        """Reroute the UAV's unfinished and future tasks (exact assignment over the others, else local)."""
        if uav in self.lost_uavs:
            return
        now = self.clock.now()
        self.lost_uavs.add(uav)
        self.lost_at_s[uav] = now
        queued = self.executor.cancel_uav(uav, now)
        booked = {t.task_id for t in queued}
        # Started this very instant (released at the loss's time) but not booked on the server yet: the same.
        queued += [t for t in self.ledger.tasks if t.task_id in self._jobs and t.task_id not in booked
                   and self._routes[t.task_id].uav == uav]
        # A job that completed this instant (its done callback not run yet) has its result: it stands.
        queued = [t for t in queued if not _has_result(self._jobs.get(t.task_id))]
        for task in queued:
            job = self._jobs.pop(task.task_id, None)
            if job is not None:
                job.cancel()
            self.ledger.rerouted.add(task.task_id)
            route = Route(None, 0.0, rerouted=True, not_before_s=now, plan_version=self.plan_version,
                          routed_by="reroute")
            self._routes[task.task_id] = route
            self._start(task, route)
        # Not yet started: a task released at this very instant may still wait for the release loop.
        future = [t for t in self.ledger.tasks if t.release_s >= now and t.task_id not in self._jobs
                  and t.task_id not in self.ledger.rerouted and self._routes[t.task_id].uav == uav]
        if self.controller is None:
            self._reassign(future, now)
        else:
            future = []  # routed at their release by the controller, which no longer offers this server
        self.events.append(f"t={now:.1f}s: uav{uav} lost; {len(queued)} queued tasks restarted locally, "
                           f"{len(future)} future tasks re-assigned")

    def _reassign(self, tasks: list[Task], now: float) -> None:
        if not tasks:
            return
        s, inst, d = self.plan.scenario, self.plan.instance, self.plan.decisions
        slots = sorted({t.slot for t in tasks})
        w = objective_weights(s, inst)
        alive = np.array([m not in self.lost_uavs for m in range(s.uav.count)])
        dist = uav_user_distance_m(d.pos_m[:, slots], inst.user_pos_m, s.uav.altitude_m)
        rate = rate_bps(channel_gain(dist, s.uav.altitude_m, s.channel), s)
        offload = np.zeros((len(slots), s.users.count, s.uav.count), dtype=bool)
        cpu = np.zeros_like(offload, dtype=float)
        for i, n in enumerate(slots):  # the plan's surviving assignments stay as they are
            for t in self._by_slot.get(n, []):
                r = self._routes[t.task_id]
                if r.uav is not None and alive[r.uav]:
                    offload[i, t.user, r.uav] = True
                    cpu[i, t.user, r.uav] = r.cpu_hz
        bits = inst.task_bits[slots]
        work = bits * inst.cycles_per_bit[None, :]
        costs = offload_costs(bits, work, inst.deadline_s, rate, cpu_estimate(offload, cpu, s.uav.cpu_max_hz),
                              s.users.cpu_hz, s.uav.switched_capacitance, w.delay_per_s, w.energy_per_j, w.bits_per_bit)
        costs.offload[:, :, ~alive] = np.inf
        choice = solve_offloading(costs, s.uav.tasks_per_slot_max, Strategy.ASSIGNMENT).offload
        # Survivors keep their UAV; a rerouted task takes its new UAV if a place is left.
        rerouted = {(t.slot, t.user) for t in tasks}
        final = offload.copy()
        for t in tasks:
            i = slots.index(t.slot)
            m = np.nonzero(choice[i, t.user])[0]
            if len(m) and final[i, :, m[0]].sum() < s.uav.tasks_per_slot_max:
                final[i, t.user, m[0]] = True
        sub = replace(inst, task_bits=bits)
        final, cpu_new = feasible_allocation(s, sub, final, rate, w)
        index = {n: i for i, n in enumerate(slots)}
        for t in self.ledger.tasks:
            if t.slot not in index or t.release_s <= now:
                continue
            i = index[t.slot]
            m = np.nonzero(final[i, t.user])[0]
            new = Route(int(m[0]), float(cpu_new[i, t.user, m[0]])) if len(m) else Route(None, 0.0)
            new = replace(new, plan_version=self.plan_version, routed_by="reroute")
            if (t.slot, t.user) in rerouted:
                self._routes[t.task_id] = replace(new, rerouted=True)
                self.ledger.rerouted.add(t.task_id)
            elif self._routes[t.task_id].uav is not None:
                # Survivors' shares change when a rerouted task joins their server (or it was dropped).
                self._routes[t.task_id] = replace(new, rerouted=self._routes[t.task_id].rerouted)
