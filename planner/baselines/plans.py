"""The paper's six baselines (§V-A), each JTORATC's loop with one block swapped.

=========  ==========================================  =================  ==========
method     offloading A                                CPU F              trajectory
=========  ==========================================  =================  ==========
rojratc    random, seeded from the instance seed        KKT                SCA
nojratc    nearest UAV with a free slot                 KKT                SCA
mojratc    deferred-acceptance matching, quotas S_max   KKT                SCA
erjotc     JTORATC's (exact or search, KKT-priced)      f_max / |S|        SCA
joract     JTORATC                                      KKT                circle
jorapt     JTORATC                                      KKT                racetrack
=========  ==========================================  =================  ==========

The rules are in :mod:`planner.baselines.rules`, the fixed routes in
:mod:`planner.baselines.routes`. How a rule enters the loop of
:func:`planner.jtoratc.run_bcd`:

* **rojratc** draws its A once, on the start trajectory (pairs that could meet
  their deadline, capacity respected), and keeps it: F and Q are optimised
  for that A. The draw uses its own stream derived from the instance seed, so
  the same seed gives the same plan.
* **nojratc** re-applies its rule to the current trajectory at every outer
  iteration and takes its A as given — the baseline is the rule, not the rule
  filtered by whether it lowers ρ — so the plan's A is the nearest-UAV
  assignment of the trajectory it was computed on. The rule depends on Q
  only, and the loop settles in a few iterations; it is not guaranteed
  monotone (JTORATC's is).
* **mojratc** re-matches at every outer iteration on the current trajectory
  and CPU shares; the first matching is taken as given, later ones replace it
  when they lower ρ — JTORATC's loop with the matching as its P1.1 solver.
  (Taking every re-matching as given does not settle: the preferences are
  priced at the current shares, so the users crowd the servers that look
  cheap, and ρ drifts upwards, e.g. 0.95 → 1.19 with four UAVs.)
* **erjotc** keeps JTORATC's offloading; the equal shares are recomputed
  after a task whose share would miss its deadline goes back to its device,
  until every remaining share meets its deadline (so shares stay equal).
* **joract** / **jorapt** keep JTORATC's offloading and KKT allocation and
  fly a fixed route (no SCA).

In every case the allocation drops any offloaded task that cannot meet its
deadline, so every plan passes :func:`planner.constraints.check_constraints`.

Under the queued compute model (docs/design.md §4.4 E41) every method sees
the backlog: "KKT" becomes the whole f_max per task, run one after another
(:func:`planner.jtoratc.feasible_allocation`), and the methods that use
JTORATC's offloading (erjotc, joract, jorapt) also get its backlog-aware A/F
proposal (:mod:`planner.queued`), with their own share rule applied to it.
The rules themselves (random, nearest, matching, equal shares) stay.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from planner.errors import InputError
from planner.instance import Instance
from planner.keepout import trajectory_clearance
from planner.reference import Infeasible
from planner.jtoratc import (Blocks, OffloadRule, OffloadStep, QueuedProposal, deadline_floor_hz, feasible_allocation,
                             optimal_offload, parse_strategy, resolve_strategy, run_bcd)
from planner.model import Decisions, Evaluation, Weights, uav_user_distance_m
from planner.offloading import Strategy, cpu_estimate, offload_costs
from planner.result import PlanResult
from planner.scenario import Scenario

from planner.baselines.routes import decisions_from, racetrack_loop, users_circle
from planner.baselines.rules import admissible_pairs, deferred_acceptance, equal_shares, nearest_offload, random_offload

__all__ = [
    "equal_allocate",
    "kkt_allocate",
    "matching_costs",
    "matching_step",
    "nearest_step",
    "plan_erjotc",
    "plan_joract",
    "plan_jorapt",
    "plan_mojratc",
    "plan_nojratc",
    "plan_rojratc",
    "random_step",
    "rojratc_rng",
]

Progress = Callable[[int, float], None] | None

_ROJRATC_STREAM = 0x524F4A  # "ROJ": ROJRATC's random stream, spawned beside the instance's


def rojratc_rng(instance: Instance) -> np.random.Generator:
    """ROJRATC's generator: a fixed function of the instance seed, independent of the instance's own draws."""
    return np.random.default_rng(np.random.SeedSequence([int(instance.seed), _ROJRATC_STREAM]))


def kkt_allocate(scenario: Scenario, instance: Instance, offload: np.ndarray, rate_bps: np.ndarray,
                 w: Weights) -> tuple[np.ndarray, np.ndarray]:
    return feasible_allocation(scenario, instance, offload, rate_bps, w)


def equal_allocate(scenario: Scenario, instance: Instance, offload: np.ndarray, rate_bps: np.ndarray,
                   w: Weights) -> tuple[np.ndarray, np.ndarray]:
    """f_max/|S| per task; tasks that would miss their deadline go home and the shares are redone."""
    f_max = scenario.uav.cpu_max_hz
    share = lambda off, work, floor: equal_shares(off, f_max)  # noqa: E731
    for _ in range(scenario.users.count + 1):  # each round sends ≥ 1 task of a group home
        kept, _ = feasible_allocation(scenario, instance, offload, rate_bps, w, share=share)
        if np.array_equal(kept, offload):
            break
        offload = kept
    return offload, np.where(offload, equal_shares(offload, f_max), 0.0)


def random_step(scenario: Scenario, instance: Instance, d: Decisions, ev: Evaluation, w: Weights,
                outer: int) -> OffloadStep:
    """ROJRATC: draw on the first outer iteration, keep the (feasible part of the) draw after."""
    if outer > 1:
        return OffloadStep(d.offload.copy())
    floor = deadline_floor_hz(instance, ev.rate_bps)
    admissible = admissible_pairs(instance.task_bits, floor, scenario.uav.cpu_max_hz)
    return OffloadStep(random_offload(admissible, scenario.uav.tasks_per_slot_max, rojratc_rng(instance)))


def nearest_step(scenario: Scenario, instance: Instance, d: Decisions, ev: Evaluation, w: Weights,
                 outer: int) -> OffloadStep:
    """NOJRATC: nearest admissible UAV with a free slot on the current trajectory."""
    distance = uav_user_distance_m(d.pos_m, instance.user_pos_m, scenario.uav.altitude_m)
    floor = deadline_floor_hz(instance, ev.rate_bps)
    admissible = admissible_pairs(instance.task_bits, floor, scenario.uav.cpu_max_hz)
    return OffloadStep(nearest_offload(distance, admissible, scenario.uav.tasks_per_slot_max))


def matching_costs(scenario: Scenario, instance: Instance, d: Decisions, ev: Evaluation, w: Weights):
    """The preferences MOJRATC matches on: (user cost (N,U,M), local cost (N,U), UAV preference (N,U,M)).

    A user's cost of a UAV is its term of ρ there (delay, compute energy, minus
    offloaded bits) at the share it would get — JTORATC's linear offloading
    cost, +inf where the deadline cannot be met; a UAV prefers the users it
    hears at a higher rate.
    """
    work = instance.task_bits * instance.cycles_per_bit[None, :]
    estimate = cpu_estimate(d.offload, d.cpu_hz, scenario.uav.cpu_max_hz)
    costs = offload_costs(instance.task_bits, work, instance.deadline_s, ev.rate_bps, estimate,
                          scenario.users.cpu_hz, scenario.uav.switched_capacitance,
                          w.delay_per_s, w.energy_per_j, w.bits_per_bit, w.miss_per_task)
    return costs.offload, costs.local, ev.rate_bps


def matching_step(scenario: Scenario, instance: Instance, d: Decisions, ev: Evaluation, w: Weights,
                  outer: int) -> OffloadStep:
    """MOJRATC: user-proposing deferred acceptance on the current trajectory and shares."""
    user_cost, local_cost, uav_pref = matching_costs(scenario, instance, d, ev, w)
    return OffloadStep(deferred_acceptance(user_cost, local_cost, uav_pref, scenario.uav.tasks_per_slot_max))


def _no_offloading_option(method: str, offloading: str | None) -> None:
    if offloading is not None:
        raise InputError("offloading", offloading, f"{method} decides offloading by its own rule")


def _strategy(scenario: Scenario, offloading: str | None) -> Strategy:
    """JTORATC's offloading step, as JTORATC resolves it (default ``auto``: exact or search)."""
    return resolve_strategy(scenario, parse_strategy(offloading))


