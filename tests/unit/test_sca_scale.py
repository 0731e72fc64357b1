"""The SCA step at fleet scale: pruned separation rows give the step with every row (planner.separation),
and the stop rule saves futile solves without changing ρ."""

import numpy as np
import pytest

from planner.constraints import check_constraints
from planner.exact import exact_offloading
from planner.instance import generate_instance
from planner.jtoratc import (Blocks, QueuedProposal, _kkt, feasible_allocation, kkt_problem, optimal_offload, plan_jtoratc,
                             resolve_strategy, run_bcd)
from planner.offloading import Strategy
from planner.model import Decisions, evaluate, objective_weights
from planner.reference import reference_loop
from planner.scenario import Scenario
from planner.separation import separation_candidates, separation_rows
from planner.trajectory import StepStatus, optimise_trajectory, solve_step


def _crowded(separation_m):
    """Three UAVs around one cluster of users, delay-heavy weights: the step pulls them together."""
    return Scenario().replace(
        uav={"count": 3, "start_pos_m": [[900, 1000], [1100, 1000], [1000, 1150]], "separation_min_m": separation_m},
        users={"count": 5, "pos_m": [[1000, 1050]] * 5}, time={"n_slots": 16, "horizon_s": 32.0},
        objective={"weight_energy": 0.001, "weight_delay": 10.0})


def _point(s):
    inst = generate_instance(s, 0)
    loop = reference_loop(s)
    shape = (s.time.n_slots, s.users.count, s.uav.count)
    d = Decisions(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, np.zeros(shape, bool), np.zeros(shape))
    ev = evaluate(s, inst, d)
    w = objective_weights(s, inst)
    offload = exact_offloading(kkt_problem(s, inst, ev.rate_bps, w)).offload
    offload, cpu = feasible_allocation(s, inst, offload, ev.rate_bps, w)
    return inst, Decisions(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, offload, cpu)


@pytest.mark.parametrize("separation_m", [10.0, 40.0])
def test_pruned_step_equals_the_step_with_every_pair(separation_m):
    s = _crowded(separation_m)
    inst, d = _point(s)
    pruned = solve_step(s, inst, d, 200.0)
    full = solve_step(s, inst, d, 200.0, all_pairs=True)
    assert pruned.status is StepStatus.SOLVED and full.status is StepStatus.SOLVED
    assert pruned.rounds >= 2 and len(pruned.watch) > 0  # rows were added lazily here, and they bind:
    slack = separation_rows(d.pos_m / 100, separation_m / 100).slack_hm(pruned.decisions.pos_m / 100)
    assert slack.min() == pytest.approx(0.0, abs=1e-6)
    assert pruned.objective == pytest.approx(full.objective, rel=1e-7)
    assert np.abs(pruned.decisions.pos_m - full.decisions.pos_m).max() <= 0.05  # m


def test_rows_the_trust_box_implies_hold_everywhere_in_it():
    rng = np.random.default_rng(0)
    q_r = rng.uniform(0, 20, (6, 5, 2))  # hm
    trust, sep = 1.5, 0.3
    rows = separation_rows(q_r, sep)
    kept = np.isin(rows.key, separation_candidates(q_r, trust, sep).key)
    assert 0 < kept.sum() < len(rows)
    for _ in range(200):
        corner = q_r + trust * rng.choice([-1.0, 1.0], q_r.shape)  # the row's minimum is at a corner
        assert rows.slack_hm(corner)[~kept].min() >= -1e-12


def test_crowded_plan_passes_the_full_check():
    s = _crowded(40.0)
    inst = generate_instance(s, 0)
    r = plan_jtoratc(s, inst)
    assert check_constraints(s, inst, r.decisions).ok
    assert set(r.sca_status) == {"solved"}


def test_stop_rule_saves_the_futile_solves_of_a_queued_plan():
    """At the default plan's trajectory (queued compute) the step predicts no gain: one solve, not a
    trust region halved down to 1 m, and ρ as without the rule."""
    s = Scenario()
    inst = generate_instance(s, 1)
    plan = plan_jtoratc(s, inst)
    ruled = optimise_trajectory(s, inst, plan.decisions)
    unruled = optimise_trajectory(s, inst, plan.decisions, stop_on_prediction=False)
    assert ruled.iterations == 1 < unruled.iterations
    assert ruled.objective == pytest.approx(unruled.objective, rel=1e-9)
    assert plan.sca_iterations == 2  # 16 before the rule, 3 before run_bcd skipped a settled call (seed 1)


def test_a_losing_per_slot_offload_block_is_dropped_under_queued_compute():
    """JTORATC stops calling P1.1 once its A/F lost an outer iteration; the plan is the same."""
    s = Scenario().replace(objective={"weight_energy": 10.0})
    inst = generate_instance(s, 0)
    strategy = resolve_strategy(s, Strategy.AUTO)
    calls = []

    def counted(*args):
        calls.append(args[-1])
        return optimal_offload(strategy)(*args)

    plans = [run_bcd(s, inst, Blocks("jtoratc", counted, _kkt, final_offload=True, queued=QueuedProposal.EVERY_CONCURRENCY, drop_losing_offload=drop)) for drop in (True, False)]
    assert plans[0].metrics.objective == plans[1].metrics.objective
    dropped = calls[:calls.index(1, 1)]  # the first plan's calls, up to the second plan's first
    assert len(dropped) < len(calls) - len(dropped)
