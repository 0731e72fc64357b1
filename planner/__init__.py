"""Numerics of multi-UAV MEC planning: scenario, model, constraints, JTORATC and baselines.

Only this package imports cvxpy, OSQP and Clarabel; it never does network IO.
"""

from planner.constraints import ConstraintReport, Violation, check_constraints
from planner.errors import InputError
from planner.instance import Instance, generate_instance
from planner.methods import METHODS, run_method
from planner.model import Decisions, Evaluation, Metrics, evaluate, propulsion_power_w
from planner.plan import SCHEMA, Plan, read_plan, write_plan
from planner.result import PlanResult, Status, Timings
from planner.scenario import Scenario, load_scenario, scenario_from_dict

__all__ = [
    "METHODS",
    "SCHEMA",
    "ConstraintReport",
    "Decisions",
    "Evaluation",
    "InputError",
    "Instance",
    "Metrics",
    "Plan",
    "PlanResult",
    "Scenario",
    "Status",
    "Timings",
    "Violation",
    "check_constraints",
    "evaluate",
    "generate_instance",
    "load_scenario",
    "propulsion_power_w",
    "read_plan",
    "run_method",
    "scenario_from_dict",
    "write_plan",
]
