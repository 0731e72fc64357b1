"""The `local` reference plan: every task on the user's device.

UAVs fly the reference loop of :mod:`planner.reference` (a closed circle at
just above V_min), so this plan is feasible and defines the all-local delay
T_ref that normalises the objective.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from planner.errors import InputError
from planner.instance import Instance
from planner.model import Decisions, evaluate
from planner.reference import Infeasible, reference_loop
from planner.result import PlanResult, Status, Timings
from planner.scenario import Scenario

__all__ = ["plan_local"]


def plan_local(scenario: Scenario, instance: Instance, offloading: str | None = None,
               progress: Callable[[int, float], None] | None = None) -> PlanResult:
    """Every task on its device, the UAVs on the reference loop: one evaluation, no iterations.

    ``offloading`` must be None (nothing is offloaded); ``progress`` is called never, as there is no
    outer iteration — the parameters exist so every method has the one signature of
    :class:`planner.methods.Method`.
    """
    if offloading is not None:
        raise InputError("offloading", offloading, "local offloads nothing")
    start = time.perf_counter()
    try:
        loop = reference_loop(scenario)
    except Infeasible as exc:
        return PlanResult(Status.INFEASIBLE, "local", None, None, reason=exc.reason)
    shape = (scenario.time.n_slots, scenario.users.count, scenario.uav.count)
    decisions = Decisions(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, np.zeros(shape, dtype=bool), np.zeros(shape))
    metrics = evaluate(scenario, instance, decisions).metrics
    return PlanResult(
        Status.CONVERGED, "local", decisions, metrics,
        objective_history=(metrics.objective,),
        timings=Timings(wall_s=time.perf_counter() - start),
        details={"loop_radius_m": loop.radius_m, "loop_speed_m_s": loop.speed_m_s},
    )
