"""Readable cvxpy formulations of the planner's convex steps: a planner path, and the references the fast paths are tested against.

The planner's fast paths build their data by hand (the SCA step's conic data in
:mod:`planner.trajectory`, the LP in :mod:`planner.offloading`) or solve KKT
conditions directly (:mod:`planner.allocation`): they skip a modelling layer's
compile on every call, which costs more than the solve at the planner's sizes.
These functions state the same problems the way one would write them down, in
physical units. With ``solver.backend = "cvxpy"`` (``mecflight plan --solver cvxpy``)
the planner runs P1.2 (:func:`allocate_cpu_cvxpy`) and every SCA step of P1.3
(:func:`step_cvxpy`) through them, with the same typed results as the fast paths,
so JTORATC's loop is unchanged: this is the place to extend the model — add a
constraint to :func:`sca_problem`'s list, or a term to its objective
(docs/design.md §5). ``tests/unit/test_cvx_reference.py`` checks both paths give
the same optimum.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from planner.allocation import Allocation
from planner.instance import Instance
from planner.keepout import keepout_rows
from planner.model import Decisions, objective_weights
from planner.scenario import Scenario
from planner.solvers import SolveStatus, solve_model
from planner.trajectory import (StepSolution, induced_y, interior_speed_floor, objective_scale,
                                planned_accel_max_m_s2, rate_tangent)

__all__ = ["CvxStep", "ScaProblem", "allocate_cpu_cvxpy", "kkt_allocation_cvxpy", "lp_relaxation_cvxpy", "sca_problem",
           "sca_step_cvxpy", "step_cvxpy"]

_MBIT = 1e6
_TIGHT = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12}  # Clarabel's settings, for P1.2


@dataclass(frozen=True, eq=False)
class CvxStep:
    """The step's trajectory (pos_m, vel_m_s: (n_uav, n_slot, 2); acc_m_s2: (n_uav, n_slot − 1, 2)),
    its optimal objective (the same scaled surrogate as :func:`planner.trajectory.solve_step`) and
    cvxpy's status string."""

    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    objective: float
    status: str


@dataclass(frozen=True, eq=False)
class ScaProblem:
    """One SCA step as a cvxpy problem: positions q (hm), velocities v (m/s), accelerations a (m/s²),
    one (n_slot, 2) or (n_slot − 1, 2) variable per UAV; ``L`` the metres per position unit."""

    problem: cp.Problem
    q: list
    v: list
    a: list
    L: float = 100.0


