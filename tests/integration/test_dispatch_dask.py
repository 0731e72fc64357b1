"""The Dask edge executor runs real payloads and gives the emulator's ledger."""

import asyncio

import pytest

from mecflight.planning import plan as plan_mission
from mecflight.dispatch import DaskExecutor, Dispatcher, EmulatedExecutor
from planner.scenario import Scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def _ledger(plan, make_executor):
    from tests.unit.test_dispatch import FastClock, _planned_positions  # noqa: PLC0415

    async def go():
        clock = FastClock(1000.0)
        executor = make_executor(plan, _planned_positions(plan), clock)
        return await asyncio.wait_for(Dispatcher(plan, executor, clock).run(), timeout=60)

    return asyncio.run(go())


def test_dask_executor_matches_emulator():
    distributed = pytest.importorskip("distributed")
    plan = plan_mission(Scenario().replace(users={"count": 4}, time={"n_slots": 20, "horizon_s": 40.0}), "jtoratc", 3)
    # in-process workers: no host to give, so each dashboard is pinned to loopback (the defaults bind 0.0.0.0:8787)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address="127.0.0.1:0",
                                  worker_dashboard_address="127.0.0.1:0") as cluster, distributed.Client(cluster, timeout=30) as client:
        dask_ledger = _ledger(plan, lambda p, pos, clock: DaskExecutor(p, pos, clock, client, seed=9))
    emu_ledger = _ledger(plan, lambda p, pos, clock: EmulatedExecutor(p, pos, clock, seed=9))
    assert dask_ledger.summary() == emu_ledger.summary()
    for task in emu_ledger.tasks:
        a, b = dask_ledger.results[task.task_id], emu_ledger.results[task.task_id]
        assert (a.where, a.delay_s, a.state) == (b.where, b.delay_s, b.state)
        if a.where != "local":
            assert len(a.proof) == 16  # the worker really ran the payload
