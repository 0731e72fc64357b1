"""Dispatch ledger: conservation, plan fidelity, queueing, UAV loss, Dask parity."""

import asyncio
import csv

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mecflight.planning import plan as plan_mission
from mecflight.dispatch import Dispatcher, EmulatedExecutor, JobState
from planner.scenario import Scenario
from tests.unit.test_bridge import run_virtual


class FastClock:
    """Mission time at a large speed-up of the running loop's time: a 100 s mission in a fraction of a second, of
    wall time on asyncio's loop, of virtual time on :func:`~mecflight.bridge.virtual.virtual_loop`'s (where a
    loaded machine cannot delay one timer past another: the unit tests' verdicts do not depend on the load)."""

    def __init__(self, speedup: float = 2000.0) -> None:
        self.speedup = speedup
        self._loop = asyncio.get_running_loop()
        self._t0 = self._loop.time()

    def now(self) -> float:
        return (self._loop.time() - self._t0) * self.speedup

    async def sleep_until(self, t_s: float) -> None:
        delay = (t_s - self.now()) / self.speedup
        if delay > 0:
            await asyncio.sleep(delay)


def _planned_positions(plan):
    dt = plan.scenario.time.slot_s

    def at(uav, t):
        n = min(int(round(t / dt)), plan.scenario.time.n_slots - 1)
        return plan.decisions.pos_m[uav, n]

    return at


def _dispatch(plan, *, fading=True, seed=0, lose=None, speedup=2000.0):
    async def go():
        clock = FastClock(speedup)
        executor = EmulatedExecutor(plan, _planned_positions(plan), clock, seed=seed, fading=fading, shadowing=fading)
        dispatcher = Dispatcher(plan, executor, clock)
        if lose is not None:
            uav, at_s = lose

            async def kill():
                await clock.sleep_until(at_s)
                dispatcher.uav_lost(uav)

            killer = asyncio.ensure_future(kill())
        ledger = await asyncio.wait_for(dispatcher.run(), timeout=60)
        if lose is not None:
            await killer
        return dispatcher, ledger

    return run_virtual(go())


@pytest.fixture(scope="module")
def small_plan():
    s = Scenario().replace(users={"count": 5}, time={"n_slots": 20, "horizon_s": 40.0})
    return plan_mission(s, "jtoratc", 1)


def test_every_task_once_and_summary_adds_up(small_plan):
    _, ledger = _dispatch(small_plan)
    summary = ledger.summary()
    assert summary["lost"] == 0
    assert summary["total"] == int((small_plan.instance.task_bits > 0).sum())
    assert summary["done_local"] + summary["done_uav"] + summary["missed_deadline"] == summary["total"]


@pytest.mark.parametrize("n_uav", [2, 3])
def test_a_queued_plan_is_realised_as_planned(n_uav):
    """Average channel, planned positions: every task finishes exactly when the queued plan said."""
    s = Scenario().replace(users={"count": 5}, time={"n_slots": 20, "horizon_s": 40.0}, uav={"count": n_uav},
                           compute={"occupancy": "queued"})
    plan = plan_mission(s, "jtoratc", 1)
    _, ledger = _dispatch(plan, fading=False)
    assert any(r.queue_wait_s > 0 for r in ledger.results.values())  # the plan's queues are real ones
    for task in ledger.tasks:
        assert ledger.results[task.task_id].delay_s == pytest.approx(task.planned_delay_s, rel=1e-9)
    realized = ledger.realized(flown_energy_j=plan.metrics.flight_energy_j)  # perfect tracking flies the plan
    for key in ("delay_s", "compute_energy_j", "uav_energy_j", "offloaded_bits"):
        assert realized[key] == pytest.approx(getattr(plan.metrics, key), rel=1e-9), key
    assert realized["deadline_misses"] == plan.metrics.deadline_misses


def test_a_device_runs_one_task_at_a_time(small_plan):
    _, ledger = _dispatch(small_plan, fading=False)
    f_user = small_plan.scenario.users.cpu_hz
    for user in range(small_plan.scenario.users.count):
        runs = sorted((r.finish_s - r.task.work_cycles / f_user, r.finish_s) for r in ledger.results.values()
                      if r.where == "local" and r.task.user == user)
        for (_, end), (start, _) in zip(runs, runs[1:]):
            assert start >= end - 1e-9


