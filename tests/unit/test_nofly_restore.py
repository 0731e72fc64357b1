"""The feasibility phase (planner.restore) and examples/nofly.toml: zones across the zone-free routes, which no
reference loop clears, planned Solved and clear."""

from pathlib import Path

import numpy as np
import pytest

from planner.constraints import check_constraints
from planner.instance import generate_instance
from planner.jtoratc import plan_jtoratc
from planner.keepout import segment_clearance_m
from planner.model import Decisions
from planner.reference import reference_loop
from planner.restore import RestoreStatus, hull_shortfall_m, restore_clearance
from planner.result import Status
from planner.scenario import Scenario, load_scenario
from planner.trajectory import StepStatus

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "nofly.toml"
Q_FAMILIES = ("speed_max", "speed_min", "accel_max", "accel_jump", "dynamics", "slot_distance", "separation",
              "periodic", "area", "no_fly")


@pytest.fixture(scope="module")
def example():
    return load_scenario(EXAMPLE)


def _decisions(scenario, loop):
    shape = (scenario.time.n_slots, scenario.users.count, scenario.uav.count)
    return Decisions(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, np.zeros(shape, dtype=bool), np.zeros(shape))


def test_the_example_zones_sit_across_the_zone_free_routes(example):
    free = reference_loop(Scenario())  # the zone-free plan's start; its SCA moves it less than 3 m
    circle, strip = example.no_fly
    assert circle.center_m is not None and len(strip.polygon_m) == 4
    depth = [segment_clearance_m(z, free.pos_m[:, :-1], free.pos_m[:, 1:]).min(axis=1) for z in example.no_fly]
    assert depth[0][0] < -100 and depth[1][0] < -30 and depth[1][1] < -30  # deep inside, not grazing
    assert example.replace(no_fly=[]) == Scenario()  # otherwise the default scenario


def test_no_reference_loop_clears_them_so_the_phase_moves_the_zone_free_one(example):
    loop = reference_loop(example)
    assert loop.restored is not None and loop.restored.status is RestoreStatus.CLEAR
    history = loop.restored.history_m
    assert history[0] > 100 and history[-1] <= 0 and list(history) == sorted(history, reverse=True)
    assert hull_shortfall_m(example, loop.pos_m, loop.vel_m_s)[0] <= 0
    report = check_constraints(example, generate_instance(example, 0), _decisions(example, loop))
    bad = [v for v in report.violations if v.family in Q_FAMILIES]
    assert not bad and report.clearance.clearance_m >= report.clearance.margin_m, bad


def test_a_loop_that_already_keeps_out_is_returned_unchanged(example):
    loop = reference_loop(example)
    again = restore_clearance(example, loop.pos_m, loop.vel_m_s, loop.acc_m_s2)
    assert again.status is RestoreStatus.CLEAR and again.steps == 0 and np.array_equal(again.pos_m, loop.pos_m)


def test_a_step_budget_it_cannot_finish_in_is_reported_as_such(example):
    free = reference_loop(Scenario())
    out = restore_clearance(example, free.pos_m, free.vel_m_s, free.acc_m_s2, steps=1)
    assert out.status is RestoreStatus.ITERATION_LIMIT and out.steps == 1 and 0 < out.shortfall_m < out.history_m[0]


def test_the_example_plans_solved_and_clear(example):
    inst = generate_instance(example, 0)
    plan = plan_jtoratc(example, inst)
    assert plan.status is Status.CONVERGED, plan.reason
    assert all(s == StepStatus.SOLVED.value for s in plan.sca_status), plan.sca_status
    report = check_constraints(example, inst, plan.decisions)
    assert report.ok, report.violations
    assert report.clearance.clearance_m >= report.clearance.margin_m - 1e-3
    free = plan_jtoratc(Scenario(), inst)
    assert abs(plan.metrics.objective / free.metrics.objective - 1) < 0.01


def test_a_corridor_too_narrow_for_any_loop_is_infeasible_and_says_why():
    # UAV 0 between two strips 60 m apart: no loop at V_min turns inside that (its turn diameter is ~160 m)
    s = Scenario().replace(no_fly=[{"polygon_m": [[0, 1230], [1600, 1230], [1600, 1400], [0, 1400]]},
                                   {"polygon_m": [[0, 1000], [1600, 1000], [1600, 1170], [0, 1170]]}])
    plan = plan_jtoratc(s, generate_instance(s, 0))
    assert plan.status is Status.INFEASIBLE
    assert "clear of the no-fly zones, and moving the zone-free loop out of them ended stalled" in plan.reason
