"""The six baselines: each one's defining property, and every plan passes the checker."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mecflight.planning import check_plan, plan as plan_mission
from planner.baselines.plans import equal_allocate, matching_costs, matching_step, nearest_step, random_step
from planner.baselines.routes import racetrack_loop, users_circle
from planner.baselines.rules import (
    admissible_pairs,
    blocking_pairs,
    deferred_acceptance,
    equal_shares,
    nearest_offload,
    random_offload,
)
from planner.constraints import check_constraints
from planner.errors import InputError
from planner.instance import generate_instance
from planner.jtoratc import deadline_floor_hz
from planner.methods import METHODS, run_method
from planner.model import Decisions, evaluate, objective_weights, uav_user_distance_m
from planner.reference import reference_loop
from planner.scenario import Scenario

BASELINES = ("rojratc", "nojratc", "mojratc", "erjotc", "joract", "jorapt")
# 15 transitions of 3 s: every fixed route fits; S_max = 2 so capacity binds with 5 users.
TINY = Scenario().replace(time={"horizon_s": 48.0, "n_slots": 16}, users={"count": 5}, uav={"tasks_per_slot_max": 2})
# Tight deadlines, so the allocation has to send tasks home.
TIGHT = TINY.replace(users={"deadline_min_s": 1.0, "deadline_max_s": 8.0})


def _start(scenario, instance):
    loop = reference_loop(scenario)
    shape = (scenario.time.n_slots, scenario.users.count, scenario.uav.count)
    d = Decisions(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, np.zeros(shape, dtype=bool), np.zeros(shape))
    return d, evaluate(scenario, instance, d), objective_weights(scenario, instance)


def test_all_eight_methods_are_registered():
    assert set(METHODS) == {"jtoratc", "local", *BASELINES}


@pytest.mark.parametrize("scenario", [TINY, TIGHT], ids=["tiny", "tight"])
@pytest.mark.parametrize("method", BASELINES)
def test_every_baseline_plan_passes_evaluate(method, scenario):
    plan = plan_mission(scenario, method, seed=3)
    check = check_plan(plan)
    assert check.constraints.ok, check.constraints.first()
    assert check.metrics_match
    assert plan.metrics.objective < evaluate(scenario, plan.instance, _start(scenario, plan.instance)[0]).metrics.objective


def test_default_scenario_baselines_pass_evaluate():
    scenario = Scenario()
    instance = generate_instance(scenario, 1)
    for method in BASELINES:
        result = run_method(method, scenario, instance)
        assert result.status.has_plan, (method, result.reason)
        assert check_constraints(scenario, instance, result.decisions).ok, method


# ---------------------------------------------------------------- ROJRATC

def test_random_offloading_is_reproducible_by_seed():
    instance = generate_instance(TINY, 5)
    a, b = run_method("rojratc", TINY, instance), run_method("rojratc", TINY, generate_instance(TINY, 5))
    assert np.array_equal(a.decisions.offload, b.decisions.offload)
    assert a.metrics == b.metrics
    other = run_method("rojratc", TINY, generate_instance(TINY, 6))
    assert not np.array_equal(a.decisions.offload, other.decisions.offload)


def test_random_draw_respects_capacity_and_admissibility():
    instance = generate_instance(TIGHT, 2)
    d, ev, w = _start(TIGHT, instance)
    offload = random_step(TIGHT, instance, d, ev, w, 1).offload
    admissible = admissible_pairs(instance.task_bits, deadline_floor_hz(instance, ev.rate_bps), TIGHT.uav.cpu_max_hz)
    assert not (offload & ~admissible).any()
    assert offload.sum(axis=1).max() <= TIGHT.uav.tasks_per_slot_max
    assert offload.sum(axis=2).max() <= 1
    # Local is one of the choices: a uniform draw keeps some admissible tasks home.
    assert 0 < offload.sum() < admissible.any(axis=2).sum()


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 6), st.integers(1, 3), st.integers(1, 3))
def test_random_offload_property(seed, n_user, n_uav, capacity):
    rng = np.random.default_rng(seed)
    admissible = rng.uniform(size=(3, n_user, n_uav)) < 0.7
    offload = random_offload(admissible, capacity, np.random.default_rng(seed))
    assert np.array_equal(offload, random_offload(admissible, capacity, np.random.default_rng(seed)))
    assert not (offload & ~admissible).any()
    assert offload.sum(axis=1).max(initial=0) <= capacity and offload.sum(axis=2).max(initial=0) <= 1


# ---------------------------------------------------------------- NOJRATC

def _assert_nearest_within_capacity(offload, distance, admissible, capacity):
    n_slot, n_user, n_uav = distance.shape
    assert offload.sum(axis=1).max(initial=0) <= capacity and offload.sum(axis=2).max(initial=0) <= 1
    assert not (offload & ~admissible).any()
    for n in range(n_slot):
        for u in range(n_user):
            mine = np.nonzero(offload[n, u])[0]
            d_mine = distance[n, u, mine[0]] if mine.size else math.inf
            for m in range(n_uav):
                if admissible[n, u, m] and distance[n, u, m] < d_mine:
                    # A nearer admissible UAV must be full of users at least as near to it.
                    members = np.nonzero(offload[n, :, m])[0]
                    assert members.size == capacity, (n, u, m)
                    assert np.all(distance[n, members, m] <= distance[n, u, m]), (n, u, m)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 7), st.integers(1, 4), st.integers(1, 3))
def test_nearest_is_nearest_within_capacity(seed, n_user, n_uav, capacity):
    rng = np.random.default_rng(seed)
    distance = rng.uniform(100, 3000, size=(4, n_user, n_uav))
    admissible = rng.uniform(size=distance.shape) < 0.8
    offload = nearest_offload(distance, admissible, capacity)
    _assert_nearest_within_capacity(offload, distance, admissible, capacity)
    # Every admissible user is served unless all its admissible UAVs are full.
    for n in range(distance.shape[0]):
        load = offload[n].sum(axis=0)
        for u in np.nonzero(~offload[n].any(axis=1))[0]:
            assert np.all(load[admissible[n, u]] == capacity)


def test_nearest_follows_the_trajectory():
    instance = generate_instance(TINY, 0)
    d, ev, w = _start(TINY, instance)
    offload = nearest_step(TINY, instance, d, ev, w, 1).offload
    distance = uav_user_distance_m(d.pos_m, instance.user_pos_m, TINY.uav.altitude_m)
    admissible = admissible_pairs(instance.task_bits, deadline_floor_hz(instance, ev.rate_bps), TINY.uav.cpu_max_hz)
    _assert_nearest_within_capacity(offload, distance, admissible, TINY.uav.tasks_per_slot_max)
    # Swap the two UAVs' trajectories: the nearest assignment swaps with them.
    swapped = Decisions(d.pos_m[::-1].copy(), d.vel_m_s[::-1].copy(), d.acc_m_s2[::-1].copy(), d.offload, d.cpu_hz)
    ev_s = evaluate(TINY, instance, swapped)
    assert np.array_equal(nearest_step(TINY, instance, swapped, ev_s, w, 2).offload, offload[:, :, ::-1])


def test_nojratc_plan_is_nearest_for_its_trajectory():
    instance = generate_instance(TINY, 4)
    result = run_method("nojratc", TINY, instance)
    d = result.decisions
    ev = evaluate(TINY, instance, d)
    again = nearest_step(TINY, instance, d, ev, objective_weights(TINY, instance), 9).offload
    # The kept A is the rule's (less any task the allocation had to send home).
    assert not (d.offload & ~again).any()


# ---------------------------------------------------------------- MOJRATC

@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 7), st.integers(1, 4), st.integers(1, 3))
def test_deferred_acceptance_is_stable(seed, n_user, n_uav, capacity):
    rng = np.random.default_rng(seed)
    cost = rng.uniform(-1, 1, size=(3, n_user, n_uav))
    cost[rng.uniform(size=cost.shape) < 0.2] = np.inf
    local = rng.uniform(-0.5, 1, size=(3, n_user))
    pref = rng.integers(0, 4, size=cost.shape).astype(float)  # ties on the UAV side
    offload = deferred_acceptance(cost, local, pref, capacity)
    assert offload.sum(axis=1).max(initial=0) <= capacity and offload.sum(axis=2).max(initial=0) <= 1
    assert blocking_pairs(offload, cost, local, pref, capacity) == []
    # Individually rational: nobody is matched to a UAV it likes less than staying local.
    n, u, m = np.nonzero(offload)
    assert np.all(cost[n, u, m] < local[n, u])


def test_blocking_pairs_detects_an_unstable_matching():
    cost = np.array([[[0.0, 1.0], [0.0, 1.0]]])  # both users prefer UAV 0
    local = np.full((1, 2), 5.0)
    pref = np.array([[[2.0, 0.0], [1.0, 0.0]]])  # UAV 0 prefers user 0
    unstable = np.array([[[False, True], [True, False]]])
    assert blocking_pairs(unstable, cost, local, pref, 1) == [(0, 0, 0)]
    assert blocking_pairs(deferred_acceptance(cost, local, pref, 1), cost, local, pref, 1) == []


def test_matching_on_a_real_instance_is_stable():
    instance = generate_instance(TINY, 1)
    d, ev, w = _start(TINY, instance)
    offload = matching_step(TINY, instance, d, ev, w, 1).offload
    cost, local, pref = matching_costs(TINY, instance, d, ev, w)
    assert blocking_pairs(offload, cost, local, pref, TINY.uav.tasks_per_slot_max) == []


# ---------------------------------------------------------------- ERJOTC

@pytest.mark.parametrize("scenario", [TINY, TIGHT], ids=["tiny", "tight"])
def test_equal_shares_are_equal(scenario):
    instance = generate_instance(scenario, 7)
    result = run_method("erjotc", scenario, instance)
    off, cpu = result.decisions.offload, result.decisions.cpu_hz
    for n, m in zip(*np.nonzero(off.any(axis=1))):
        shares = cpu[n, off[n, :, m], m]
        assert np.allclose(shares, scenario.uav.cpu_max_hz / shares.size, rtol=1e-12)


def test_equal_allocation_resends_late_tasks_and_reshares():
    instance = generate_instance(TIGHT, 0)
    d, ev, w = _start(TIGHT, instance)
    admissible = admissible_pairs(instance.task_bits, deadline_floor_hz(instance, ev.rate_bps), TIGHT.uav.cpu_max_hz)
    wanted = nearest_offload(uav_user_distance_m(d.pos_m, instance.user_pos_m, TIGHT.uav.altitude_m),
                             admissible, TIGHT.uav.tasks_per_slot_max)
    kept, cpu = equal_allocate(TIGHT, instance, wanted, ev.rate_bps, w)
    assert kept.sum() < wanted.sum()  # some equal shares would have missed a deadline
    assert np.array_equal(cpu, equal_shares(kept, TIGHT.uav.cpu_max_hz))
    floor = deadline_floor_hz(instance, ev.rate_bps)
    assert np.all(cpu[kept] >= floor[kept] * (1 - 1e-12))


# ---------------------------------------------------------------- JORACT, JORAPT

def _assert_exact_closed_route(scenario, pos, vel, acc):
    d = Decisions(pos, vel, acc, np.zeros((scenario.time.n_slots, 1, scenario.uav.count), dtype=bool),
                  np.zeros((scenario.time.n_slots, 1, scenario.uav.count)))
    instance = generate_instance(scenario.replace(users={"count": 1}), 0)
    report = check_constraints(scenario.replace(users={"count": 1}), instance, d)
    assert report.ok, report.first()
    assert np.allclose(pos[:, 0], scenario.uav.start_pos_m) and np.allclose(pos[:, -1], scenario.uav.start_pos_m)


@pytest.mark.parametrize("scenario", [TINY, Scenario(), Scenario().replace(uav={"count": 6})], ids=["tiny", "default", "six"])
def test_joract_is_a_circle_at_constant_speed(scenario):
    instance = generate_instance(scenario, 2)
    circle = users_circle(scenario, instance.user_pos_m)
    speed = np.linalg.norm(circle.vel_m_s, axis=2)
    assert np.allclose(speed, speed[0, 0], rtol=1e-12) and speed[0, 0] >= scenario.uav.speed_min_m_s
    radius = np.linalg.norm(circle.pos_m - circle.centre_m[:, None, :], axis=2)
    assert np.allclose(radius, circle.radius_m, rtol=1e-9)
    _assert_exact_closed_route(scenario, circle.pos_m, circle.vel_m_s, circle.acc_m_s2)
    result = run_method("joract", scenario, instance)
    assert np.array_equal(result.decisions.pos_m, circle.pos_m)  # no SCA: the circle is flown as is
    assert result.details["route"] == "circle"


def test_joract_circle_leans_towards_the_users():
    scenario = Scenario().replace(users={"count": 3, "pos_m": [[2400, 2900], [2300, 2800], [2450, 2700]]})
    circle = users_circle(scenario, generate_instance(scenario, 0).user_pos_m)
    start = np.asarray(scenario.uav.start_pos_m)
    users = np.asarray(scenario.users.pos_m).mean(axis=0)
    toward = (circle.centre_m - start) @ (users - start.mean(axis=0))
    assert np.all(toward > 0)


@pytest.mark.parametrize("scenario", [TINY, Scenario(), Scenario().replace(time={"n_slots": 51, "horizon_s": 102.0}),
                                      Scenario().replace(uav={"count": 6})], ids=["tiny", "odd", "even", "six"])
def test_jorapt_is_a_predefined_racetrack(scenario):
    route = racetrack_loop(scenario)
    speed = np.linalg.norm(route.vel_m_s, axis=2)
    assert np.allclose(speed, speed[0, 0], rtol=1e-9) and speed.min() >= scenario.uav.speed_min_m_s
    _assert_exact_closed_route(scenario, route.pos_m, route.vel_m_s, route.acc_m_s2)
    heading = np.unwrap(np.arctan2(route.vel_m_s[0, :, 1], route.vel_m_s[0, :, 0]))
    assert heading[-1] - heading[0] == pytest.approx(2 * np.pi, abs=1e-9)  # one lap, turning one way
    assert np.all(np.diff(heading) >= -1e-9)
    straight = np.abs(np.diff(heading)) < np.radians(5)
    assert straight.sum() >= 2 and (~straight).sum() >= 2  # both straights and turns
    # Predefined: the same for every instance.
    a = run_method("jorapt", scenario, generate_instance(scenario, 0)).decisions.pos_m
    b = run_method("jorapt", scenario, generate_instance(scenario, 1)).decisions.pos_m
    assert np.array_equal(a, b) and np.array_equal(a, route.pos_m)


def test_jorapt_reports_an_impossible_route():
    cramped = Scenario().replace(time={"horizon_s": 12.0, "n_slots": 4})
    result = run_method("jorapt", cramped, generate_instance(cramped, 0))
    assert not result.status.has_plan and "jorapt" in result.reason


# ---------------------------------------------------------------- options and the loop

def test_rule_based_methods_refuse_an_offloading_option():
    instance = generate_instance(TINY, 0)
    for method in ("rojratc", "nojratc", "mojratc"):
        with pytest.raises(InputError, match="own rule"):
            run_method(method, TINY, instance, offloading="rounding")
    assert run_method("erjotc", TINY, instance, offloading="rounding").details["offloading"] == "rounding"


def test_jtoratc_keeps_a_monotone_history():
    for seed in range(3):
        history = run_method("jtoratc", TIGHT, generate_instance(TIGHT, seed)).objective_history
        assert all(b <= a for a, b in zip(history, history[1:]))