def sca_problem(scenario: Scenario, instance: Instance, d: Decisions, trust_m: float) -> ScaProblem:
    """One SCA step of P1.3 at the point d with A and F fixed (see :mod:`planner.trajectory`).

    (numpy array * cvxpy expression is a matrix product in cvxpy, hence cp.multiply throughout.)
    """
    uav, prop, dt = scenario.uav, scenario.propulsion, scenario.time.slot_s
    M, N, H = uav.count, scenario.time.n_slots, uav.altitude_m
    w = objective_weights(scenario, instance)
    v0 = prop.induced_velocity_m_s
    q_r, v_r = d.pos_m, d.vel_m_s
    speed_r = np.linalg.norm(v_r, axis=2)
    c = np.asarray(scenario.wind.vector_m_s)  # the forecast wind: propulsion at the airspeed v − c
    air_r = v_r - c
    air_speed_r = np.linalg.norm(air_r, axis=2)
    y_r = induced_y(air_speed_r, v0)

    L = 100.0  # positions in hectometres (and distances² in hm²) keep the problem well scaled
    q = [cp.Variable((N, 2)) for _ in range(M)]  # hm
    v = [cp.Variable((N, 2)) for _ in range(M)]  # m/s
    a = [cp.Variable((N - 1, 2)) for _ in range(M)]  # m/s²
    y = cp.Variable((M, N), pos=True)  # induced-power factor, P_i·y
    speed = cp.Variable((M, N), nonneg=True)  # ‖v‖ epigraph
    air = cp.Variable((M, N), nonneg=True)  # ‖v − c‖ epigraph
    cube = cp.Variable((M, N), nonneg=True)  # ‖v − c‖³ epigraph, in (10 m/s)³ (keeps the cone ~1, as the fast step does)
    cons = []
    size = np.array([scenario.area.size_x_m, scenario.area.size_y_m])
    start = np.asarray(uav.start_pos_m, dtype=float)
    end = np.asarray(uav.end_pos_m or uav.start_pos_m, dtype=float)  # q_F (the start unless set)
    jump = 0.5 * uav.jerk_max_m_s3 * dt
    for m in range(M):
        cons += [
            q[m][1:] == q[m][:-1] + (dt * v[m][:-1] + 0.5 * dt**2 * a[m]) / L,  # (1a)
            v[m][1:] == v[m][:-1] + dt * a[m],  # (1b)
            q[m][0] == start[m] / L, q[m][N - 1] == end[m] / L,  # from q_I to q_F
            q[m] >= np.maximum(0.0, q_r[m] - trust_m) / L, q[m] <= np.minimum(size, q_r[m] + trust_m) / L,
            cp.norm(v[m], 2, axis=1) <= speed[m],
            cp.norm(v[m] - c[None, :], 2, axis=1) <= air[m],
            cp.norm(a[m], 2, axis=1) <= planned_accel_max_m_s2(scenario),
            cp.norm(q[m][1:] - q[m][:-1], 2, axis=1) <= uav.speed_max_m_s * dt / L,
        ]
        if jump < 2 * uav.accel_max_m_s2 and N > 2:
            cons.append(cp.norm(a[m][1:] - a[m][:-1], 2, axis=1) <= jump)
        if uav.speed_min_m_s > 0:  # ‖v‖ ≥ V_min, linearised: v_rᵀv/‖v_r‖ ≥ V_min
            unit = v_r[m] / np.maximum(speed_r[m], 1e-9)[:, None]
            cons.append(cp.sum(cp.multiply(unit, v[m]), axis=1) >= uav.speed_min_m_s)
            floor, fractions = interior_speed_floor(scenario)
            for s in fractions:  # inside each slot: (1 − s)·v[n] + s·v[n+1] ≥ the floor, linearised the same way
                v_in = (1 - s) * v_r[m][:-1] + s * v_r[m][1:]
                unit = v_in / np.maximum(np.linalg.norm(v_in, axis=1), 1e-9)[:, None]
                cons.append(cp.sum(cp.multiply(unit, (1 - s) * v[m][:-1] + s * v[m][1:]), axis=1) >= floor)
        # y⁻² ≤ y² + ‖v − c‖²/v0², the right side linearised at (y_r, v_r − c).
        lin = (y_r[m] ** 2 + cp.multiply(2 * y_r[m], y[m] - y_r[m])
               + (2 * cp.sum(cp.multiply(air_r[m], v[m] - c[None, :]), axis=1) - air_speed_r[m] ** 2) / v0**2)
        cons += [cp.power(y[m], -2) <= lin, cp.power(air[m] / 10.0, 3) <= cube[m]]
    cons.append(speed <= uav.speed_max_m_s)
    for i in range(M):  # separation ‖q_i − q_j‖ ≥ D_min, linearised (an inner approximation)
        for j in range(i + 1, M):
            delta = (q_r[i] - q_r[j]) / L
            cons.append(2 * cp.sum(cp.multiply(delta, q[i] - q[j]), axis=1) - np.sum(delta**2, axis=1)
                        >= (uav.separation_min_m / L) ** 2)
    # No-fly zones (planner.keepout): per zone, UAV and slot a half-plane uᵀx ≥ β holding the slot's hull,
    # q[n], q[n+1] and q[n] + v[n]·dt/2 (every row here; the fast path leaves out those that cannot bind).
    ko = keepout_rows(scenario.no_fly, q_r, v_r, dt)
    for m in range(M):
        mine = ko.uav == m
        if mine.any():
            n, u, beta = ko.slot[mine], ko.unit[mine], ko.beta[mine]
            for x in (q[m][n] * L, q[m][n + 1] * L, q[m][n] * L + 0.5 * dt * v[m][n]):
                cons.append(cp.sum(cp.multiply(u, x), axis=1) >= beta)
    # Offloaded tasks: delay D/R_lb with R_lb the rate's tangent in z = ‖q − w‖² + H², and the deadline.
    kn, ku, km = np.nonzero(d.offload & (instance.task_bits[:, :, None] > 0))
    delay = 0.0
    if len(kn):
        bits = instance.task_bits[kn, ku]
        work = bits * instance.cycles_per_bit[ku]
        z_r = np.sum((q_r[km, kn] - instance.user_pos_m[ku]) ** 2, axis=-1) + H**2
        tan = rate_tangent(z_r, scenario)
        dist2 = cp.Variable(len(kn), nonneg=True)  # ‖q − w‖², hm²
        t = cp.Variable(len(kn), nonneg=True)  # transmission delay, s
        for k in range(len(kn)):
            cons.append(cp.sum_squares(q[km[k]][kn[k]] - instance.user_pos_m[ku[k]] / L) <= dist2[k])
        rate_mbit = (tan.c0 + tan.c1 * H**2 + cp.multiply(tan.c1 * L**2, dist2)) / _MBIT  # R_lb, Mbit/s
        cons.append(t >= cp.multiply(bits / _MBIT, cp.inv_pos(rate_mbit)))
        slack_s = instance.deadline_s[ku] - work / d.cpu_hz[kn, ku, km]
        cons.append(rate_mbit >= bits / _MBIT / np.maximum(slack_s, 1e-9))
        delay = cp.sum(t)
    parasite = 0.5 * prop.fuselage_drag_ratio * prop.air_density_kg_m3 * prop.rotor_solidity * prop.rotor_disc_area_m2
    blade = prop.blade_profile_power_w * 3 / prop.tip_speed_m_s**2
    energy = dt * (blade * sum(cp.sum_squares(v[m] - c[None, :]) - float(c @ c) * N for m in range(M)) + prop.induced_power_w * cp.sum(y)
                   + parasite * 1e3 * cp.sum(cube))
    scale = objective_scale(scenario, w)
    problem = cp.Problem(cp.Minimize(scale * (w.energy_per_j * energy + w.delay_per_s * delay)), cons)
    return ScaProblem(problem, q, v, a, L)


