"""Fuzzed scenario TOML and tampered plan JSON: a clean InputError or a valid object, never anything else."""

import json

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.errors import InputError
from planner.instance import generate_instance
from planner.local import plan_local
from planner.plan import Plan, plan_from_dict
from planner.scenario import Scenario, scenario_from_dict

_SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8), st.lists(st.floats(-1e4, 1e4), max_size=3),
    st.lists(st.lists(st.floats(-1e4, 1e4), max_size=3), max_size=3),
)
_DEFAULT = Scenario().to_dict()
_KEYS = [(section, key) for section, table in _DEFAULT.items() for key in table]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(changes=st.lists(st.tuples(st.sampled_from(_KEYS + [("uav", "bogus"), ("nosuch", "x")]), _SCALARS), max_size=4))
def test_fuzzed_scenarios_load_or_fail_cleanly(changes):
    data = json.loads(json.dumps(_DEFAULT))
    for (section, key), value in changes:
        data.setdefault(section, {})[key] = value
    try:
        s = scenario_from_dict(data, source="fuzz.toml")
    except InputError as exc:
        assert str(exc).startswith("fuzz.toml") and "\n" not in str(exc)
    else:
        assert isinstance(s, Scenario)


_PLAN = Plan.from_result(Scenario(), generate_instance(Scenario(), 0), plan_local(Scenario(), generate_instance(Scenario(), 0))).to_dict()


def _paths(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list) and node:
        for i in {0, len(node) - 1}:
            yield prefix + (i,)
            yield from _paths(node[i], prefix + (i,))


_PATHS = sorted(set(_paths(_PLAN)), key=str)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(edits=st.lists(st.tuples(st.sampled_from(_PATHS), _SCALARS, st.booleans()), min_size=1, max_size=3))
def test_tampered_plans_load_or_fail_cleanly(edits):
    data = json.loads(json.dumps(_PLAN))
    for path, value, delete in edits:
        node = data
        try:
            for key in path[:-1]:
                node = node[key]
            if delete and isinstance(node, dict):
                node.pop(path[-1], None)
            else:
                node[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue
    try:
        plan = plan_from_dict(data, source="fuzz.json")
    except InputError as exc:
        assert str(exc).startswith("fuzz.json") and "\n" not in str(exc)
    else:
        assert isinstance(plan, Plan)