def test_a_per_slot_plan_does_not_see_the_queues():
    # The paper's eq. (4): ~5 s of compute per task on 2 s slots, planned as if every slot had fresh CPUs.
    s = Scenario().replace(users={"count": 5}, time={"n_slots": 20, "horizon_s": 40.0},
                           compute={"occupancy": "per-slot"})
    _, ledger = _dispatch(plan_mission(s, "jtoratc", 1), fading=False)
    waits = [r.queue_wait_s for r in ledger.results.values() if r.where != "local"]
    assert max(waits) > 0
    assert sum(r.delay_s for r in ledger.results.values()) > sum(t.planned_delay_s for t in ledger.tasks)


def test_same_seed_same_ledger_different_seed_differs(small_plan):
    _, a = _dispatch(small_plan, seed=4)
    _, b = _dispatch(small_plan, seed=4)
    _, c = _dispatch(small_plan, seed=5)
    delays = lambda led: [led.results[t.task_id].delay_s for t in led.tasks]  # noqa: E731
    assert delays(a) == delays(b)
    assert delays(a) != delays(c)


def test_uav_lost_mid_mission_reroutes_everything(small_plan, tmp_path):
    dispatcher, ledger = _dispatch(small_plan, lose=(0, 15.0), speedup=500.0)
    summary = ledger.summary()
    assert summary["lost"] == 0 and summary["rerouted"] > 0
    # The loss lands when the event loop gets to it: judge from then.
    late = [r for r in ledger.results.values() if r.task.release_s > dispatcher.lost_at_s[0]]
    assert late and all(r.where != "uav0" for r in late)
    assert all(ledger.results[i].rerouted for i in ledger.rerouted)
    assert "uav0 lost" in dispatcher.events[0]
    ledger.write_csv(tmp_path / "jobs.csv")
    rows = list(csv.DictReader(open(tmp_path / "jobs.csv")))
    assert len(rows) == summary["total"] and {r["state"] for r in rows} <= {s.value for s in JobState}


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 1000), n_user=st.integers(1, 6), lose=st.booleans())
def test_conservation_on_random_plans(seed, n_user, lose):
    s = Scenario().replace(users={"count": n_user, "task_probability": 0.6}, time={"n_slots": 20, "horizon_s": 40.0},
                           solver={"outer_iterations_max": 2, "sca_iterations_max": 2})
    plan = plan_mission(s, "jtoratc", seed)
    _, ledger = _dispatch(plan, seed=seed, lose=(1, 11.0) if lose else None, speedup=1000.0)
    summary = ledger.summary()
    assert summary["lost"] == 0
    assert sorted(ledger.results) == [t.task_id for t in ledger.tasks]


class _LoseOnFinish:
    """Declares ``uav`` lost in the very loop turn its first job completes, before the job's done callback runs."""

    def __init__(self, inner, uav: int) -> None:
        self.inner, self.uav, self.dispatcher, self.fired_for = inner, uav, None, None

    async def submit(self, task, route):
        result = await self.inner.submit(task, route)
        if route.uav == self.uav and self.fired_for is None:
            self.fired_for = task.task_id
            asyncio.get_running_loop().call_soon(self.dispatcher.uav_lost, self.uav)  # queued ahead of the callback
        return result

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_a_job_that_finished_as_its_uav_was_lost_is_recorded_once(small_plan):
    errors = []

    async def go():
        asyncio.get_running_loop().set_exception_handler(lambda loop, ctx: errors.append(ctx.get("exception")))
        clock = FastClock(500.0)
        executor = _LoseOnFinish(EmulatedExecutor(small_plan, _planned_positions(small_plan), clock, seed=0), uav=0)
        dispatcher = Dispatcher(small_plan, executor, clock)
        executor.dispatcher = dispatcher
        ledger = await asyncio.wait_for(dispatcher.run(), timeout=60)
        return executor, ledger

    executor, ledger = run_virtual(go())
    assert executor.fired_for is not None and errors == []
    assert sorted(ledger.results) == [t.task_id for t in ledger.tasks]  # every task once, none lost
    finished = ledger.results[executor.fired_for]
    assert finished.where == "uav0" and executor.fired_for not in ledger.rerouted  # its result stands