def _run(scenario: Scenario, instance: Instance, blocks: Blocks, progress: Progress, **details) -> PlanResult:
    result = run_bcd(scenario, instance, blocks, progress)
    return replace(result, details={**result.details, **details}) if details else result


def plan_rojratc(scenario: Scenario, instance: Instance, offloading: str | None = None,
                 progress: Progress = None) -> PlanResult:
    _no_offloading_option("rojratc", offloading)
    blocks = Blocks("rojratc", random_step, kkt_allocate, offload_rule=OffloadRule.GIVEN_FIRST)
    return _run(scenario, instance, blocks, progress)


def plan_nojratc(scenario: Scenario, instance: Instance, offloading: str | None = None,
                 progress: Progress = None) -> PlanResult:
    _no_offloading_option("nojratc", offloading)
    blocks = Blocks("nojratc", nearest_step, kkt_allocate, offload_rule=OffloadRule.GIVEN_ALWAYS)
    return _run(scenario, instance, blocks, progress)


def plan_mojratc(scenario: Scenario, instance: Instance, offloading: str | None = None,
                 progress: Progress = None) -> PlanResult:
    _no_offloading_option("mojratc", offloading)
    blocks = Blocks("mojratc", matching_step, kkt_allocate, offload_rule=OffloadRule.GIVEN_FIRST)
    return _run(scenario, instance, blocks, progress)


