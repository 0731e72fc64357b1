"""jobs.csv as a journal: rows as they happen, a torn last row tolerated, a dispatcher resumed from it."""

import asyncio
import csv

import pytest

from mecflight.bridge.virtual import VirtualMissionClock, virtual_loop
from mecflight.dispatch import Dispatcher, EmulatedExecutor, JobState
from mecflight.journal import COLUMNS, ROUTED, Journal, read_journal
from mecflight.planning import plan as plan_mission
from planner.errors import InputError
from planner.scenario import Scenario

TERMINAL = {s.value for s in JobState}


@pytest.fixture(scope="module")
def plan():
    s = Scenario().replace(users={"count": 6, "task_probability": 0.6}, time={"n_slots": 20, "horizon_s": 40.0},
                           solver={"outer_iterations_max": 2, "sca_iterations_max": 2})
    return plan_mission(s, "jtoratc", 3)


def _positions(plan):
    return lambda uav, t: plan.decisions.pos_m[uav, min(max(int(t // plan.scenario.time.slot_s), 0), 19)]


def _run(plan, path, stop_at_s=None, resume=None, append=False):
    """Dispatch in virtual time with a journal; ``stop_at_s``: cancel there (the controller dies)."""
    loop = virtual_loop()

    async def go():
        clock = VirtualMissionClock()
        journal = Journal(path, append=append)
        d = Dispatcher(plan, EmulatedExecutor(plan, _positions(plan), clock, seed=1), clock, journal=journal)
        if resume is not None:
            d.resume_from(resume, clock.now())
        try:
            run = asyncio.ensure_future(d.run())
            if stop_at_s is None:
                return d, await run
            await clock.sleep_until(stop_at_s)
            run.cancel()
            await asyncio.gather(run, return_exceptions=True)
            pending = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            await asyncio.gather(*pending, return_exceptions=True)  # the cancelled jobs
            return d, None
        finally:
            journal.close()

    try:
        return loop.run_until_complete(go())
    finally:
        loop.close()


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_the_journal_has_a_routed_and_a_terminal_row_per_task_as_they_happen(plan, tmp_path):
    path = tmp_path / "jobs.csv"
    d, ledger = _run(plan, path)
    rows = _rows(path)
    assert list(rows[0]) == list(COLUMNS)
    routed = [r["task_id"] for r in rows if r["state"] == ROUTED]
    done = [r["task_id"] for r in rows if r["state"] in TERMINAL]
    assert sorted(routed, key=int) == sorted(done, key=int) == [str(t.task_id) for t in ledger.tasks]
    assert len(done) == len(set(done))
    for r in rows:  # a task's route row comes before its terminal row
        if r["state"] in TERMINAL:
            assert routed.index(r["task_id"]) <= [x["task_id"] for x in rows].index(r["task_id"])
    state = read_journal(path, ledger.tasks, plan.scenario)
    assert set(state.results) == set(ledger.results) and state.torn_rows == 0
    for i, r in ledger.results.items():
        assert state.results[i].delay_s == pytest.approx(r.delay_s, abs=1e-6)
        assert state.results[i].compute_energy_j == pytest.approx(r.compute_energy_j, rel=1e-12)
    ledger.write_csv(path)  # the flight's end: the compacted ledger, still readable
    assert len(_rows(path)) == len(ledger.tasks)
    assert set(read_journal(path, ledger.tasks, plan.scenario).results) == set(ledger.results)


def test_a_killed_controller_leaves_a_journal_that_a_resumed_one_completes_without_doubles(plan, tmp_path):
    path = tmp_path / "jobs.csv"
    d0, _ = _run(plan, path, stop_at_s=17.0)
    tasks = d0.ledger.tasks
    with open(path, "a") as fh:
        fh.write("12,3,1,4e5,1.5,lo")  # the row being written when the process was killed
    before = read_journal(path, tasks, plan.scenario)
    assert before.torn_rows == 1 and 0 < len(before.results) < len(tasks)
    assert all(tasks[i].release_s + r.delay_s <= 17.0 + 1e-6 for i, r in before.results.items())
    # 9 mission s without a controller: the resumed dispatcher's clock starts at slot 0 + 26 s.
    loop_start = 26.0

    class Late(VirtualMissionClock):
        def now(self):
            return super().now() + loop_start

        async def sleep_until(self, t_s):
            await super().sleep_until(t_s - loop_start)

    loop = virtual_loop()

    async def go():
        clock = Late()
        journal = Journal(path, append=True)
        d = Dispatcher(plan, EmulatedExecutor(plan, _positions(plan), clock, seed=1), clock, journal=journal)
        d.resume_from(before, clock.now())
        try:
            return d, await d.run()
        finally:
            journal.close()

    try:
        d1, ledger = loop.run_until_complete(go())
    finally:
        loop.close()
    assert ledger.summary()["lost"] == 0 and len(ledger.results) == len(tasks)
    after = read_journal(path, tasks, plan.scenario)  # one terminal row per task across both controllers
    assert set(after.results) == {t.task_id for t in tasks}
    rows = [r for r in _rows(path) if r.get("state") in TERMINAL]
    assert len(rows) == len(tasks) == len({r["task_id"] for r in rows})
    for i in d1.resumed:  # re-run on the device from the take-over, delay counted from the release
        assert i not in before.results and tasks[i].release_s < loop_start
        assert ledger.results[i].where == "local" and ledger.results[i].finish_s > loop_start
        assert ledger.routes[i].routed_by == "resume"
    assert d1.resumed and set(before.results).isdisjoint(d1.resumed)
    for i, r in before.results.items():  # what was done before the kill is kept, not run again
        assert ledger.results[i] is r


def test_a_bad_journal_is_refused_in_one_line(plan, tmp_path):
    from mecflight.dispatch import tasks_from_plan

    tasks = tasks_from_plan(plan)
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="not a jobs.csv journal"):
        read_journal(bad, tasks, plan.scenario)
    path = tmp_path / "jobs.csv"
    _run(plan, path)
    lines = path.read_text().splitlines(keepends=True)
    done = next(line for line in lines if ",done_" in line or ",missed_deadline," in line)
    path.write_text("".join(lines) + done)  # the same task finished twice
    with pytest.raises(InputError, match="second terminal state"):
        read_journal(path, tasks, plan.scenario)
    path.write_text("".join(lines[:3]) + ",".join(["x"] * len(COLUMNS)) + "\n" + "".join(lines[3:]))
    with pytest.raises(InputError, match="line 4"):
        read_journal(path, tasks, plan.scenario)
