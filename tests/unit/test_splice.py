"""Splicing a replanned trajectory onto the setpoints (mecflight/splice.py) and the remaining-horizon replan."""

from __future__ import annotations

import numpy as np
import pytest

from planner.constraints import check_constraints
from planner.scenario import Scenario

from mecflight.planning import plan as plan_mission
from mecflight.replan import merge, remaining_problem, replan_remaining
from mecflight.setpoints import Phase, generate_setpoints
from mecflight.splice import SpliceFailed, apply_splice, min_separation_m, splice_uav


@pytest.fixture(scope="module")
def plan():
    return plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}), "jtoratc", 0)


def _copy(sp):
    from dataclasses import replace
    return replace(sp, pos_m=sp.pos_m.copy(), vel_m_s=sp.vel_m_s.copy(), acc_m_s2=sp.acc_m_s2.copy(),
                   phase=sp.phase.copy())


def test_remaining_problem_warm_start_is_feasible_and_ends_at_q_f(plan):
    first = 8
    start = plan.decisions.pos_m[:, first]
    sub, inst, warm = remaining_problem(plan, plan.decisions, first, start, [0, 1], plan.instance.deadline_s)
    assert sub.time.n_slots == 12 and sub.uav.end_pos_m == tuple(map(tuple, plan.decisions.pos_m[:, -1]))
    assert check_constraints(sub, inst, warm).ok
    shifted = start + np.array([[30.0, -20.0], [0.0, 0.0]])
    _, _, warm2 = remaining_problem(plan, plan.decisions, first, shifted, [0, 1], plan.instance.deadline_s)
    assert np.allclose(warm2.pos_m[:, 0], shifted) and np.allclose(warm2.pos_m[:, -1], plan.decisions.pos_m[:, -1])
    dt = sub.time.slot_s  # the blend keeps the dynamics (1a, 1b) exact
    assert np.allclose(warm2.pos_m[:, 1:], warm2.pos_m[:, :-1] + warm2.vel_m_s[:, :-1] * dt
                       + 0.5 * warm2.acc_m_s2[:, :-1] * dt**2)


def test_a_survivor_replan_lowers_rho_and_splices_continuously_within_the_speed_band(plan):
    first = 8
    out = replan_remaining(plan, plan.decisions, first, plan.decisions.pos_m[[0], first], [0],
                           plan.instance.deadline_s)
    assert out.decisions is not None and out.rho_after < out.rho_before  # UAV 1's users now UAV 0's
    sp = generate_setpoints(plan)
    new = _copy(sp)
    k_from = int(np.ceil((sp.mission_start_s + (first - 1.5) * sp.slot_s) * sp.rate_hz))
    x = splice_uav(new, plan.scenario, 0, k_from, first, out.decisions.pos_m[0], out.decisions.vel_m_s[0],
                   out.decisions.acc_m_s2[0])
    apply_splice(new, x)
    assert np.array_equal(new.pos_m[0, :k_from], sp.pos_m[0, :k_from])  # the past is untouched
    step = np.linalg.norm(np.diff(new.pos_m[0], axis=0), axis=1)  # continuous: no jump at the junction
    assert step.max() <= (plan.scenario.uav.speed_max_m_s + 1) / sp.rate_hz + 1e-6
    dv = np.linalg.norm(np.diff(new.vel_m_s[0], axis=0), axis=1)
    # ruckig's limits are per axis (as the setpoints'): at most sqrt(2)·a_max in the plane
    assert dv.max() <= np.sqrt(2) * plan.scenario.uav.accel_max_m_s2 / sp.rate_hz * 1.001 + 1e-9
    tol = plan.scenario.flight.speed_tolerance_m_s
    mission = new.phase[0] == Phase.MISSION
    speed = np.hypot(new.vel_m_s[0, mission, 0], new.vel_m_s[0, mission, 1])
    assert speed.min() >= plan.scenario.uav.speed_min_m_s - tol - 1e-6
    assert speed.max() <= plan.scenario.uav.speed_max_m_s + tol + 1e-6
    assert x.speed_min_m_s >= plan.scenario.uav.speed_min_m_s - tol - 1e-6
    # it follows the new plan at the slot boundaries after the junction, and ends at rest
    for n in range(x.junction, plan.scenario.time.n_slots):
        k = int(round((sp.mission_start_s + n * sp.slot_s) * sp.rate_hz))
        assert np.allclose(new.pos_m[0, k, :2], out.decisions.pos_m[0, n - first], atol=1e-6)
    assert np.allclose(new.vel_m_s[0, -1], 0.0, atol=1e-9)
    merged = merge(plan.decisions, first, [0], out.decisions)
    assert not merged.offload[first:, :, 1].any() and np.array_equal(merged.pos_m[1], plan.decisions.pos_m[1])
    assert min_separation_m(new, [0, 1], k_from) > 0


def test_a_splice_with_no_time_left_for_the_stop_is_refused(plan):
    sp = _copy(generate_setpoints(plan))
    d = plan.decisions
    n = plan.scenario.time.n_slots
    k_from = int(np.ceil((sp.mission_start_s + (n - 4) * sp.slot_s) * sp.rate_hz))
    fast = d.vel_m_s[0, n - 3:] * 3.0  # arriving at 60 m/s: the stop takes longer than the timeline has left
    with pytest.raises(SpliceFailed):
        splice_uav(sp, plan.scenario, 0, k_from, n - 3, d.pos_m[0, n - 3:], fast, d.acc_m_s2[0, n - 3:])