def sca_step_cvxpy(scenario: Scenario, instance: Instance, d: Decisions, trust_m: float,
                   solver: str = "CLARABEL") -> CvxStep:
    """:func:`sca_problem` solved, as arrays and cvxpy's status string (the tests' reference)."""
    M, N = scenario.uav.count, scenario.time.n_slots
    step = sca_problem(scenario, instance, d, trust_m)
    sol = solve_model(step.problem, solver)
    if sol.status is SolveStatus.FAILED:
        nan = np.full((M, N, 2), np.nan)
        return CvxStep(nan, nan, nan[:, :-1], float("nan"), sol.text)
    return CvxStep(np.stack([x.value for x in step.q]) * step.L, np.stack([x.value for x in step.v]),
                   np.stack([x.value for x in step.a]), sol.objective, sol.text)


def step_cvxpy(scenario: Scenario, instance: Instance, d: Decisions, trust_m: float,
               solver: str = "CLARABEL") -> StepSolution:
    """The SCA step of ``solver.backend = "cvxpy"``: :func:`sca_problem` solved, returned as the fast
    path's :class:`planner.trajectory.StepSolution` (every separation row stated; ``solve_s`` is the
    whole cvxpy call, its compile included)."""
    step = sca_problem(scenario, instance, d, trust_m)
    sol = solve_model(step.problem, solver)
    if sol.status is SolveStatus.FAILED:
        return StepSolution(None, float("nan"), sol.status, sol.text, sol.solve_s)
    acc = np.stack([x.value for x in step.a])
    acc = np.concatenate([acc, acc[:, -1:]], axis=1)  # a[N−1] drives nothing; continuous, as the fast path
    decisions = Decisions(np.stack([x.value for x in step.q]) * step.L, np.stack([x.value for x in step.v]), acc,
                          d.offload, d.cpu_hz)
    return StepSolution(decisions, sol.objective, sol.status, sol.text, sol.solve_s)


def lp_relaxation_cvxpy(delta_cost: np.ndarray, feasible: np.ndarray, capacity: int,
                        solver: str = "CLARABEL") -> tuple[np.ndarray, float]:
    """The rounding strategy's LP: min Σ c·x over 0 ≤ x ≤ 1 (0 where infeasible), one UAV per
    task, ≤ S_max tasks per server. delta_cost, feasible: (n_slot, n_user, n_uav). Returns (x, optimum)."""
    n_slot, n_user, n_uav = delta_cost.shape
    x = cp.Variable((n_slot * n_user, n_uav), nonneg=True)  # row n·U + u
    cons = [x <= feasible.reshape(-1, n_uav).astype(float), cp.sum(x, axis=1) <= 1]
    cons += [cp.sum(x[n * n_user:(n + 1) * n_user], axis=0) <= capacity for n in range(n_slot)]
    problem = cp.Problem(cp.Minimize(cp.sum(cp.multiply(delta_cost.reshape(-1, n_uav), x))), cons)
    problem.solve(solver=solver)
    return np.asarray(x.value).reshape(delta_cost.shape), float(problem.value)


def _kkt_cost(f, work_cycles: np.ndarray, w_delay: float, w_energy: float, kappa: float):
    """Σ w_d·W/f + w_e·κ·f²·W with W in Gcycles and f in GHz (s and J, as in Hz and cycles)."""
    wg = work_cycles / 1e9
    energy = w_energy * kappa * 1e27 * cp.multiply(wg, cp.square(f))
    return cp.sum(energy + w_delay * cp.multiply(wg, cp.inv_pos(f))) if w_delay > 0 else cp.sum(energy)


