"""What rides along a flight: job dispatch on the flown positions, and rerun logging.

:class:`MissionObserver` plugs into :class:`mecflight.bridge.flight.Flight`:
when the shared timeline starts it starts the :class:`Dispatcher` on a clock
whose zero is slot 0 of the plan, feeds it each UAV's latest flown position
(telemetry through the vehicle's measured frame), reroutes a UAV's tasks when
the bridge gives its link up, and logs setpoints, flown positions, tracking
error, offload links and queues to the recorder (a no-op without ``--rerun``).

With a world (:mod:`mecflight.world`) it dispatches the world's true tasks, samples the channel as the world
says, and runs the world's timed actions (``actions``: mission time → callable, e.g. silencing a vehicle) on the
same mission clock, so a virtual-time flight applies them at the same instant on every run.
"""

from __future__ import annotations

import asyncio
import re
from typing import Callable, Sequence

import numpy as np

from mecflight.bridge.flight import FlightObserver, VehicleRun
from mecflight.control import SlotController, SlotStep
from mecflight.replan import ReplanConfig, Replanner
from mecflight.dispatch import DaskExecutor, Dispatcher, EmulatedExecutor, Ledger, Task, TaskResult
from mecflight.journal import Journal, JournalState
from mecflight.world import World
from mecflight.setpoints import Setpoints
from planner.errors import InputError
from planner.plan import Plan

__all__ = ["MissionObserver", "OffsetClock", "parse_edge_executor"]


class OffsetClock:
    """A mission clock shifted so that ``now() == 0`` at ``origin_s`` of the base clock."""

    def __init__(self, base, origin_s: float) -> None:
        self.base = base
        self.origin_s = origin_s

    def now(self) -> float:
        return self.base.now() - self.origin_s

    async def sleep_until(self, t_s: float) -> None:
        await self.base.sleep_until(t_s + self.origin_s)


def parse_edge_executor(spec: str | None) -> str | None:
    """``None``/``emulated`` → None (the emulator); ``dask://HOST:PORT`` → the scheduler address."""
    if spec in (None, "", "emulated"):
        return None
    match = re.fullmatch(r"dask://([^:/]+):(\d+)", spec)
    if not match:
        raise InputError("edge_executor", spec, "expected emulated or dask://HOST:PORT")
    return f"tcp://{match.group(1)}:{match.group(2)}"


