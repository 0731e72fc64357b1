"""A replan starts from the measured state: the whole incumbent (Q, A, F) and the queues' backlog (mecflight/replan.py)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from planner.jtoratc import plan_jtoratc
from planner.model import evaluate
from planner.queued import queued_offloading
from planner.queueing import QueueState, admit
from planner.scenario import Scenario

from mecflight.control import SlotStep
from mecflight.planning import plan as plan_mission
from mecflight.replan import carried_backlog, remaining_problem, replan_remaining, shift_queue


@pytest.fixture(scope="module")
def plan():
    return plan_mission(Scenario().replace(time={"horizon_s": 32.0, "n_slots": 16}), "jtoratc", 0)


def _busy(f_max: float, until_s: float) -> QueueState:
    return admit(QueueState(), f_max, 0.0, f_max, f_max * until_s)[2]


@pytest.mark.parametrize("first,survivors", [(6, [0, 1]), (6, [0]), (9, [1])])
def test_a_replan_is_never_predicted_worse_than_the_plan_in_effect(plan, first, survivors):
    out = replan_remaining(plan, plan.decisions, first, plan.decisions.pos_m[survivors, first], survivors,
                           plan.instance.deadline_s)
    assert out.decisions is not None
    assert out.rho_after <= out.rho_before * (1 + 1e-12)


def test_the_warm_start_keeps_the_incumbents_offloading_as_its_first_point(plan):
    first = 6
    sub, inst, warm = remaining_problem(plan, plan.decisions, first, plan.decisions.pos_m[:, first], [0, 1],
                                        plan.instance.deadline_s)
    assert warm.offload.any()  # the plan in effect's A/F travel with Q⁰
    start = evaluate(sub, inst, warm).metrics.objective
    result = plan_jtoratc(sub, inst, warm_start=warm)
    assert result.objective_history[0] == pytest.approx(start, rel=1e-12)
    assert all(b <= a * (1 + 1e-12) for a, b in zip(result.objective_history, result.objective_history[1:]))
    cold = plan_jtoratc(sub, inst, warm_start=replace(warm, offload=None, cpu_hz=None))
    assert cold.objective_history[0] > start  # a trajectory-only start begins from all-local


def test_a_backlog_in_the_instance_delays_the_evaluation_and_steers_offloading(plan):
    p, s, inst = plan, plan.scenario, plan.instance
    idle = replace(inst, backlog=((QueueState(),) * 2, (QueueState(),) * s.users.count))
    assert evaluate(s, idle, p.decisions).metrics.objective == evaluate(s, inst, p.decisions).metrics.objective
    f_max = s.uav.cpu_max_hz
    busy = replace(inst, backlog=((_busy(f_max, 60.0), QueueState()), (QueueState(),) * s.users.count))
    assert evaluate(s, busy, p.decisions).metrics.delay_s > evaluate(s, inst, p.decisions).metrics.delay_s
    step = SlotStep.for_plan(p)
    rate = np.stack([step.rates_bps(p.decisions.pos_m[:, n]) for n in range(s.time.n_slots)])
    off_idle, _ = queued_offloading(s, inst, rate, step.weights)
    off_busy, _ = queued_offloading(s, busy, rate, step.weights)
    assert off_busy[:, :, 0].sum() < off_idle[:, :, 0].sum()


def test_carried_backlog_walks_the_measured_queues_to_the_first_slot_on_its_clock(plan):
    s, dt = plan.scenario, plan.scenario.time.slot_s
    f_max = s.uav.cpu_max_hz
    q = _busy(f_max, 100.0)
    assert shift_queue(q, 10.0).running == ((q.running[0][0] - 10.0, f_max),)
    first = 7
    idle = carried_backlog(plan, plan.decisions, (first, (QueueState(),) * 2, (QueueState(),) * s.users.count),
                           first, [0, 1], lambda n: None)
    assert all(not x.running for x in idle[0] + idle[1])
    loaded = carried_backlog(plan, plan.decisions, (5, (q, QueueState()), (QueueState(),) * s.users.count), first,
                             [0, 1], lambda n: None)
    assert loaded[0][0].busy_until_s() >= 100.0 - first * dt - 1e-9  # still busy, on the sub-problem's clock
    only1 = carried_backlog(plan, plan.decisions, (5, (q, QueueState()), (QueueState(),) * s.users.count), first,
                            [1], lambda n: None)
    assert len(only1[0]) == 1 and len(only1[1]) == s.users.count  # the survivors' servers, every device
    # the replan sees it: the plan in effect is predicted worse on a loaded server than on idle ones
    start = plan.decisions.pos_m[:, first]
    a = replan_remaining(plan, plan.decisions, first, start, [0, 1], plan.instance.deadline_s, idle)
    b = replan_remaining(plan, plan.decisions, first, start, [0, 1], plan.instance.deadline_s, loaded)
    assert b.rho_before > a.rho_before and b.rho_after <= b.rho_before * (1 + 1e-12)
