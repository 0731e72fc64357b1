"""JTORATC (paper Algorithm 2): block-coordinate descent over A, F, Q.

Each outer iteration solves P1.1 (offloading), P1.2 (KKT CPU allocation) and
P1.3 (SCA trajectory) in turn. Every block only accepts a change that lowers
the true objective ρ, so ρ never increases from one outer iteration to the
next; the loop stops when |Δρ|/|ρ| ≤ ε or at the iteration cap.

The blocks are parameterised so the baselines can swap one of them
(random/nearest/matching offloading, equal CPU shares, fixed trajectories).
A rule-based offloading may be taken as given instead of having to lower ρ
(:class:`OffloadRule`); only those baselines give up the monotonicity, JTORATC
keeps it. Under queued compute a method may also propose the backlog-aware A/F
of :mod:`planner.queued` (:class:`QueuedProposal`).
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from planner.allocation import allocate_cpu, deadline_floor_hz
from planner.exact import OffloadProblem, exact_fits, exact_offloading, offload_problem
from planner.errors import InputError
from planner.instance import Instance
from planner.model import Decisions, Evaluation, Weights, evaluate, objective_weights
from planner.offloading import Strategy, cpu_estimate, marginal_offload_costs, offload_costs, solve_offloading
from planner.queued import queued_offloading_levels, queued_shares_hz
from planner.reference import Infeasible, reference_loop
from planner.search import current_cost, local_search
from planner.solvers import LP_BACKENDS, MODEL_BACKEND, conic_backend
from planner.result import PlanResult, Status, Timings
from planner.scenario import Scenario
from planner.trajectory import optimise_trajectory

__all__ = ["Blocks", "OffloadRule", "OffloadStep", "QueuedProposal", "deadline_floor_hz", "feasible_allocation", "kkt_problem", "plan_jtoratc",
           "resolve_strategy", "run_bcd"]


@dataclass(frozen=True)
class OffloadStep:
    offload: np.ndarray
    solver_s: float = 0.0
    violation: float = 0.0


# (scenario, instance, current decisions, evaluation of them, weights, outer index) -> new offloading
OffloadFn = Callable[[Scenario, Instance, Decisions, Evaluation, Weights, int], OffloadStep]
# (scenario, instance, offload, rate_bps, weights) -> cpu_hz
AllocateFn = Callable[[Scenario, Instance, np.ndarray, np.ndarray, Weights], np.ndarray]


class OffloadRule(enum.Enum):
    """When the offload block's proposal replaces the incumbent A."""

    IMPROVE = "improve"  # only where it lowers ρ: the loop is monotone (JTORATC and the optimising baselines)
    # A rule that ignores the objective (random, matching) is taken as given on the first outer iteration ...
    GIVEN_FIRST = "given-first"
    # ... or on every one, so a rule that depends on Q (nearest) follows the trajectory; not monotone.
    GIVEN_ALWAYS = "given-always"

    def given(self, outer: int) -> bool:
        """Whether outer iteration ``outer`` takes the proposal without comparing ρ."""
        return self is OffloadRule.GIVEN_ALWAYS or (self is OffloadRule.GIVEN_FIRST and outer == 1)


class QueuedProposal(enum.Enum):
    """Under compute.occupancy = "queued", what the backlog-aware A/F step of :mod:`planner.queued` adds."""

    NONE = "none"
    # At concurrency k = 1, its A re-shared by the method's own allocation rule (ERJOTC's equal shares).
    ONE_AT_A_TIME = "one-at-a-time"
    # At every concurrency k = 1 … S_max, keeping that step's own shares (JTORATC's, JORACT's, JORAPT's).
    EVERY_CONCURRENCY = "every-concurrency"

    def levels(self, scenario: Scenario) -> range:
        """The concurrencies k proposed (empty without queued compute)."""
        if self is QueuedProposal.NONE or scenario.compute.occupancy != "queued":
            return range(1, 1)
        return range(1, (scenario.uav.tasks_per_slot_max if self is QueuedProposal.EVERY_CONCURRENCY else 1) + 1)