class MissionObserver(FlightObserver):
    def __init__(self, plan: Plan, clock, recorder, *, seed: int | None = None, dask_client=None,
                 say: Callable[[str], None] | None = None, world: World | None = None,
                 tasks: list[Task] | None = None,
                 actions: Sequence[tuple[float, Callable[[], None]]] = (), control: str = "open",
                 replan: ReplanConfig | None = None, blocking_replans: bool = True,
                 journal: Callable[[], Journal] | None = None, resume: JournalState | None = None) -> None:
        self.plan = plan
        self.journal_factory, self.journal, self.resume_state = journal, None, resume  # jobs.csv; fly --resume
        self.timeline_hook: Callable[[float, Setpoints, list[VehicleRun]], None] | None = None  # run.json's segment
        self.control = control
        self.replan_config = replan or ReplanConfig()
        self.blocking_replans = blocking_replans
        self.controller: SlotController | None = None
        self.replanner: Replanner | None = None
        self._replan_task: asyncio.Task | None = None
        self.link_down: dict[int, float] = {}  # UAV -> mission time its link went down (telemetry stale)
        self.base_clock = clock
        self.recorder = recorder
        self.world = world or World()
        if seed is None:
            seed = plan.instance.seed if self.world.channel.seed is None else self.world.channel.seed
        self.seed = seed
        self.tasks = tasks
        self.actions = sorted(actions, key=lambda a: a[0])
        self._action_task: asyncio.Task | None = None
        self.dask_client = dask_client
        self.say = say or (lambda line: None)
        self.dispatcher: Dispatcher | None = None
        self.executor: EmulatedExecutor | None = None
        self._task: asyncio.Task | None = None
        self._runs: list[VehicleRun] = []
        self._setpoints: Setpoints | None = None
        self._mission_origin_s = 0.0
        self._t0_s = 0.0

    # --- the flight's hooks -------------------------------------------------------------
    def on_timeline(self, t0_s: float, setpoints: Setpoints, runs: list[VehicleRun]) -> None:
        self._runs, self._setpoints, self._t0_s = runs, setpoints, t0_s
        self._mission_origin_s = t0_s + setpoints.mission_start_s
        clock = OffsetClock(self.base_clock, self._mission_origin_s)
        ch = self.world.channel
        world = {"fading": ch.fading, "shadowing": ch.shadowing,
                 "dead_from_s": {loss.uav: loss.at_s for loss in self.world.uav_loss}}
        if self.dask_client is not None:
            self.executor = DaskExecutor(self.plan, self.flown_position, clock, self.dask_client, seed=self.seed,
                                         **world)
        else:
            self.executor = EmulatedExecutor(self.plan, self.flown_position, clock, seed=self.seed, **world)
        if self.control == "closed":
            self.controller = SlotController(SlotStep.for_plan(self.plan), lambda m: self.flown_position(m, 0.0),
                                             self.planned_position, self.executor.queue_states, self.available)
        self.journal = self.journal_factory() if self.journal_factory is not None else None
        self.dispatcher = Dispatcher(self.plan, self.executor, clock, on_result=self._on_result, tasks=self.tasks,
                                     controller=self.controller, journal=self.journal)
        if self.resume_state is not None:
            self.dispatcher.resume_from(self.resume_state, clock.now())
        self._task = asyncio.ensure_future(self.dispatcher.run())
        if self.control == "closed":
            self.replanner = Replanner(
                self.plan, self.replan_config, clock, setpoints, flown_xy=lambda m: self.flown_position(m, 0.0),
                lost=lambda: self.dispatcher.lost_uavs, link_down_since=lambda: dict(self.link_down),
                backlog_s=self._backlog_s, deadlines=self._deadlines, frames=self._frames,
                on_version=self._on_version, blocking=self.blocking_replans, say=self.say,
                snapshot=lambda: self.controller.snapshot, released=self._released)
            self._replan_task = asyncio.ensure_future(self.replanner.run())
        if self.actions:
            self._action_task = asyncio.ensure_future(self._run_actions(clock))
        if self.timeline_hook is not None:
            self.timeline_hook(t0_s, setpoints, runs)

    async def _run_actions(self, clock: OffsetClock) -> None:
        for t_s, action in self.actions:
            await clock.sleep_until(t_s)
            action()

    def on_setpoint(self, run: VehicleRun, k: int, t_s: float) -> None:
        rec = self.recorder
        if not rec.enabled or self._setpoints is None:
            return
        t = t_s - self._setpoints.mission_start_s  # mission_time: slot 0 at 0
        target = self._setpoints.pos_m[run.index][k]
        rec.log_setpoint(run.index, t, target)
        flown = self._flown_xyz(run)
        if flown is not None:
            rec.log_flown(run.index, t, flown)
            rec.log_tracking_error(run.index, t, float(np.linalg.norm(flown - target)))

    def on_event(self, run: VehicleRun | None, step: str, detail: str, clock_s: float) -> None:
        t = clock_s - self._mission_origin_s if self._setpoints is not None else 0.0
        if self.recorder.enabled:
            self.recorder.log_event(t, f"{run.name if run else 'fleet'}: {step}" + (f": {detail}" if detail else ""))
        if run is not None and step == "link down":
            self.link_down.setdefault(run.index, t)
        elif run is not None and step == "link back":
            self.link_down.pop(run.index, None)
        if step == "lost" and run is not None and self.dispatcher is not None:
            self.dispatcher.uav_lost(run.index)
            self.say(self.dispatcher.events[-1])
            if self.replanner is not None:
                self.replanner.request("uav_lost")

    # --- positions and results -------------------------------------------------------------
    def _flown_xyz(self, run: VehicleRun) -> np.ndarray | None:
        local = run.telemetry.local
        if not local or run.frame is None:
            return None
        return run.frame.to_area(local[-1].ned_m)

    def flown_position(self, uav: int, t_s: float) -> np.ndarray | None:
        """The latest flown (x, y) of ``uav`` — the dispatcher asks at the task's release, live."""
        if uav >= len(self._runs):
            return None
        xyz = self._flown_xyz(self._runs[uav])
        return None if xyz is None else xyz[:2]

    def planned_position(self, uav: int, slot: int) -> np.ndarray:
        """Where the plan in effect has ``uav`` at ``slot`` (the closed loop's position when telemetry has none)."""
        d = self.replanner.current if self.replanner is not None else self.plan.decisions
        return d.pos_m[uav, min(slot, self.plan.scenario.time.n_slots - 1)]

    def available(self) -> np.ndarray:
        """(n_uav,) servers the closed loop may offload to: not lost, link not down (its position is stale)."""
        lost = self.dispatcher.lost_uavs if self.dispatcher is not None else set()
        return np.array([m not in lost and m not in self.link_down for m in range(self.plan.scenario.uav.count)])

    # --- the replanner's view of the flight ------------------------------------------------
    def _backlog_s(self, now_s: float) -> float:
        servers, _ = self.executor.queue_states()
        return max([q.busy_until_s() - now_s for q in servers] + [0.0])

    def _deadlines(self) -> np.ndarray:
        """(n_user,) deadlines as known now: each user's from its released tasks, else the forecast's."""
        known = self.plan.instance.deadline_s.copy()
        now = self.dispatcher.clock.now() if self.dispatcher is not None else 0.0
        for t in self.dispatcher.ledger.tasks if self.dispatcher is not None else ():
            if t.release_s <= now:
                known[t.user] = t.deadline_s
        return known

    def _released(self, slot: int):
        """A released slot's true tasks as (bits, cycles_per_bit, deadline_s), each (n_user,); None before."""
        if self.dispatcher is None or slot * self.plan.scenario.time.slot_s > self.dispatcher.clock.now():
            return None
        s = self.plan.scenario
        bits, cpb = np.zeros(s.users.count), np.full(s.users.count, s.users.cycles_per_bit)
        tau = self.plan.instance.deadline_s.copy()
        for t in self.dispatcher.ledger.tasks:
            if t.slot == slot:
                bits[t.user], cpb[t.user], tau[t.user] = t.bits, t.cycles_per_bit, t.deadline_s
        return bits, cpb, tau

    def _frames(self, uav: int):
        run = self._runs[uav] if uav < len(self._runs) else None
        return None if run is None or run.ned is None or run.frame is None else (run.ned, run.frame)

    def _on_version(self, record, old, new) -> None:
        if self.dispatcher is not None:
            self.dispatcher.plan_version = record.version
        rec = self.recorder
        if rec.enabled:
            rec.log_replan(record.effect_s, record.version, record.trigger, old.pos_m, new.pos_m, record.first_slot,
                           self.plan.scenario.uav.altitude_m, rho_before=record.rho_before,
                           rho_after=record.rho_after, changed=record.survivors)

    def control_record(self) -> dict | None:
        """report.json's ``control`` block (:func:`mecflight.control.control_record`)."""
        from mecflight.control import control_record

        return control_record(self.control, self.replan_config, self.controller, self.replanner)

    def _on_result(self, result: TaskResult) -> None:
        rec = self.recorder
        if not rec.enabled:
            return
        if result.uav is not None:
            m = result.uav
            rec.log_link(result.task.user, m, result.start_s)
            rec.log_link(result.task.user, None, result.start_s + result.task.bits / max(result.rate_bps, 1.0))
            if self.executor is not None:
                rec.log_queue(m, result.finish_s, self.executor.queue_length(m, result.finish_s))
        rec.log_metric("task_delay_s", result.finish_s, result.delay_s)

    async def finish(self, timeout_mission_s: float | None = None) -> Ledger | None:
        """Wait for every task to reach a terminal state (bounded); None if the mission never started."""
        if self._task is None or self.dispatcher is None:
            return None
        horizon = self.plan.scenario.time.horizon_s
        limit = timeout_mission_s if timeout_mission_s is not None else 4 * horizon + 60
        wall = limit / getattr(self.base_clock, "speedup", 1.0)
        try:
            await asyncio.wait_for(asyncio.shield(self._task), wall)
        except asyncio.TimeoutError:
            self.say(f"dispatch: tasks still running after {limit:g} mission s; they are reported as lost")
            self._task.cancel()
        finally:
            if self._action_task is not None:
                self._action_task.cancel()
            if self._replan_task is not None:
                self._replan_task.cancel()
            self._close_journal()
        return self.dispatcher.ledger

    def _close_journal(self) -> None:
        if self.journal is not None:
            self.journal.close()

    async def cancel(self) -> None:
        if self._replan_task is not None:
            self._replan_task.cancel()
        if self._action_task is not None:
            self._action_task.cancel()
        if self._task is not None and not self._task.done():
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, Exception):  # noqa: BLE001 — shutting down
                pass
        self._close_journal()
