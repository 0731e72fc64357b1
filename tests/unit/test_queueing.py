"""The queued compute model: the FIFO-with-planned-shares discipline and the evaluation built on it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mecflight.planning import plan as plan_mission
from planner.instance import generate_instance
from planner.model import evaluate, load_factor, objective_weights
from planner.queueing import QueueState, admit
from planner.scenario import Scenario

CAP = 1.2e9

tasks = st.lists(st.tuples(st.floats(0.0, 20.0), st.floats(0.05, 1.5), st.floats(1e8, 4e9)), min_size=1, max_size=25)


def _book(jobs, capacity=CAP):
    """Book (ready offset, share as a fraction of capacity, cycles) in order; ready times non-decreasing."""
    state, out, ready = QueueState(), [], 0.0
    for gap, frac, cycles in jobs:
        ready += gap
        start, finish, state = admit(state, capacity, ready, frac * capacity, cycles)
        out.append((ready, min(frac, 1.0) * capacity, start, finish))
    return out


@settings(max_examples=200, deadline=None)
@given(jobs=tasks)
def test_capacity_fifo_and_work(jobs):
    booked = _book(jobs)
    for (ready, share, start, finish), (_, _, cycles) in zip(booked, jobs):
        assert start >= ready and finish == pytest.approx(start + cycles / share)
    starts = [b[2] for b in booked]
    assert starts == sorted(starts)  # no overtaking
    # At every start and just after it, the running shares fit in the capacity.
    for _, _, t, _ in booked:
        for probe in (t, t + 1e-9):
            used = sum(share for _, share, s, f in booked if s <= probe < f)
            assert used <= CAP * (1 + 1e-9)


@settings(max_examples=100, deadline=None)
@given(jobs=tasks)
def test_a_task_waits_only_for_capacity_or_order(jobs):
    """Start later than ready only when the previous start or a finish forces it (no idle waiting)."""
    booked = _book(jobs)
    for k, (ready, share, start, _finish) in enumerate(booked):
        if start > ready:
            before = booked[:k]
            forced_by_order = any(start == b[2] for b in before)
            forced_by_finish = any(start == b[3] for b in before)
            assert forced_by_order or forced_by_finish
            # just before its start it would not have fitted (or an earlier task had not started)
            probe = start - 1e-6
            used = sum(b[1] for b in before if b[2] <= probe < b[3])
            not_started = any(b[2] > probe for b in before)
            assert used + share > CAP * (1 + 1e-12) or not_started


def test_device_is_serial_and_shares_above_capacity_are_clipped():
    s0 = QueueState()
    start, finish, s1 = admit(s0, 340e6, 0.0, 340e6, 340e6 * 5)
    assert (start, finish) == (0.0, 5.0)
    start, finish, _ = admit(s1, 340e6, 2.0, 340e6, 340e6)
    assert (start, finish) == (5.0, 6.0)
    start, finish, _ = admit(QueueState(), 1e9, 0.0, 5e9, 1e9)
    assert finish == pytest.approx(1.0)
    with pytest.raises(ValueError):
        admit(QueueState(), 1e9, 0.0, 0.0, 1.0)
    assert s1 == admit(s0, 340e6, 0.0, 340e6, 340e6 * 5)[2]  # pure: the old state is unchanged


def test_default_scenario_is_overloaded_by_29_percent():
    s = Scenario()
    assert load_factor(s, generate_instance(s, 0)) == pytest.approx(1.2925, abs=1e-4)


def test_queued_delay_includes_waiting_and_equals_per_slot_when_nothing_waits():
    per_slot = Scenario().replace(users={"count": 4}, time={"n_slots": 10, "horizon_s": 40.0})
    plan = plan_mission(per_slot, "jtoratc", 2)
    queued = per_slot.replace(compute={"occupancy": "queued"})
    a = evaluate(per_slot, plan.instance, plan.decisions)
    b = evaluate(queued, plan.instance, plan.decisions)
    assert b.metrics.delay_s >= a.metrics.delay_s - 1e-9
    assert np.all(b.delay_s >= a.delay_s - 1e-9)  # waiting only ever adds
    assert b.metrics.uav_energy_j == pytest.approx(a.metrics.uav_energy_j)  # shares and times run the same work
    # Fast processors: nothing outlasts a slot, so the two models agree task by task.
    fast = dict(users={"count": 4, "cpu_hz": 340e9}, uav={"cpu_max_hz": 1.2e12}, time={"n_slots": 10, "horizon_s": 40.0})
    plan = plan_mission(Scenario().replace(**fast), "jtoratc", 2)
    a = evaluate(Scenario().replace(**fast), plan.instance, plan.decisions)
    b = evaluate(Scenario().replace(**fast, compute={"occupancy": "queued"}), plan.instance, plan.decisions)
    np.testing.assert_allclose(b.delay_s, a.delay_s, rtol=1e-12, atol=1e-12)


def test_scenario_init_writes_queued_and_paper_writes_per_slot(tmp_path, capsys):
    from mecflight.cli import main
    from planner.scenario import load_scenario

    assert main(["scenario", "init", str(tmp_path / "q.toml")]) == 0
    assert main(["scenario", "init", "--paper", str(tmp_path / "p.toml")]) == 0
    assert load_scenario(tmp_path / "q.toml").compute.occupancy == "queued" == Scenario().compute.occupancy
    assert load_scenario(tmp_path / "p.toml") == Scenario.paper()
    assert Scenario.paper().compute.occupancy == "per-slot"


def test_plan_warns_once_when_the_mission_is_overloaded(tmp_path, capsys):
    from mecflight.cli import main

    small = tmp_path / "s.toml"
    small.write_text("[time]\nhorizon_s = 40.0\nn_slots = 20\n")
    assert main(["plan", str(small), "--method", "local", "-o", str(tmp_path / "p.json")]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "of the fleet's compute: queues grow through the mission" in warnings[0]
    light = tmp_path / "light.toml"
    light.write_text("[time]\nhorizon_s = 40.0\nn_slots = 20\n[users]\ntask_probability = 0.3\n")
    assert main(["plan", str(light), "--method", "local", "-o", str(tmp_path / "p.json")]) == 0
    assert "warning:" not in capsys.readouterr().err


@pytest.mark.parametrize("seed", [0, 1])
def test_planning_for_the_queues_beats_a_per_slot_plan_run_in_them(seed):
    """The same mission run through the queues: JTORATC's queued plan vs its per-slot (paper) plan."""
    queued = Scenario().replace(users={"count": 6}, time={"n_slots": 20, "horizon_s": 40.0})
    paper = queued.replace(compute={"occupancy": "per-slot"})
    plan_q = plan_mission(queued, "jtoratc", seed)
    plan_p = plan_mission(paper, "jtoratc", seed)
    realised_p = evaluate(queued, plan_p.instance, plan_p.decisions).metrics
    assert plan_q.metrics.objective < realised_p.objective
    from planner.constraints import check_constraints

    assert check_constraints(queued, plan_q.instance, plan_q.decisions).ok


