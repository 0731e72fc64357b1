"""What every planning method returns: a typed result with an Enum status."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from planner.model import Decisions, Metrics

__all__ = ["PlanResult", "Status", "Timings"]


class Status(enum.Enum):
    CONVERGED = "converged"  # |Δρ|/|ρ| ≤ ε (or a closed-form method)
    ITERATION_LIMIT = "iteration_limit"  # stopped at the cap; the plan is still feasible
    INFEASIBLE = "infeasible"  # no plan; ``reason`` says why
    SOLVER_FAILED = "solver_failed"  # a convex solve failed at the start; ``reason`` says how

    @property
    def has_plan(self) -> bool:
        return self in (Status.CONVERGED, Status.ITERATION_LIMIT)


@dataclass(frozen=True)
class Timings:
    wall_s: float = 0.0
    solver_s: float = 0.0  # the solvers' own reported solve time, summed


@dataclass(frozen=True, eq=False)
class PlanResult:
    status: Status
    method: str
    decisions: Decisions | None
    metrics: Metrics | None
    objective_history: tuple[float, ...] = ()  # ρ after each outer iteration (index 0: the start)
    timings: Timings = Timings()
    outer_iterations: int = 0
    sca_iterations: int = 0
    sca_status: tuple[str, ...] = ()  # each SCA convex solve's status ("solved", "almost_solved", "failed")
    reason: str = ""
    details: dict = field(default_factory=dict)  # method-specific, JSON-safe (e.g. rounding violation Δ)
