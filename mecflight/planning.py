"""Typed jobs behind the CLI: each takes plain values and returns results."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from planner.constraints import ConstraintReport, check_constraints
from planner.errors import InputError
from planner.exact import MAX_EXACT_USERS
from planner.instance import generate_instance
from planner.methods import DEFAULT_METHOD, run_method
from planner.model import Metrics, evaluate
from planner.plan import Plan, read_plan
from planner.result import PlanResult
from planner.scenario import Scenario, load_scenario

__all__ = ["PlanFailed", "PlanCheck", "check_plan", "check_seed", "make_plan", "plan"]


def check_seed(seed: Any, source: str = "seed") -> int:
    """``seed`` as an int if it is a whole number ≥ 0 (what numpy's generator takes); InputError otherwise."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise InputError(source, repr(seed), "expected a whole number")
    if seed < 0:
        raise InputError(source, str(seed), "must be at least 0")
    return int(seed)


class PlanFailed(Exception):
    """A method ran but gave no plan (infeasible, solver failure)."""

    def __init__(self, result: PlanResult) -> None:
        self.result = result
        super().__init__(f"{result.method}: {result.status.value}: {result.reason}")


def plan(
    scenario: Scenario | str | Path | None = None,
    method: str = DEFAULT_METHOD,
    seed: int = 0,
    *,
    progress: Callable[[int, float], None] | None = None,
    **options: Any,
) -> Plan:
    """Draw the instance for ``seed`` and plan it with ``method`` (``mecflight plan`` calls this).

    ``scenario`` is a Scenario, a TOML path, or None for the embedded default; ``options`` go to
    the method (``offloading=``), except ``solver=``, which is recorded in the plan's scenario so
    the plan says how it was made. Raises :class:`PlanFailed` when the method gives no plan.
    """
    seed = check_seed(seed)
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if options.get("offloading") == "exact" and scenario.users.count > MAX_EXACT_USERS:
        raise InputError("offloading", "exact", f"covers at most {MAX_EXACT_USERS} users (2^users subsets per slot), "
                                                f"the scenario has {scenario.users.count}; use search or auto")
    solver = options.pop("solver", None)
    if solver is not None:
        scenario = scenario.replace(solver={"backend": solver})
    instance = generate_instance(scenario, seed)
    if progress is not None:
        options["progress"] = progress
    result = run_method(method, scenario, instance, **options)
    if not result.status.has_plan:
        raise PlanFailed(result)
    return Plan.from_result(scenario, instance, result)


def make_plan(scenario: Scenario | str | Path | None = None, method: str = "local", seed: int = 0,
              progress: Callable[[int, float], None] | None = None, **options: Any) -> Plan:
    """Deprecated alias of :func:`plan` (whose default method is the paper's, not ``local``)."""
    warnings.warn("mecflight.planning.make_plan is deprecated; use mecflight.planning.plan", DeprecationWarning,
                  stacklevel=2)
    return plan(scenario, method, seed, progress=progress, **options)


@dataclass(frozen=True)
class PlanCheck:
    plan: Plan
    recomputed: Metrics
    constraints: ConstraintReport
    metrics_match: bool  # the stored metrics equal what the plan's decisions give


def check_plan(plan: Plan | str | Path) -> PlanCheck:
    """Re-compute a plan's metrics from its own scenario and decisions and check every constraint."""
    if not isinstance(plan, Plan):
        plan = read_plan(plan)
    try:
        report = check_constraints(plan.scenario, plan.instance, plan.decisions)
    except ValueError as exc:
        raise InputError("plan", "trajectory", str(exc)) from None
    metrics = evaluate(plan.scenario, plan.instance, plan.decisions).metrics
    stored, fresh = plan.metrics.to_dict(), metrics.to_dict()
    match = all(abs(stored[k] - fresh[k]) <= 1e-9 * max(1.0, abs(fresh[k])) for k in fresh)
    return PlanCheck(plan, metrics, report, match)