@dataclass(frozen=True)
class Blocks:
    name: str
    offload: OffloadFn
    allocate: AllocateFn
    optimise_trajectory: bool = True
    # A fixed trajectory replacing the reference loop as Q⁰ (JORACT/JORAPT); None: the loop.
    start: Callable[[Scenario], Decisions] | None = None
    offload_rule: OffloadRule = OffloadRule.IMPROVE
    queued: QueuedProposal = QueuedProposal.NONE
    # Re-run P1.1/P1.2 once at the final trajectory (kept if ρ drops), so the plan's (A, F) is the
    # offloading step's answer at its own Q, not at the Q before the last SCA step.
    final_offload: bool = False
    # Under the queued model, stop calling the offload block once an outer iteration ended without its
    # A/F (rejected, or beaten by the backlog-aware step): its per-slot prices do not see the queues,
    # and from then on its proposals only cost time (at M39 62 % of the plan, none of them kept).
    drop_losing_offload: bool = False


def feasible_allocation(
    scenario: Scenario, instance: Instance, offload: np.ndarray, rate_bps: np.ndarray, w: Weights,
    share: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """KKT allocation (or ``share``) with deadline floors; drops tasks that cannot fit.

    Returns (offload, cpu_hz). Where a server's floors exceed f_max, the task
    with the largest floor goes back to its device, until all groups fit.
    Under the queued model (docs/design.md §4.4 E41) a slot's tasks need not
    share a server at once: without a ``share`` rule each gets
    :func:`planner.queued.queued_share_hz` (f_max at the default weights, so they
    run one after another) raised to its deadline floor.
    """
    offload = offload & (instance.task_bits[:, :, None] > 0)
    floor = deadline_floor_hz(instance, rate_bps)
    offload = offload & np.isfinite(floor) & (floor <= scenario.uav.cpu_max_hz)
    work = instance.task_bits * instance.cycles_per_bit[None, :]
    if share is None and scenario.compute.occupancy == "queued":
        return offload, np.where(offload, queued_shares_hz(scenario, w, floor), 0.0)
    for _ in range(scenario.users.count + 1):
        floor_sum = np.where(offload, floor, 0.0).sum(axis=1)  # (N, M)
        over = floor_sum > scenario.uav.cpu_max_hz
        if not over.any():
            break
        n_idx, m_idx = np.nonzero(over)
        worst_user = np.argmax(np.where(offload[n_idx, :, m_idx], floor[n_idx, :, m_idx], -1.0), axis=1)
        offload[n_idx, worst_user, m_idx] = False
    if share is not None:
        cpu = share(offload, work, floor)
    else:
        cpu = allocate_cpu(offload, work, scenario.uav.cpu_max_hz, w.delay_per_s, w.energy_per_j,
                           scenario.uav.switched_capacitance, floor_hz=np.where(offload, floor, 0.0),
                           backend=scenario.solver.backend).cpu_hz
    # A share below its floor (only possible for a non-KKT rule) would miss the deadline: send it home.
    late = offload & (cpu < floor * (1 - 1e-9))
    offload = offload & ~late
    return offload, np.where(offload, cpu, 0.0)


def _kkt(scenario, instance, offload, rate_bps, w):
    return feasible_allocation(scenario, instance, offload, rate_bps, w)


def kkt_problem(scenario: Scenario, instance: Instance, rate_bps: np.ndarray, w: Weights) -> OffloadProblem:
    """The per-slot (A, F) problem of :mod:`planner.exact` at these rates (n_slot, n_user, n_uav)."""
    work = instance.task_bits * instance.cycles_per_bit[None, :]
    return offload_problem(instance.task_bits, work, deadline_floor_hz(instance, rate_bps), rate_bps,
                           scenario.uav.tasks_per_slot_max, scenario.uav.cpu_max_hz, scenario.users.cpu_hz,
                           scenario.uav.switched_capacitance, w.delay_per_s, w.energy_per_j, w.bits_per_bit,
                           instance.deadline_s, w.miss_per_task)


def resolve_strategy(scenario: Scenario, strategy: Strategy) -> Strategy:
    """``auto`` -> ``exact`` where it fits the budget of :func:`planner.exact.exact_fits`, else ``search``."""
    if strategy is not Strategy.AUTO:
        return strategy
    s = scenario
    fits = exact_fits(s.time.n_slots, s.users.count, s.uav.count, s.uav.tasks_per_slot_max)
    return Strategy.EXACT if fits else Strategy.SEARCH


def kkt_offload(strategy: Strategy, refine: bool = True) -> OffloadFn:
    """P1.1 priced with exact KKT shares: the exact DP, or local search from the better of the
    current A and the congestion-priced assignment's proposal; without ``refine``, that start itself
    (neither the DP nor the search)."""
    linear = optimal_offload(Strategy.ASSIGNMENT)

    def step(scenario, instance, d, ev, w, outer):
        start = time.perf_counter()
        problem = kkt_problem(scenario, instance, ev.rate_bps, w)
        if refine and resolve_strategy(scenario, strategy) is Strategy.EXACT:
            return OffloadStep(exact_offloading(problem).offload, time.perf_counter() - start)
        proposal = linear(scenario, instance, d, ev, w, outer).offload
        seed = proposal if current_cost(problem, proposal).sum() < current_cost(problem, d.offload).sum() else d.offload
        if not refine:
            return OffloadStep(seed, time.perf_counter() - start)
        return OffloadStep(local_search(problem, seed).offload, time.perf_counter() - start)

    return step


def optimal_offload(strategy: Strategy, refine: bool = True) -> OffloadFn:
    """The offload block of ``strategy``; ``refine``: see :func:`kkt_offload`."""
    if not strategy.linear:
        return kkt_offload(strategy, refine)

    def step(scenario, instance, d, ev, w, outer):
        work = instance.task_bits * instance.cycles_per_bit[None, :]
        estimate = cpu_estimate(d.offload, d.cpu_hz, scenario.uav.cpu_max_hz)
        costs = offload_costs(instance.task_bits, work, instance.deadline_s, ev.rate_bps, estimate,
                              scenario.users.cpu_hz, scenario.uav.switched_capacitance,
                              w.delay_per_s, w.energy_per_j, w.bits_per_bit, w.miss_per_task)
        result = solve_offloading(costs, scenario.uav.tasks_per_slot_max, strategy,
                                  scenario.solver.rounding_threshold, _lp_solver(scenario))
        if strategy is not Strategy.ASSIGNMENT:
            return OffloadStep(result.offload, result.solver_s, result.violation)
        # Also price congestion (marginal delay of the k-th task on a server) and keep the
        # proposal that, re-allocated by KKT, gives the lower ρ. Pricing newcomers as if they
        # had the server to themselves fills every server and can make every proposal worse
        # than the current A; the marginal prices propose partial loads the loop can accept.
        marginal = marginal_offload_costs(instance.task_bits, work, instance.deadline_s, ev.rate_bps,
                                          scenario.uav.cpu_max_hz, scenario.uav.tasks_per_slot_max,
                                          scenario.users.cpu_hz, scenario.uav.switched_capacitance,
                                          w.delay_per_s, w.energy_per_j, w.bits_per_bit, w.miss_per_task)
        second = solve_offloading(marginal, scenario.uav.tasks_per_slot_max, strategy)
        solver_s = result.solver_s + second.solver_s
        best, best_rho, best_cpu = result.offload, np.inf, None
        for proposal in (result.offload, second.offload):
            offload, cpu = feasible_allocation(scenario, instance, proposal, ev.rate_bps, w)
            rho = evaluate(scenario, instance, replace(d, offload=offload, cpu_hz=cpu), rate_bps_override=ev.rate_bps).metrics.objective
            if rho < best_rho:
                best, best_rho, best_cpu = offload, rho, cpu
        # Neither price sees that a deadline-tight task held at a large CPU floor starves its
        # neighbours: try sending home every task whose floor binds above its fair share.
        floor = deadline_floor_hz(instance, ev.rate_bps)
        fair = scenario.uav.cpu_max_hz / np.maximum(best.sum(axis=1, keepdims=True), 1)
        hungry = best & (best_cpu <= floor * (1 + 1e-6)) & (floor > fair)
        if hungry.any():
            offload, cpu = feasible_allocation(scenario, instance, best & ~hungry, ev.rate_bps, w)
            rho = evaluate(scenario, instance, replace(d, offload=offload, cpu_hz=cpu), rate_bps_override=ev.rate_bps).metrics.objective
            if rho < best_rho:
                best = offload
        return OffloadStep(best, solver_s, 0.0)

    return step


def _lp_solver(scenario: Scenario) -> str:
    return scenario.solver.backend if scenario.solver.backend in LP_BACKENDS else "clarabel"


def run_bcd(
    scenario: Scenario,
    instance: Instance,
    blocks: Blocks,
    progress: Callable[[int, float], None] | None = None,
) -> PlanResult:
    """Algorithm 2 with pluggable blocks; the true objective is monotone."""
    wall0 = time.perf_counter()
    try:
        if blocks.start is not None:
            base = blocks.start(scenario)
        else:
            loop = reference_loop(scenario)
            base = Decisions(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, None, None)  # type: ignore[arg-type]
    except Infeasible as exc:
        return PlanResult(Status.INFEASIBLE, blocks.name, None, None, reason=exc.reason)
    shape = (scenario.time.n_slots, scenario.users.count, scenario.uav.count)
    # A start that carries its own (A, F) — a replan's incumbent plan — is the loop's first point, and its
    # first offload proposal must then improve on it like every later one: ρ never rises above the start's.
    warm = base.offload is not None and base.cpu_hz is not None
    if warm:
        current = Decisions(base.pos_m, base.vel_m_s, base.acc_m_s2, np.asarray(base.offload, dtype=bool),
                            np.asarray(base.cpu_hz, dtype=float))
    else:
        current = Decisions(base.pos_m, base.vel_m_s, base.acc_m_s2, np.zeros(shape, dtype=bool), np.zeros(shape))
    w = objective_weights(scenario, instance)
    best = _Incumbent(current, evaluate(scenario, instance, current))
    history = [best.rho]
    solver_s = 0.0
    sca_total = 0
    sca_status: list[str] = []
    max_violation = 0.0
    status = Status.ITERATION_LIMIT
    outer = 0
    levels = blocks.queued.levels(scenario)
    settled: Decisions | None = None  # where the last SCA call stopped for want of a predicted gain
    offload_useful = True  # drop_losing_offload: whether the offload block's A/F is still the one kept

    def at_same_q(offload: np.ndarray, cpu: np.ndarray) -> tuple[Decisions, Evaluation]:
        candidate = replace(best.d, offload=offload, cpu_hz=cpu)
        return candidate, evaluate(scenario, instance, candidate, rate_bps_override=best.ev.rate_bps)

    for outer in range(1, scenario.solver.outer_iterations_max + 1):
        rho_start = best.rho
        # P1.1 then P1.2 — keep the old A/F unless the pair lowers ρ.
        dropped = bool(levels) and blocks.drop_losing_offload and not offload_useful
        if dropped:
            step = OffloadStep(best.d.offload)  # re-allocating the kept A, as a rejected proposal would
        else:
            step = blocks.offload(scenario, instance, best.d, best.ev, w, outer)
        solver_s += step.solver_s
        max_violation = max(max_violation, step.violation)
        given = not warm and blocks.offload_rule.given(outer)
        accepted = best.offer(*at_same_q(*blocks.allocate(scenario, instance, step.offload, best.ev.rate_bps, w)),
                              given=given)
        offload_useful = accepted and not dropped  # a re-allocation winning does not bring the block back
        if not accepted:
            # Re-allocate the kept A: KKT is optimal for it, so this cannot raise ρ.
            best.offer(*at_same_q(*blocks.allocate(scenario, instance, best.d.offload, best.ev.rate_bps, w)),
                       ties=True)
        if levels:
            rate = best.ev.rate_bps
            for offload, cpu in queued_offloading_levels(scenario, instance, rate, w, levels):
                if blocks.queued is QueuedProposal.ONE_AT_A_TIME:
                    offload, cpu = blocks.allocate(scenario, instance, offload, rate, w)  # its own share rule
                if best.offer(*at_same_q(offload, cpu)):
                    offload_useful = False
        # P1.3 — not where the last SCA call settled on exactly these (Q, A, F): its last step predicted
        # no gain at the full trust region from here (a new call would repeat that solve) or from a
        # point it left by less than the tolerance (a new call would start by predicting about none).
        if blocks.optimise_trajectory and not (settled is not None and _same(best.d, settled)):
            sca = optimise_trajectory(scenario, instance, best.d, evaluation=best.ev)
            solver_s += sca.solver_s
            sca_total += sca.iterations
            sca_status.extend(st.value for st in sca.statuses)
            settled = sca.decisions if sca.settled else None
            if sca.objective < best.rho:
                best.offer(sca.decisions, sca.evaluation, given=True)
        history.append(best.rho)
        if progress is not None:
            progress(outer, best.rho)
        if abs(rho_start - best.rho) <= scenario.solver.outer_tolerance * max(abs(rho_start), 1e-12):
            status = Status.CONVERGED
            break
    dropped = bool(levels) and blocks.drop_losing_offload and not offload_useful
    if blocks.final_offload and blocks.optimise_trajectory and not dropped:
        # The last SCA step moved Q after the last P1.1: re-solve (A, F) at the final Q.
        step = blocks.offload(scenario, instance, best.d, best.ev, w, outer + 1)
        solver_s += step.solver_s
        if best.offer(*at_same_q(*blocks.allocate(scenario, instance, step.offload, best.ev.rate_bps, w))):
            history[-1] = best.rho
    current, ev = best.d, best.ev
    solvers = {"trajectory": conic_backend(scenario.solver.backend)} if blocks.optimise_trajectory else {}
    if scenario.solver.backend == MODEL_BACKEND and blocks.allocate is _kkt and scenario.compute.occupancy != "queued":
        solvers["allocation"] = MODEL_BACKEND  # P1.2 ran through cvxpy too (queued shares are no KKT)
    return PlanResult(
        status, blocks.name, current, ev.metrics,
        objective_history=tuple(history),
        timings=Timings(wall_s=time.perf_counter() - wall0, solver_s=solver_s),
        outer_iterations=outer,
        sca_iterations=sca_total,
        sca_status=tuple(sca_status),
        details={**({"rounding_violation": max_violation} if max_violation else {}),
                 **({"solvers": solvers} if solvers else {})},
    )


class _Incumbent:
    """The loop's current point (d, its evaluation, ρ) and the one rule for replacing it."""

    def __init__(self, d: Decisions, ev: Evaluation) -> None:
        self.d, self.ev, self.rho = d, ev, ev.metrics.objective

    def offer(self, d: Decisions, ev: Evaluation, *, given: bool = False, ties: bool = False) -> bool:
        """Take (d, ev) if it lowers ρ (``ties``: or equals it), or unconditionally if ``given``."""
        rho = ev.metrics.objective
        if not (given or rho < self.rho or (ties and rho <= self.rho)):
            return False
        self.d, self.ev, self.rho = d, ev, rho
        return True


def _same(a: Decisions, b: Decisions) -> bool:
    """Whether two plans have the same trajectory, offloading and shares, to the bit."""
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("pos_m", "vel_m_s", "acc_m_s2", "offload", "cpu_hz"))


