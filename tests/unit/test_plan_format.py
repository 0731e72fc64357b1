"""Plan JSON: exact round trip and validation of tampered files."""

import json

import pytest

from planner.errors import InputError
from planner.instance import generate_instance
from planner.local import plan_local
from planner.plan import Plan, read_plan, write_plan
from planner.scenario import Scenario


@pytest.fixture()
def plan():
    s = Scenario()
    inst = generate_instance(s, 11)
    return Plan.from_result(s, inst, plan_local(s, inst))


def test_round_trip_is_exact(plan, tmp_path):
    path = tmp_path / "p.json"
    write_plan(plan, path)
    text = path.read_text()
    again = read_plan(path)
    assert again.to_json() == text
    assert again.instance == plan.instance
    assert (again.decisions.pos_m == plan.decisions.pos_m).all()


def _tampered(plan, tmp_path, mutate):
    data = plan.to_dict()
    mutate(data)
    path = tmp_path / "t.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError) as info:
        read_plan(path)
    return str(info.value)


def test_wrong_schema(plan, tmp_path):
    assert "schema" in _tampered(plan, tmp_path, lambda d: d.update(schema="other/9"))


def test_wrong_shape(plan, tmp_path):
    msg = _tampered(plan, tmp_path, lambda d: d["trajectory"]["pos_m"].pop())
    assert "trajectory.pos_m" in msg and "shape" in msg


def test_offload_index_out_of_range(plan, tmp_path):
    msg = _tampered(plan, tmp_path, lambda d: d["offload"].append({"slot": 0, "user": 99, "uav": 0, "cpu_hz": 1e8}))
    assert "offload[0].user" in msg


def test_duplicate_offload(plan, tmp_path):
    rec = {"slot": 0, "user": 0, "uav": 0, "cpu_hz": 1e8}
    assert "duplicates" in _tampered(plan, tmp_path, lambda d: d["offload"].extend([rec, dict(rec)]))


def test_missing_key_and_bad_scenario(plan, tmp_path):
    assert "metrics" in _tampered(plan, tmp_path, lambda d: d.pop("metrics"))
    msg = _tampered(plan, tmp_path, lambda d: d["scenario"]["uav"].update(altitude_m=-1))
    assert "uav.altitude_m" in msg


def test_not_json(tmp_path):
    path = tmp_path / "x.json"
    path.write_text("{")
    with pytest.raises(InputError, match="invalid JSON"):
        read_plan(path)
