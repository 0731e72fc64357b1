"""Closed-loop benchmark: the per-slot step and a replan, timed at the default size and at M6/U40/N100.

    python tools/bench_control.py [--reps 20] [--only default|large] [--load N]

Per size: plan with JTORATC (seed 0), then time

* the per-slot step (:class:`mecflight.control.SlotStep`) on every slot of the plan, from the queues the
  plan's own bookings leave (planner.queued.queued_slot_step walked over the horizon), at the planned
  positions — the work the dispatcher does at each release (budget: ≤ 20 ms at the default size);
* a replan (:func:`mecflight.replan.replan_remaining`) of the remaining horizon from slot N/2 with UAV 1 lost
  (survivors only) and with every UAV, warm-started from the plan and starting from the queues the plan's own
  bookings leave at slot N/2 (:func:`mecflight.replan.carried_backlog`), as in flight (budget: p95 ≤ one slot,
  2 s, at the default size).

``--load N`` runs N busy-looping processes beside the benchmark (the "under load" figures); the machine's own
other work is not controlled, so the figures say what they were measured under.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import statistics
import time

import numpy as np

from planner.model import channel_gain, objective_weights, rate_bps, uav_user_distance_m
from planner.queued import queued_slot_step
from planner.queueing import QueueState
from planner.scenario import Scenario

from mecflight.control import SlotStep, plan_concurrency
from mecflight.planning import plan as plan_mission
from mecflight.replan import carried_backlog, replan_remaining

SIZES = {"default": {}, "large": {"uav": {"count": 6}, "users": {"count": 40}, "time": {"n_slots": 100, "horizon_s": 200.0}}}


def _spin() -> None:
    while True:
        pass


def _p(values, q) -> float:
    return float(np.percentile(np.asarray(values), q))


def bench(name: str, reps: int) -> None:
    s = Scenario().replace(**SIZES[name]) if SIZES[name] else Scenario()
    t0 = time.perf_counter()
    plan = plan_mission(s, "jtoratc", 0)
    plan_s = time.perf_counter() - t0
    step = SlotStep.for_plan(plan)
    inst, d = plan.instance, plan.decisions
    w = objective_weights(s, inst)
    dist = uav_user_distance_m(d.pos_m, inst.user_pos_m, s.uav.altitude_m)
    rate = rate_bps(channel_gain(dist, s.uav.altitude_m, s.channel), s)
    servers, devices = [QueueState()] * s.uav.count, [QueueState()] * s.users.count
    walls = []
    alive = np.ones(s.uav.count, bool)
    first = s.time.n_slots // 2
    snapshot = None
    for n in range(s.time.n_slots):
        if n == first:
            snapshot = (n, tuple(servers), tuple(devices))
        for _ in range(max(1, reps // 10)):
            walls.append(step.decide(n * s.time.slot_s, inst.task_bits[n], inst.cycles_per_bit, inst.deadline_s,
                                     d.pos_m[:, n], servers, devices, alive).wall_s)
        booked = queued_slot_step(s, inst.task_bits[n], inst.cycles_per_bit, inst.deadline_s, rate[n], w,
                                  n * s.time.slot_s, servers, devices, plan_concurrency(plan))
        servers, devices = booked.servers, booked.devices
    print(f"{name}: M{s.uav.count}/U{s.users.count}/N{s.time.n_slots}, plan {plan_s:.2f} s")
    print(f"  per-slot step: median {1e3 * statistics.median(walls):.2f} ms, p95 {1e3 * _p(walls, 95):.2f} ms, "
          f"max {1e3 * max(walls):.2f} ms over {len(walls)} calls")
    for label, survivors in (("all UAVs", list(range(s.uav.count))), ("UAV 1 lost", [m for m in range(s.uav.count) if m != 1])):
        times, gains = [], []
        for _ in range(max(1, reps // 4)):
            backlog = carried_backlog(plan, d, snapshot, first, survivors, lambda n: None)
            out = replan_remaining(plan, d, first, d.pos_m[survivors, first], survivors, inst.deadline_s, backlog)
            times.append(out.wall_s)
            gains.append((out.rho_before, out.rho_after))
        print(f"  replan from slot {first} ({label}): median {statistics.median(times):.3f} s, "
              f"p95 {_p(times, 95):.3f} s, max {max(times):.3f} s over {len(times)}; "
              f"predicted rho {gains[0][0]:.4f} -> {gains[0][1]:.4f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--only", choices=sorted(SIZES), default=None)
    ap.add_argument("--load", type=int, default=0, metavar="N", help="busy-looping processes beside the benchmark")
    args = ap.parse_args()
    spinners = [multiprocessing.Process(target=_spin, daemon=True) for _ in range(args.load)]
    for p in spinners:
        p.start()
    try:
        print(f"load: {args.load} busy processes; os.getloadavg() {os.getloadavg()[0]:.1f} at start")
        for name in ([args.only] if args.only else list(SIZES)):
            bench(name, args.reps)
    finally:
        for p in spinners:
            p.terminate()
            p.join()


if __name__ == "__main__":
    main()