def parse_strategy(offloading: str | None) -> Strategy:
    """``--offloading`` value -> Strategy (None: ``auto``); InputError for an unknown name."""
    try:
        return Strategy(offloading or Strategy.AUTO.value)
    except ValueError:
        known = ", ".join(s.value for s in Strategy)
        raise InputError("offloading", str(offloading), f"expected one of {known}") from None


def plan_jtoratc(
    scenario: Scenario,
    instance: Instance,
    offloading: str | None = None,
    progress: Callable[[int, float], None] | None = None,
    warm_start: Decisions | None = None,
) -> PlanResult:
    """The paper's method. ``offloading``: ``auto`` (default: ``exact`` where it fits the budget,
    else ``search``), ``exact``, ``search``, ``assignment`` (linear costs, exact assignment) or
    ``rounding`` (the paper's LP relaxation and rounding). ``warm_start``: the point to start from
    instead of the reference loop: a trajectory Q⁰, or with its ``offload``/``cpu_hz`` set a whole plan
    (Q, A, F), whose ρ the result then never exceeds (a replan starts from the plan in effect)."""
    strategy = resolve_strategy(scenario, parse_strategy(offloading))
    # Under queued compute the per-slot exact DP or search refines a cost the plan is not judged by (its A
    # is re-shared by the queued rule and its delays are the queues'): from 2 to 39 UAVs, seven weightings,
    # seeds 0-2, it never changed a plan's ρ, and took up to half of the plan's time. Its start is still
    # proposed.
    refine = scenario.compute.occupancy != "queued"
    blocks = Blocks("jtoratc", optimal_offload(strategy, refine), _kkt, final_offload=not strategy.linear,
                    queued=QueuedProposal.EVERY_CONCURRENCY, drop_losing_offload=True,
                    start=None if warm_start is None else (lambda _scenario: warm_start))
    result = run_bcd(scenario, instance, blocks, progress)
    details = {**result.details, "offloading": strategy.value}
    if strategy is Strategy.ROUNDING:
        details["solvers"] = {**details.get("solvers", {}), "offloading_lp": _lp_solver(scenario)}
    return replace(result, details=details)
