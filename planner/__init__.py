"""Numerics of multi-UAV MEC planning: scenario, model, constraints, JTORATC and baselines.

Only this package imports cvxpy, OSQP and Clarabel; it never does network IO.

The names below are bound on first use, so ``import planner.scenario`` (as the CLI does to
read a file) costs the scenario module, not every method and solver with it.
"""

from __future__ import annotations

import importlib
from typing import Any

# public name -> (module, attribute)
_API = {
    "ConstraintReport": ("planner.constraints", "ConstraintReport"),
    "Violation": ("planner.constraints", "Violation"),
    "check_constraints": ("planner.constraints", "check_constraints"),
    "InputError": ("planner.errors", "InputError"),
    "Instance": ("planner.instance", "Instance"),
    "generate_instance": ("planner.instance", "generate_instance"),
    "METHODS": ("planner.methods", "METHODS"),
    "run_method": ("planner.methods", "run_method"),
    "Decisions": ("planner.model", "Decisions"),
    "Evaluation": ("planner.model", "Evaluation"),
    "Metrics": ("planner.model", "Metrics"),
    "evaluate": ("planner.model", "evaluate"),
    "propulsion_power_w": ("planner.model", "propulsion_power_w"),
    "SCHEMA": ("planner.plan", "SCHEMA"),
    "Plan": ("planner.plan", "Plan"),
    "read_plan": ("planner.plan", "read_plan"),
    "write_plan": ("planner.plan", "write_plan"),
    "PlanResult": ("planner.result", "PlanResult"),
    "Status": ("planner.result", "Status"),
    "Timings": ("planner.result", "Timings"),
    "Scenario": ("planner.scenario", "Scenario"),
    "load_scenario": ("planner.scenario", "load_scenario"),
    "scenario_from_dict": ("planner.scenario", "scenario_from_dict"),
}

__all__ = sorted(_API)


def __getattr__(name: str) -> Any:
    try:
        module, attribute = _API[name]
    except KeyError:
        raise AttributeError(f"module 'planner' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
