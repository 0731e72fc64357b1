"""The plan's history records every SCA solve's status; plans without it still read."""

import json

import pytest

from planner.errors import InputError
from planner.instance import generate_instance
from planner.jtoratc import plan_jtoratc
from planner.plan import Plan, read_plan, write_plan
from planner.scenario import Scenario

SMALL = Scenario().replace(users={"count": 4}, time={"n_slots": 20, "horizon_s": 40.0})


@pytest.fixture(scope="module")
def plan():
    inst = generate_instance(SMALL, 5)
    return Plan.from_result(SMALL, inst, plan_jtoratc(SMALL, inst))


def test_history_holds_one_status_per_sca_solve(plan, tmp_path):
    statuses = plan.history["sca_status"]
    assert len(statuses) == plan.history["sca_iterations"] > 0
    assert set(statuses) <= {"solved", "almost_solved", "failed"}
    assert statuses[0] == "solved"
    path = tmp_path / "p.json"
    write_plan(plan, path)
    assert read_plan(path).history["sca_status"] == statuses


def test_a_plan_written_before_the_status_reads(plan, tmp_path):
    data = plan.to_dict()
    del data["history"]["sca_status"]
    path = tmp_path / "old.json"
    path.write_text(json.dumps(data))
    assert "sca_status" not in read_plan(path).history


def test_a_bad_status_is_an_input_error(plan, tmp_path):
    data = plan.to_dict()
    data["history"]["sca_status"] = ["solved", "fine"]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match="history.sca_status"):
        read_plan(path)


def test_every_sca_step_at_the_large_size_solves_to_full_accuracy():
    # M 6, U 40, N 100 is where power cones for the propulsion terms left the later steps
    # AlmostSolved (a stalled line search at a gap of ~2e-8); the SOC towers must not.
    large = Scenario.paper().replace(uav={"count": 6}, users={"count": 40},
                                     time={"n_slots": 100, "horizon_s": 100.0})
    result = plan_jtoratc(large, generate_instance(large, 0))
    assert len(result.sca_status) >= 2
    assert set(result.sca_status) == {"solved"}
