"""Closed-loop control of a flight (docs/design.md §9.1): the planner's own per-slot step on the actual tasks.

``--control closed`` decides, at each slot's release, where that slot's *real* tasks run and at what CPU
share, with the planner's per-slot step for the scenario's compute model, at the *flown* positions and the
*current* queues — not the plan's forecast decisions:

* ``compute.occupancy = "queued"``: :func:`planner.queued.queued_slot_step`, the backlog-aware A/F step of
  JTORATC, walked from the executor's own :class:`~planner.queueing.QueueState` of every server and device;
* ``"per-slot"``: the exact per-slot (A, F) of :mod:`planner.exact` with the KKT shares
  (:func:`planner.jtoratc.feasible_allocation`), on a one-slot problem.

Rates are the planner's expected channel at the flown positions (the sampled fading of a task is not known
before it uploads); the weights are the plan's (its normalisers come from the forecast the plan was made for),
so the step prices exactly as the planner does. :class:`SlotStep` is pure given its inputs; the
:class:`SlotController` gathers them from the flight and times every step (the ≤ 20 ms budget,
tools/bench_control.py).

The slow time scale — replanning the remaining horizon — is :mod:`mecflight.replan`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from planner.exact import exact_offloading
from planner.instance import Instance
from planner.jtoratc import feasible_allocation, kkt_problem
from planner.model import Weights, channel_gain, objective_weights, rate_bps, uav_user_distance_m
from planner.plan import Plan
from planner.queued import queued_slot_step
from planner.queueing import QueueState
from planner.scenario import Scenario

__all__ = ["CONTROLS", "SlotDecision", "SlotController", "SlotStep", "plan_concurrency"]

CONTROLS = ("open", "closed")


@dataclass(frozen=True, eq=False)
class SlotDecision:
    """offload (n_user, n_uav) bool and cpu_hz (n_user, n_uav) for one slot's tasks; wall_s: the step's time."""

    offload: np.ndarray
    cpu_hz: np.ndarray
    wall_s: float


def plan_concurrency(plan: Plan) -> int:
    """The concurrency k the plan's queued step ran at (docs/design.md §5.1): f_max / its smallest server
    share, rounded, in 1 … S_max (1 for a plan that offloads nothing)."""
    s, d = plan.scenario, plan.decisions
    shares = d.cpu_hz[d.offload]
    if not len(shares):
        return 1
    k = int(round(s.uav.cpu_max_hz / float(shares.min())))
    return int(min(max(k, 1), s.uav.tasks_per_slot_max))


@dataclass(frozen=True)
class SlotStep:
    """The planner's per-slot step for one scenario: ``decide`` is a pure function of its arguments."""

    scenario: Scenario
    weights: Weights
    user_pos_m: np.ndarray  # (n_user, 2)
    concurrency: int = 1

    @classmethod
    def for_plan(cls, plan: Plan) -> "SlotStep":
        return cls(plan.scenario, objective_weights(plan.scenario, plan.instance), plan.instance.user_pos_m,
                   plan_concurrency(plan))

    def rates_bps(self, uav_pos_m: np.ndarray) -> np.ndarray:
        """(n_user, n_uav) expected rates with the UAVs at ``uav_pos_m`` (n_uav, 2)."""
        s = self.scenario
        dist = uav_user_distance_m(np.asarray(uav_pos_m, dtype=float)[:, None, :], self.user_pos_m, s.uav.altitude_m)
        return rate_bps(channel_gain(dist, s.uav.altitude_m, s.channel), s)[0]

    def decide(self, release_s: float, task_bits: np.ndarray, cycles_per_bit: np.ndarray, deadline_s: np.ndarray,
               uav_pos_m: np.ndarray, servers: Sequence[QueueState], devices: Sequence[QueueState],
               available: np.ndarray) -> SlotDecision:
        """One slot: task_bits, cycles_per_bit, deadline_s (n_user,) (bits 0: no task); uav_pos_m (n_uav, 2);
        servers (n_uav,), devices (n_user,) the queues now; available (n_uav,) servers that may take tasks."""
        t0 = time.perf_counter()
        s = self.scenario
        rate = self.rates_bps(uav_pos_m)
        available = np.asarray(available, dtype=bool)
        if s.compute.occupancy == "queued":
            step = queued_slot_step(s, task_bits, cycles_per_bit, deadline_s, rate, self.weights, release_s,
                                    servers, devices, self.concurrency, available)
            offload, cpu = step.offload, step.cpu_hz
        else:
            one = Instance(0, self.user_pos_m, np.asarray(task_bits, dtype=float)[None, :],
                           np.asarray(cycles_per_bit, dtype=float), np.asarray(deadline_s, dtype=float))
            rate_1 = np.where(available[None, None, :], rate[None], 0.0)  # a zero rate is never offloaded to
            chosen = exact_offloading(kkt_problem(s, one, rate_1, self.weights)).offload
            chosen &= available[None, None, :]
            off, cpu = feasible_allocation(s, one, chosen, rate_1, self.weights)
            offload, cpu = off[0], cpu[0]
        return SlotDecision(offload, cpu, time.perf_counter() - t0)


