"""Registry of planning methods, so front ends can run any of them by name."""

from __future__ import annotations

from typing import Any, Callable, Protocol

from planner.baselines import plan_erjotc, plan_joract, plan_jorapt, plan_mojratc, plan_nojratc, plan_rojratc
from planner.errors import InputError
from planner.instance import Instance
from planner.jtoratc import plan_jtoratc
from planner.local import plan_local
from planner.result import PlanResult
from planner.scenario import Scenario

__all__ = ["METHODS", "Method", "run_method"]

class Method(Protocol):
    """What every planning method is: the scenario and its drawn instance in, a typed result out.

    ``offloading`` picks the P1.1 strategy where a method has a choice (None: its default; a method
    with its own rule refuses any other); ``progress(outer_iteration, objective)`` is called after
    each outer iteration of an iterative method.
    """

    def __call__(self, scenario: Scenario, instance: Instance, offloading: str | None = None,
                 progress: Callable[[int, float], None] | None = None) -> PlanResult: ...



# The paper's method first, then its six baselines (§V-A), then the all-local reference.
METHODS: dict[str, Method] = {
    "jtoratc": plan_jtoratc,
    "rojratc": plan_rojratc,
    "nojratc": plan_nojratc,
    "mojratc": plan_mojratc,
    "erjotc": plan_erjotc,
    "joract": plan_joract,
    "jorapt": plan_jorapt,
    "local": plan_local,
}


def run_method(name: str, scenario: Scenario, instance: Instance, **options: Any) -> PlanResult:
    try:
        method = METHODS[name]
    except KeyError:
        raise InputError("method", name, f"unknown method (known: {', '.join(METHODS)})") from None
    return method(scenario, instance, **options)
