"""JTORATC end to end: monotone, feasible, bounded surrogates, clear infeasibility."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.constraints import check_constraints
from planner.instance import generate_instance
from planner.jtoratc import plan_jtoratc
from planner.local import plan_local
from planner.model import channel_gain, los_probability, rate_bps
from planner.result import Status
from planner.scenario import Scenario
from planner.trajectory import induced_y, induced_bound, rate_tangent


@pytest.fixture(scope="module")
def default_plan():
    s = Scenario()
    inst = generate_instance(s, 0)
    return s, inst, plan_jtoratc(s, inst)


def test_default_plan_is_feasible_monotone_and_beats_local(default_plan):
    s, inst, r = default_plan
    assert r.status in (Status.CONVERGED, Status.ITERATION_LIMIT)
    report = check_constraints(s, inst, r.decisions)
    assert report.ok, [str(v) for v in report.violations]
    history = np.array(r.objective_history)
    assert np.all(np.diff(history) <= 1e-12)
    assert r.metrics.objective < 0.8 * plan_local(s, inst).metrics.objective
    assert r.timings.wall_s > 0 and r.timings.solver_s > 0
    assert r.outer_iterations == len(history) - 1


def test_rounding_strategy_gives_a_feasible_plan():
    s = Scenario().replace(users={"count": 5}, time={"n_slots": 20, "horizon_s": 40.0})
    inst = generate_instance(s, 2)
    r = plan_jtoratc(s, inst, offloading="rounding")
    assert r.status.has_plan and check_constraints(s, inst, r.decisions).ok
    assert r.details["offloading"] == "rounding"


@settings(max_examples=8, deadline=None)
@given(
    seed=st.integers(0, 10**6),
    n_uav=st.integers(1, 3),
    n_user=st.integers(1, 6),
    n_slot=st.integers(20, 30),
    capacity=st.integers(1, 3),
)
def test_random_scenarios_give_feasible_monotone_plans(seed, n_uav, n_user, n_slot, capacity):
    s = Scenario().replace(
        uav={"count": n_uav, "tasks_per_slot_max": capacity},
        users={"count": n_user, "task_probability": 0.8},
        time={"n_slots": n_slot, "horizon_s": 2.0 * n_slot},
        solver={"outer_iterations_max": 4, "sca_iterations_max": 3},
    )
    inst = generate_instance(s, seed)
    r = plan_jtoratc(s, inst)
    if r.status is Status.INFEASIBLE:
        assert r.reason  # short loops may not fit the area: a status, never an exception
        return
    report = check_constraints(s, inst, r.decisions)
    assert report.ok, [str(v) for v in report.violations]
    assert np.all(np.diff(r.objective_history) <= 1e-12)


def test_rate_tangent_is_a_global_lower_bound():
    s = Scenario()
    rng = np.random.default_rng(0)
    H = s.uav.altitude_m
    for z_r in rng.uniform(H**2, 3000.0**2, 20):
        p = los_probability(np.sqrt(z_r), H, s.channel)
        tan = rate_tangent(np.array(z_r), s)
        z = rng.uniform(H**2, 4000.0**2, 500)
        # The rate with p_LoS frozen at p, as the SCA step assumes.
        d = np.sqrt(z)
        from planner.model import pathloss_linear
        gain = p / pathloss_linear(d, s.channel.pathloss_exp_los, s.channel) + (1 - p) / pathloss_linear(d, s.channel.pathloss_exp_nlos, s.channel)
        true_rate = rate_bps(gain, s)
        assert np.all(tan.c0 + tan.c1 * z <= true_rate * (1 + 1e-12))
        assert np.isclose(tan.c0 + tan.c1 * z_r, float(rate_bps(channel_gain(np.sqrt(z_r), H, s.channel), s)), rtol=1e-12)


def test_induced_power_and_linearised_bounds_hold_everywhere():
    rng = np.random.default_rng(1)
    v0 = Scenario().propulsion.induced_velocity_m_s
    v_r = rng.normal(0, 25, (200, 2))
    y_r = induced_y(np.linalg.norm(v_r, axis=1), v0)
    v = rng.normal(0, 40, (200, 2))
    y = rng.uniform(0.01, 2, 200)
    assert np.all(induced_bound(y, v, y_r, v_r, v0) <= y**2 + np.sum(v * v, axis=1) / v0**2 + 1e-12)
    # V_min and separation linearisations are inner approximations: ‖x‖ ≥ x_rᵀx/‖x_r‖, ‖x‖² ≥ 2x_rᵀx − ‖x_r‖².
    x_r, x = rng.normal(0, 30, (200, 2)), rng.normal(0, 30, (200, 2))
    assert np.all(np.linalg.norm(x, axis=1) >= np.sum(x_r * x, axis=1) / np.linalg.norm(x_r, axis=1) - 1e-12)
    assert np.all(np.sum(x * x, axis=1) >= 2 * np.sum(x_r * x, axis=1) - np.sum(x_r * x_r, axis=1) - 1e-9)
    # And the induced-power slack is exact at the linearisation point.
    assert np.allclose(y_r**2 + np.sum(v_r * v_r, axis=1) / v0**2, 1 / y_r**2)


@pytest.mark.parametrize(
    "changes, fragment",
    [
        ({"area": {"size_x_m": 300.0, "size_y_m": 300.0}, "uav": {"start_pos_m": [[100.0, 100.0], [200.0, 200.0]]}}, "does not fit"),
        ({"uav": {"speed_min_m_s": 20.0, "accel_max_m_s2": 0.01, "start_pos_m": [[800.0, 1200.0], [2000.0, 1000.0]]}}, "a_max"),
    ],
)
def test_infeasible_scenarios_give_a_status(changes, fragment):
    s = Scenario().replace(**changes)
    r = plan_jtoratc(s, generate_instance(s, 0))
    assert r.status is Status.INFEASIBLE and fragment in r.reason
    assert plan_local(s, generate_instance(s, 0)).status is Status.INFEASIBLE


def test_cli_plan_writes_history_and_progress(tmp_path, capsys):
    from mecflight.cli import main
    from planner.plan import read_plan

    out = tmp_path / "p.json"
    assert main(["plan", "--method", "jtoratc", "-o", str(out)]) == 0
    assert "outer iteration 1" in capsys.readouterr().err
    plan = read_plan(out)
    assert plan.method == "jtoratc" and len(plan.history["objective"]) == plan.history["outer_iterations"] + 1
    assert plan.history["timings"]["solver_s"] > 0
    assert main(["evaluate", str(out)]) == 0
