"""Registry of planning methods, so front ends can run any of them by name."""

from __future__ import annotations

from dataclasses import replace
import importlib
from collections.abc import Iterator, Mapping
from typing import Any, Callable, Protocol

import numpy as np

from planner.errors import InputError
from planner.instance import Instance
from planner.model import evaluate, infeasible_tasks
from planner.result import PlanResult
from planner.scenario import Scenario

__all__ = ["DEFAULT_METHOD", "METHODS", "Method", "run_method"]

class Method(Protocol):
    """What every planning method is: the scenario and its drawn instance in, a typed result out.

    ``offloading`` picks the P1.1 strategy where a method has a choice (None: its default; a method
    with its own rule refuses any other); ``progress(outer_iteration, objective)`` is called after
    each outer iteration of an iterative method.
    """

    def __call__(self, scenario: Scenario, instance: Instance, offloading: str | None = None,
                 progress: Callable[[int, float], None] | None = None) -> PlanResult: ...



# The paper's method first, then its six baselines (§V-A), then the all-local reference.
class _Registry(Mapping[str, Method]):
    """Method name -> the method, its module imported on first use: a front end that only lists or checks
    names (the CLI's parser) does not load every method's solvers."""

    def __init__(self, where: dict[str, tuple[str, str]]) -> None:
        self._where = where

    def __getitem__(self, name: str) -> Method:
        module, attribute = self._where[name]
        return getattr(importlib.import_module(module), attribute)

    def __iter__(self) -> Iterator[str]:
        return iter(self._where)

    def __len__(self) -> int:
        return len(self._where)


METHODS: Mapping[str, Method] = _Registry({
    "jtoratc": ("planner.jtoratc", "plan_jtoratc"),
    "rojratc": ("planner.baselines", "plan_rojratc"),
    "nojratc": ("planner.baselines", "plan_nojratc"),
    "mojratc": ("planner.baselines", "plan_mojratc"),
    "erjotc": ("planner.baselines", "plan_erjotc"),
    "joract": ("planner.baselines", "plan_joract"),
    "jorapt": ("planner.baselines", "plan_jorapt"),
    "local": ("planner.local", "plan_local"),
})

DEFAULT_METHOD = "jtoratc"  # what `plan`, `fly` and `pareto` use when no method is named


def run_method(name: str, scenario: Scenario, instance: Instance, **options: Any) -> PlanResult:
    """Run a method by name. Under ``objective.deadlines = "hard"`` the plan is still made (the
    rest is planned as usual) and ``details["infeasible_tasks"]`` lists, as [slot, user], every task
    that meets its deadline nowhere on the plan's trajectory (:func:`planner.model.infeasible_tasks`);
    ``details["missed_tasks"]`` lists every task the plan misses (those, and any the fleet had no
    room for)."""
    try:
        method = METHODS[name]
    except KeyError:
        raise InputError("method", name, f"unknown method (known: {', '.join(METHODS)})") from None
    result = method(scenario, instance, **options)
    if scenario.objective.deadlines == "hard" and result.decisions is not None:
        listed = infeasible_tasks(scenario, instance, result.decisions.pos_m)
        missed = evaluate(scenario, instance, result.decisions).missed
        result = replace(result, details={**result.details, "infeasible_tasks": listed,
                                          "missed_tasks": [[int(n), int(u)] for n, u in zip(*np.nonzero(missed))]})
    return result