def test_a_plan_written_before_the_compute_key_still_evaluates_as_made(tmp_path):
    """Old plan files have no [compute] and no load_factor: they were per-slot plans, and read as such."""
    import json

    from mecflight.planning import check_plan
    from planner.plan import read_plan, write_plan

    path = tmp_path / "old.json"
    write_plan(plan_mission(Scenario.paper().replace(time={"n_slots": 20, "horizon_s": 40.0}), "jtoratc", 0), path)
    data = json.loads(path.read_text())
    del data["scenario"]["compute"], data["metrics"]["load_factor"]
    path.write_text(json.dumps(data))
    plan = read_plan(path)
    assert plan.scenario.compute.occupancy == "per-slot" and plan.metrics.load_factor > 0
    check = check_plan(path)
    assert check.metrics_match and check.constraints.ok


def test_concurrency_caps_the_share_but_never_below_the_deadline_floor():
    from planner.queued import queued_shares_hz

    s = Scenario.default()
    inst = generate_instance(s, 0)
    w = objective_weights(s, inst)
    f_max = s.uav.cpu_max_hz
    floor = np.array([0.0, 0.3 * f_max, 0.9 * f_max])
    assert np.allclose(queued_shares_hz(s, w, floor), f_max)  # f* > f_max at the default weights
    assert np.allclose(queued_shares_hz(s, w, floor, concurrency=4), [0.25 * f_max, 0.3 * f_max, 0.9 * f_max])


def test_an_energy_heavy_plan_runs_tasks_side_by_side_and_beats_one_at_a_time():
    # On an overloaded server the wait is set by the throughput f_max however it is split, so k tasks at
    # f_max/k cost 1/k² of the compute energy for little delay: the loop's concurrency levels find that.
    from dataclasses import replace

    from planner.baselines.plans import kkt_allocate
    from planner.jtoratc import Blocks, QueuedProposal, optimal_offload, run_bcd
    from planner.offloading import Strategy

    s = Scenario.default().replace(objective={"weight_energy": 10.0})
    inst = generate_instance(s, 0)
    levels = Blocks("jtoratc", optimal_offload(Strategy.EXACT), kkt_allocate, final_offload=True, queued=QueuedProposal.EVERY_CONCURRENCY)
    with_levels = run_bcd(s, inst, levels)
    one_at_a_time = run_bcd(s, inst, replace(levels, queued=QueuedProposal.ONE_AT_A_TIME))
    assert with_levels.metrics.objective < one_at_a_time.metrics.objective
    assert with_levels.metrics.compute_energy_j < 0.5 * one_at_a_time.metrics.compute_energy_j
    cpu = with_levels.decisions.cpu_hz
    assert (cpu[with_levels.decisions.offload] <= 0.5 * s.uav.cpu_max_hz).any()  # two or more tasks side by side