def kkt_allocation_cvxpy(work_cycles: np.ndarray, floor_hz: np.ndarray, cpu_max_hz: float, w_delay: float,
                         w_energy: float, kappa: float, solver: str = "CLARABEL") -> tuple[np.ndarray, float]:
    """P1.2 for one server: min Σ w_d·W/f + w_e·κ·f²·W s.t. Σ f ≤ f_max, f ≥ floor.

    work_cycles, floor_hz: (n_task,). Solved in Gcycles and GHz, returned in Hz with the optimum.
    """
    f = cp.Variable(len(work_cycles))
    problem = cp.Problem(cp.Minimize(_kkt_cost(f, work_cycles, w_delay, w_energy, kappa)),
                         [cp.sum(f) <= cpu_max_hz / 1e9, f >= floor_hz / 1e9])
    problem.solve(solver=solver)
    return np.asarray(f.value) * 1e9, float(problem.value)


def allocate_cpu_cvxpy(offload: np.ndarray, work_cycles: np.ndarray, cpu_max_hz: float, w_delay: float,
                       w_energy: float, kappa: float, floor_hz: np.ndarray | None = None,
                       solver: str = "CLARABEL") -> Allocation:
    """P1.2 of ``solver.backend = "cvxpy"``: :func:`planner.allocation.allocate_cpu`'s problem for every
    (slot, UAV) server at once, as one cvxpy problem, with its result type.

    offload: (n_slot, n_user, n_uav) bool; work_cycles: (n_slot, n_user); floor_hz as offload or None.
    Servers whose floors alone exceed f_max are infeasible and get their floors scaled in, as there.
    The solution is put on the floors it may undershoot and within Σ f ≤ f_max it may overshoot by
    the solver's tolerance (the fast path's deadline check sends home any task below its floor).
    """
    off = offload.astype(bool) & (work_cycles[:, :, None] > 0)
    n_slot, _, n_uav = off.shape
    floor = np.zeros(off.shape) if floor_hz is None else np.where(off, np.maximum(floor_hz, 0.0), 0.0)
    floor_sum = floor.sum(axis=1)  # (n_slot, n_uav)
    feasible = floor_sum <= cpu_max_hz * (1 + 1e-12)
    cpu = np.zeros(off.shape)
    lam = np.zeros((n_slot, n_uav))
    tasks = off & feasible[:, None, :]
    kn, ku, km = np.nonzero(tasks)
    if len(kn):
        servers, server = np.unique(kn * n_uav + km, return_inverse=True)
        member = np.zeros((len(servers), len(kn)))  # member[s, k] = 1: task k runs on server s
        member[server, np.arange(len(kn))] = 1.0
        f = cp.Variable(len(kn))  # GHz
        budget = member @ f <= cpu_max_hz / 1e9  # Σ over a server's tasks ≤ f_max
        # Scaled so a task's cost is ~1 and solved to tight tolerances: the SCA step after it meets the
        # deadlines at exactly these shares, and Clarabel's default gap (1e-8 on a ~1e-3 objective)
        # left shares 1e-5 off the KKT optimum, enough to make those steps late by µs.
        scale = len(kn) / (max(w_delay, w_energy * kappa * 1e27, 1e-300) * float(np.sum(work_cycles[kn, ku])) / 1e9)
        problem = cp.Problem(cp.Minimize(scale * _kkt_cost(f, work_cycles[kn, ku], w_delay, w_energy, kappa)),
                             [budget, f >= floor[kn, ku, km] / 1e9])
        sol = solve_model(problem, solver, **_TIGHT)
        if sol.status is SolveStatus.FAILED:
            raise RuntimeError(f"CPU allocation (cvxpy): {sol.text}")
        share = np.maximum(np.asarray(f.value) * 1e9, floor[kn, ku, km])
        excess = np.maximum(member @ share - cpu_max_hz * (1 - 1e-15), 0.0)  # the overshoot, taken off the slack
        slack = share - floor[kn, ku, km]
        slack_sum = member @ slack
        take = np.where(slack_sum > 0, np.minimum(excess / np.where(slack_sum > 0, slack_sum, 1.0), 1.0), 0.0)
        cpu[kn, ku, km] = share - slack * take[server]
        lam.reshape(-1)[servers] = np.maximum(np.asarray(budget.dual_value), 0.0) / scale / 1e9  # per Hz
    scale = np.where(feasible, 1.0, cpu_max_hz / np.where(floor_sum > 0, floor_sum, 1.0))
    cpu = np.where(feasible[:, None, :], cpu, floor * scale[:, None, :])
    return Allocation(cpu_hz=cpu, lam=lam, feasible=feasible, bisection_steps=0)
