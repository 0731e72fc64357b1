"""objective.weight_miss and objective.deadlines: the miss penalty in ρ and in the blocks that price it.

The exactness checks run on the paper's per-slot model (``Scenario.paper()``), where the
objective separates by slot at a fixed trajectory.
"""

import itertools

import numpy as np
import pytest

from planner.errors import InputError
from planner.exact import exact_offloading
from planner.instance import generate_instance
from planner.jtoratc import feasible_allocation, kkt_problem
from planner.methods import run_method
from planner.model import HARD_MISS_FACTOR, Decisions, evaluate, infeasible_tasks, objective_weights
from planner.offloading import offload_costs
from planner.reference import reference_loop
from planner.scenario import Scenario, scenario_from_dict


def _tight(objective):
    """2 slots, 3 users, 2 hovering UAVs; deadlines tight enough that some tasks miss at home."""
    return Scenario.paper().replace(users={"count": 3, "deadline_min_s": 1.0, "deadline_max_s": 6.0},
                                    uav={"speed_min_m_s": 0.0, "tasks_per_slot_max": 1},
                                    time={"n_slots": 2, "horizon_s": 4.0}, objective=objective)


def _all_plans(s, inst):
    loop = reference_loop(s)
    base = Decisions(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, np.zeros((2, 3, 2), bool), np.zeros((2, 3, 2)))
    ev = evaluate(s, inst, base)
    w = objective_weights(s, inst)
    plans = []
    for choice in itertools.product(range(-1, 2), repeat=6):
        a = np.zeros((2, 3, 2), bool)
        for k, m in enumerate(choice):
            if m >= 0:
                a[k // 3, k % 3, m] = True
        if (a.sum(axis=1) > 1).any():
            continue
        off, cpu = feasible_allocation(s, inst, a, ev.rate_bps, w)
        plans.append(evaluate(s, inst, Decisions(base.pos_m, base.vel_m_s, base.acc_m_s2, off, cpu)).metrics)
    return base, ev, w, plans


@pytest.mark.parametrize("objective", [{"weight_miss": 0.5}, {"weight_miss": 5.0}, {"deadlines": "hard"},
                                       {"weight_miss": 2.0, "normalise": False, "weight_delay": 1e-3,
                                        "weight_energy": 1e-5, "weight_bits": 1e-9}])
@pytest.mark.parametrize("seed", [1, 4, 7])
def test_exact_step_stays_exact_with_the_miss_penalty(objective, seed):
    s = _tight(objective)
    inst = generate_instance(s, seed)
    base, ev, w, plans = _all_plans(s, inst)
    assert max(p.deadline_misses for p in plans) > 0  # the penalty has something to price
    exact = exact_offloading(kkt_problem(s, inst, ev.rate_bps, w))
    off, cpu = feasible_allocation(s, inst, exact.offload, ev.rate_bps, w)
    got = evaluate(s, inst, Decisions(base.pos_m, base.vel_m_s, base.acc_m_s2, off, cpu)).metrics
    assert got.objective == pytest.approx(min(p.objective for p in plans), rel=1e-9)
    assert got.objective == pytest.approx(ev.metrics.objective + exact.cost, rel=1e-9)


def test_the_penalty_enters_rho_as_weight_over_tasks():
    s0 = _tight({})
    inst = generate_instance(s0, 4)
    _, ev0, _, _ = _all_plans(s0, inst)
    s1 = _tight({"weight_miss": 3.0})
    _, ev1, _, _ = _all_plans(s1, inst)
    misses, tasks = ev0.metrics.deadline_misses, ev0.metrics.tasks
    assert misses > 0
    assert ev1.metrics.objective - ev0.metrics.objective == pytest.approx(3.0 * misses / tasks, rel=1e-12)
    hard = objective_weights(_tight({"deadlines": "hard"}), inst)
    assert hard.miss_per_task == pytest.approx(HARD_MISS_FACTOR * 4.0)


def test_a_penalty_trades_offloaded_bits_for_fewer_misses():
    """Weight on misses never buys more misses: the planner's misses fall (or stay) as the weight grows."""
    misses = []
    for weight in (0.0, 1.0, 100.0):
        s = Scenario.paper().replace(users={"count": 6, "deadline_min_s": 0.5, "deadline_max_s": 8.0},
                                     objective={"weight_miss": weight})
        misses.append(run_method("jtoratc", s, generate_instance(s, 0)).metrics.deadline_misses)
    assert misses[0] >= misses[1] >= misses[2]
    assert misses[0] > misses[2]


def test_offload_costs_add_the_penalty_only_where_the_device_misses():
    work = np.array([[1e9, 4e9, 0.0]])
    costs = offload_costs(work / 200, work, np.array([5.0, 5.0, 5.0]), np.full((1, 3, 1), 1e7),
                          np.full((1, 3, 1), 1e9), 1e9, 1e-27, 1.0, 0.0, 0.0, w_miss=10.0)
    assert costs.local[0].tolist() == [1.0, 4.0, 0.0]
    costs = offload_costs(work / 200, work, np.array([2.0, 2.0, 2.0]), np.full((1, 3, 1), 1e7),
                          np.full((1, 3, 1), 1e9), 1e9, 1e-27, 1.0, 0.0, 0.0, w_miss=10.0)
    assert costs.local[0].tolist() == [1.0, 14.0, 0.0]


def test_hard_deadlines_list_every_task_that_meets_its_deadline_nowhere():
    # Deadlines far below any delay: every task misses everywhere; the plan is still made, and lists them.
    s = Scenario.paper().replace(users={"count": 3, "deadline_min_s": 0.01, "deadline_max_s": 0.02},
                                 objective={"deadlines": "hard"})
    inst = generate_instance(s, 0)
    result = run_method("jtoratc", s, inst)
    assert result.status.has_plan
    listed = result.details["infeasible_tasks"]
    expected = [[int(n), int(u)] for n, u in zip(*np.nonzero(inst.task_bits > 0))]
    assert listed == expected == result.details["missed_tasks"]
    assert infeasible_tasks(s, inst, result.decisions.pos_m) == listed
    # Soft deadlines do not add the lists.
    soft = run_method("jtoratc", s.replace(objective={"deadlines": "soft"}), inst)
    assert "infeasible_tasks" not in soft.details


def test_hard_lists_nothing_where_every_task_fits_somewhere():
    s = Scenario.paper().replace(users={"count": 3, "deadline_min_s": 30.0, "deadline_max_s": 40.0},
                                 objective={"deadlines": "hard"})
    result = run_method("local", s, generate_instance(s, 0))
    assert result.details["infeasible_tasks"] == [] and result.details["missed_tasks"] == []


@pytest.mark.parametrize("section, message", [
    ({"weight_miss": -1.0}, "objective.weight_miss"),
    ({"deadlines": "firm"}, "objective.deadlines"),
])
def test_bad_objective_keys_name_the_key(section, message):
    with pytest.raises(InputError) as exc:
        scenario_from_dict({"objective": section}, source="s.toml")
    assert message in str(exc.value) and "s.toml" in str(exc.value)


@pytest.mark.parametrize("seed", [1, 4, 7])
def test_search_prices_the_penalty_like_the_exact_step(seed):
    """Local search works on the same penalised costs: never better than the exact optimum, a local
    optimum of them, and its Δ is the true change in ρ of its decision."""
    from planner.search import best_single_moves, current_cost, local_search

    s = _tight({"weight_miss": 5.0})
    inst = generate_instance(s, seed)
    base, ev, w, _ = _all_plans(s, inst)
    problem = kkt_problem(s, inst, ev.rate_bps, w)
    exact = exact_offloading(problem)
    result = local_search(problem, np.zeros(problem.shape, bool))
    assert np.all(result.delta >= exact.delta - 1e-12)
    assert np.all(best_single_moves(problem, result.offload) <= 1e-12)
    off, cpu = feasible_allocation(s, inst, result.offload, ev.rate_bps, w)
    rho = evaluate(s, inst, Decisions(base.pos_m, base.vel_m_s, base.acc_m_s2, off, cpu)).metrics.objective
    assert rho == pytest.approx(ev.metrics.objective + current_cost(problem, result.offload).sum(), rel=1e-9)


def test_the_queued_step_counts_a_late_finish_as_a_miss():
    """Under the queued model the greedy step prices a miss at the finish it books: with a large
    weight it never misses more than without."""
    from planner.queued import queued_offloading

    s0 = Scenario.default().replace(users={"count": 6, "deadline_min_s": 1.0, "deadline_max_s": 10.0})
    inst = generate_instance(s0, 0)
    loop = reference_loop(s0)
    shape = (s0.time.n_slots, s0.users.count, s0.uav.count)
    base = Decisions(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, np.zeros(shape, bool), np.zeros(shape))
    rate = evaluate(s0, inst, base).rate_bps
    misses = []
    for weight in (0.0, 50.0):
        s = s0.replace(objective={"weight_miss": weight})
        off, cpu = queued_offloading(s, inst, rate, objective_weights(s, inst))
        misses.append(evaluate(s, inst, Decisions(base.pos_m, base.vel_m_s, base.acc_m_s2, off, cpu)).metrics.deadline_misses)
    assert misses[1] < misses[0]
