"""One method protocol: every method takes the same arguments; library errors name parameters, the CLI flags."""

import inspect

import pytest

from mecflight.cli import main
from planner.errors import InputError
from planner.instance import generate_instance
from planner.methods import METHODS, run_method
from planner.scenario import Scenario

TINY = Scenario().replace(users={"count": 3}, time={"n_slots": 20, "horizon_s": 40.0},
                          solver={"outer_iterations_max": 1, "sca_iterations_max": 1})


@pytest.mark.parametrize("name", sorted(METHODS))
def test_every_method_has_the_one_signature(name):
    params = inspect.signature(METHODS[name]).parameters
    assert list(params)[:4] == ["scenario", "instance", "offloading", "progress"], name
    assert params["offloading"].default is None and params["progress"].default is None
    seen = []
    result = run_method(name, TINY, generate_instance(TINY, 0), progress=lambda k, rho: seen.append((k, rho)))
    assert result.status.has_plan
    assert len(seen) == result.outer_iterations  # local: no iteration, no call


def test_library_errors_name_parameters_and_the_cli_names_flags(tmp_path, capsys):
    with pytest.raises(InputError) as info:
        run_method("local", TINY, generate_instance(TINY, 0), offloading="exact")
    assert str(info.value).startswith("offloading: exact:")
    with pytest.raises(InputError) as info:
        run_method("nope", TINY, generate_instance(TINY, 0))
    assert str(info.value).startswith("method: nope: unknown method")
    assert main(["plan", "--method", "local", "--offloading", "exact", "-o", str(tmp_path / "p.json")]) == 2
    assert capsys.readouterr().err.startswith("--offloading: exact: local offloads nothing")