@dataclass
class SlotController:
    """The fast loop of ``--control closed``: at each release, the slot's real tasks through :class:`SlotStep`.

    ``positions(uav) -> (x, y) | None`` (the flown position; None: use ``fallback_pos_m(uav, slot)``, the current
    plan's), ``queues() -> (servers, devices)`` (the executor's bookings now), ``available() -> (n_uav,) bool``.
    ``route(slot, tasks)`` returns {task_id: (uav or None, cpu_hz)} and records the step's wall time.
    """

    step: SlotStep
    positions: Callable[[int], "np.ndarray | None"]
    fallback_pos_m: Callable[[int, int], np.ndarray]
    queues: Callable[[], tuple[Sequence[QueueState], Sequence[QueueState]]]
    available: Callable[[], np.ndarray]
    wall_s: list[float] = field(default_factory=list)
    # (slot, servers, devices): the queues the last step decided on, i.e. every booking of the tasks
    # released before that slot — the measured state a replan carries forward (mecflight.replan).
    snapshot: tuple[int, tuple[QueueState, ...], tuple[QueueState, ...]] | None = None

    def route(self, slot: int, tasks: Sequence) -> dict[int, tuple[int | None, float]]:
        s = self.step.scenario
        n_user, n_uav = s.users.count, s.uav.count
        bits, cpb, tau = np.zeros(n_user), np.full(n_user, s.users.cycles_per_bit), np.ones(n_user)
        by_user = {}
        for t in tasks:
            bits[t.user], cpb[t.user], tau[t.user] = t.bits, t.cycles_per_bit, t.deadline_s
            by_user[t.user] = t
        pos = np.empty((n_uav, 2))
        for m in range(n_uav):
            p = self.positions(m)
            pos[m] = self.fallback_pos_m(m, slot) if p is None else p
        servers, devices = self.queues()
        self.snapshot = (slot, tuple(servers), tuple(devices))
        release_s = slot * s.time.slot_s
        decision = self.step.decide(release_s, bits, cpb, tau, pos, servers, devices, self.available())
        self.wall_s.append(decision.wall_s)
        out: dict[int, tuple[int | None, float]] = {}
        for u, t in by_user.items():
            m = np.nonzero(decision.offload[u])[0]
            out[t.task_id] = (int(m[0]), float(decision.cpu_hz[u, m[0]])) if len(m) else (None, 0.0)
        return out


def _p95(values) -> float | None:
    return None if not len(values) else float(np.percentile(np.asarray(values, dtype=float), 95))


def control_record(mode: str, config, controller: SlotController | None, replanner) -> dict:
    """report.json's ``control`` block: the mode, the replan settings, every replan (mission time, trigger,
    wall s, predicted ρ of the remaining horizon before and after, accepted or why not) and the per-slot
    step's wall times (s, one per slot with tasks)."""
    out: dict = {"mode": mode}
    if mode != "closed":
        return out
    steps = [round(x, 6) for x in (controller.wall_s if controller is not None else [])]
    replans = [r.to_json() for r in (replanner.records if replanner is not None else [])]
    walls = [r["wall_s"] for r in replans if r["wall_s"] is not None and np.isfinite(r["wall_s"])]
    out.update({
        "replan_every_slots": config.every_slots, "replan_budget_s": config.budget_s,
        "thresholds": {"link_down_s": config.link_down_s, "tracking_m": config.tracking_m,
                       "backlog_s": config.backlog_s},
        "plan_version": replanner.version if replanner is not None else 0,
        "replans": replans,
        "replan_wall_p95_s": _p95(walls),
        "slot_step": {"count": len(steps), "wall_p95_s": _p95(steps), "wall_max_s": max(steps, default=None),
                      "wall_s": steps},
    })
    return out