def plan_erjotc(scenario: Scenario, instance: Instance, offloading: str | None = None,
                progress: Progress = None) -> PlanResult:
    strategy = _strategy(scenario, offloading)
    blocks = Blocks("erjotc", optimal_offload(strategy), equal_allocate, final_offload=not strategy.linear,
                    queued=QueuedProposal.ONE_AT_A_TIME)
    return _run(scenario, instance, blocks, progress, offloading=strategy.value)


def plan_joract(scenario: Scenario, instance: Instance, offloading: str | None = None,
                progress: Progress = None) -> PlanResult:
    strategy = _strategy(scenario, offloading)
    route: dict = {}

    def start(s: Scenario) -> Decisions:
        circle = users_circle(s, instance.user_pos_m)  # Infeasible propagates to run_bcd, which reports it
        route.update(route="circle", radius_m=float(circle.radius_m), speed_m_s=float(circle.speed_m_s))
        return _clear_of_zones(s, decisions_from(circle), "circle")

    blocks = Blocks("joract", optimal_offload(strategy), kkt_allocate, optimise_trajectory=False, start=start,
                    queued=QueuedProposal.EVERY_CONCURRENCY)
    return _with_route(run_bcd(scenario, instance, blocks, progress), strategy, route)


def plan_jorapt(scenario: Scenario, instance: Instance, offloading: str | None = None,
                progress: Progress = None) -> PlanResult:
    strategy = _strategy(scenario, offloading)
    route: dict = {}

    def start(s: Scenario) -> Decisions:
        track = racetrack_loop(s)  # Infeasible propagates to run_bcd, which reports it
        route.update(track.details)
        return _clear_of_zones(s, decisions_from(track), "racetrack")

    blocks = Blocks("jorapt", optimal_offload(strategy), kkt_allocate, optimise_trajectory=False, start=start,
                    queued=QueuedProposal.EVERY_CONCURRENCY)
    return _with_route(run_bcd(scenario, instance, blocks, progress), strategy, route)


def _clear_of_zones(scenario: Scenario, d: Decisions, name: str) -> Decisions:
    """A fixed route cannot turn away from a no-fly zone: Infeasible (the plan's status and reason) if it enters one's margin."""
    worst = trajectory_clearance(scenario.no_fly, d.pos_m)
    if worst is not None and worst.shortfall_m > 1e-3:
        raise Infeasible(f"the fixed {name} route enters no-fly zone #{worst.zone + 1} (uav {worst.uav}, slots "
                         f"{worst.slot}-{worst.slot + 1}: {worst.clearance_m:.1f} m from it, margin {worst.margin_m:g} m)")
    return d


def _with_route(result: PlanResult, strategy: Strategy, route: dict) -> PlanResult:
    return replace(result, details={**result.details, "offloading": strategy.value, **route})
