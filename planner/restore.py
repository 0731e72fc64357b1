"""The feasibility phase: a start trajectory moved out of the no-fly zones (docs/design.md §5.4).

The SCA step (planner.trajectory) starts from a feasible trajectory: its keep-out rows are linearised at
the current point and only accept steps that keep out. When no reference loop clears the zones
(planner.reference searches every direction and lap count), the zone-free loop is moved out first by the
standard SCA restoration step: the same convex step with every other row unchanged (dynamics, speeds,
accelerations, separation, area: the start loop satisfies them, so every step's problem is feasible), a
slack r ≥ 0 on each keep-out row and the objective Σ r (plus a small pull towards the current point that
keeps the rest of the loop in place). The rows are inner approximations: a point that satisfies a row
with slack r is at most r inside the zone's grown boundary, so the summed true shortfall never grows
from one step to the next (the current point is feasible for the step with its own shortfalls as slacks); the phase ends as soon as it is below zero, asking ``buffer_m`` more
clearance than the margin so that solver round-off cannot leave the result a millimetre inside.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from planner.instance import Instance
from planner.keepout import hull_rows
from planner.model import Decisions
from planner.scenario import Scenario
from planner.solvers import conic_backend, solve_conic
from planner.trajectory import step_problem, unpack_step

__all__ = ["RestoreResult", "RestoreStatus", "hull_shortfall_m", "restore_clearance"]


class RestoreStatus(enum.Enum):
    CLEAR = "clear"  # every slot's hull keeps every zone's margin
    STALLED = "stalled"  # a step no longer lowered the shortfall
    ITERATION_LIMIT = "iteration_limit"
    SOLVER_FAILED = "solver_failed"


@dataclass(frozen=True, eq=False)
class RestoreResult:
    """pos_m, vel_m_s, acc_m_s2: (M, N, 2), the last iterate; shortfall_m: how far its worst slot hull is
    inside a zone's margin (≤ 0: clear); history_m: that shortfall before each step and after the last."""

    status: RestoreStatus
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    shortfall_m: float
    steps: int
    solve_s: float
    history_m: tuple[float, ...]


def hull_shortfall_m(scenario: Scenario, pos_m: np.ndarray, vel_m_s: np.ndarray) -> tuple[float, float]:
    """How far the SCA's keep-out rows at their own point are missed (m): the largest shortfall over zones, UAVs
    and slots (> 0 when a slot's hull q[n], q[n+1], q[n] + v[n]·dt/2 comes inside a zone's margin; −inf without
    zones) and the sum of the positive ones (the phase's objective, which no step raises)."""
    worst, total = -np.inf, 0.0
    for zone in scenario.no_fly:
        short = -hull_rows(zone, pos_m, vel_m_s, scenario.time.slot_s)[2]
        worst, total = max(worst, float(short.max())), total + float(np.maximum(short, 0.0).sum())
    return worst, total


_PROGRESS_M = 1e-2  # a step that lowers the summed shortfall by less has stalled


def _taskless(scenario: Scenario) -> Instance:
    """An instance without users: the phase prices no tasks, so the step states no rate or deadline rows."""
    n = scenario.time.n_slots
    return Instance(seed=0, user_pos_m=np.zeros((0, 2)), task_bits=np.zeros((n, 0)), cycles_per_bit=np.zeros(0),
                    deadline_s=np.zeros(0))


def restore_clearance(scenario: Scenario, pos_m: np.ndarray, vel_m_s: np.ndarray, acc_m_s2: np.ndarray, *,
                      steps: int = 40, trust_m: float | None = None, buffer_m: float = 0.5,
                      backend: str | None = None) -> RestoreResult:
    """Move the trajectory (pos_m, vel_m_s, acc_m_s2: (M, N, 2), satisfying every constraint but the zones)
    out of the scenario's no-fly zones; see the module text. ``trust_m``: the step's box (default the
    scenario's SCA trust region)."""
    pos, vel, acc = (np.array(a, dtype=float) for a in (pos_m, vel_m_s, acc_m_s2))
    trust = trust_m or scenario.solver.trust_region_m
    backend = conic_backend(backend or scenario.solver.backend)
    if backend not in ("clarabel", "scs"):  # the readable cvxpy formulation has no phase of its own
        backend = "clarabel"
    instance = _taskless(scenario)
    shape = (scenario.time.n_slots, 0, scenario.uav.count)
    shortfall, total = hull_shortfall_m(scenario, pos, vel)
    history = [shortfall]
    solve_s, done, status = 0.0, 0, RestoreStatus.ITERATION_LIMIT
    while shortfall > 0 and done < steps:
        d = Decisions(pos, vel, acc, np.zeros(shape, dtype=bool), np.zeros(shape))
        data, idx = step_problem(scenario, instance, d, trust, None, None, restore_m=buffer_m)
        P, q, A, b, n_zero, n_nonneg, soc_dims = data
        sol = solve_conic(P, q, A, b, n_zero=n_zero, n_nonneg=n_nonneg, soc_dims=soc_dims, backend=backend)
        solve_s += sol.solve_s
        done += 1
        if sol.x is None:
            status = RestoreStatus.SOLVER_FAILED
            break
        new = unpack_step(sol.x, idx, d)
        after, total_after = hull_shortfall_m(scenario, new.pos_m, new.vel_m_s)
        if total_after > total - _PROGRESS_M:  # the rows never let the sum grow: only round-off is left
            status = RestoreStatus.STALLED
            break
        pos, vel, acc, shortfall, total = new.pos_m, new.vel_m_s, new.acc_m_s2, after, total_after
        history.append(shortfall)
    if shortfall <= 0:
        status = RestoreStatus.CLEAR
    return RestoreResult(status, pos, vel, acc, shortfall, done, solve_s, tuple(history))
