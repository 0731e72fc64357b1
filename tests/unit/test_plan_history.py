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
