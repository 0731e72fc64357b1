"""Planner benchmark: JTORATC's gap to the optimum of (A, F) at its own trajectory, and its runtimes.

    python tools/bench_planner.py [--seeds 10] [--large-seeds 3] [--only default|users12|users16|large]
    python tools/bench_planner.py --exact-scaling
    python tools/bench_planner.py --fleet [--reps 3] [--fleet-only M39]
    python tools/bench_planner.py --phases M39
    python tools/bench_planner.py --backend cvxpy [--seeds 3] [--only default]

The scenarios are the paper's (``Scenario.paper()``, per-slot compute, eq. 4):
that is the model in which the objective separates by slot at a fixed Q, so
the exact (A, F) is a true optimum there. For every seed the benchmark plans
with JTORATC (default offloading, ``auto``),
then solves (A, F) at the plan's final trajectory Q as a reference, inside the
benchmark: the exact DP of :mod:`planner.exact` where it fits, else the local
search of :mod:`planner.search` started from the plan's A. The gap is
(ρ_plan − ρ_ref)/ρ_ref, both through the real allocation and objective. The
paper-style linear ``assignment`` offloading is planned too, for comparison,
and where exact fits, JTORATC with ``--offloading search`` alone (gap_search).

Targets (2-core machine, shared): mean gap ≤ 0.1 % on the default scenario
(seeds 0–9), ≤ 0.5 % at 12 and 16 users; default plan ≤ 0.5 s median wall; the
large plan (M 6, U 40, N 100) ≤ 6.3 s (1.5 × the 4.2 s before exact offloading), every SCA step
`Solved` (full accuracy, not `AlmostSolved`),
gap reported against the search. ``--exact-scaling`` times one exact call per
size, the figures behind the practical limit stated in :mod:`planner.exact`.

``--fleet`` plans the fleet sizes of issue 23 (the default scenario, queued
compute, with only ``uav.count``, ``users.count`` = 4 per UAV and
``users.task_probability`` = 0.6 changed; the last also at p = 1), seed 0, each
size in its own process so its peak memory (maxrss) is its own: plan wall and
CPU time (medians over ``--reps``), solver wall, SCA solves and every step's
status, ρ, and whether the plan passes the full constraint check. The load
average is printed, since wall times on a shared machine follow it; CPU time
holds better. Targets (quiet 2-core machine): default ≤ 0.10 s, M10 ≤ 1.0 s,
M39 ≤ 6 s, M100 ≤ 30 s and ≤ 4 GiB; every SCA step Solved.``M100`` (U400/N50) runs
only when named with ``--fleet-only M100``.

``--backend cvxpy`` plans each size (``--only``; default: the default size) with
the fast path and with ``solver.backend = "cvxpy"`` (P1.2 and P1.3 through the
readable cvxpy formulation, docs/design.md §5.7), per seed: both walls, their
ratio, the relative difference in ρ (target ≤ 1e-6) and every cvxpy SCA step
Solved. No wall target: the cvxpy path is there to be read and extended.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from math import comb

import numpy as np

from planner.exact import exact_cost_estimate, exact_fits, exact_offloading
from planner.instance import generate_instance
from planner.jtoratc import feasible_allocation, kkt_problem, plan_jtoratc
from planner.model import Decisions, evaluate, objective_weights
from planner.reference import reference_loop
from planner.scenario import Scenario
from planner.search import local_search

SIZES = {
    "default": Scenario.paper(),
    "users12": Scenario.paper().replace(users={"count": 12}),
    "users16": Scenario.paper().replace(users={"count": 16}),
    "large": Scenario.paper().replace(uav={"count": 6}, users={"count": 40}, time={"n_slots": 100, "horizon_s": 100.0}),
}
GAP_TARGET = {"default": 0.1, "users12": 0.5, "users16": 0.5, "large": None}  # mean gap, %
WALL_TARGET = {"default": 0.5, "large": 6.3}  # s: median for default, every seed for large
SCALING_SIZES = [(2, 8), (2, 10), (2, 12), (2, 14), (2, 16), (2, 18), (3, 8), (3, 10), (3, 12), (3, 14),
                 (4, 8), (4, 10)]  # (M, U) timed by --exact-scaling


def reference_objective(scenario: Scenario, instance, decisions: Decisions) -> tuple[float, str]:
    """ρ of the best (A, F) at the plan's own Q: exact where it fits, else search from the plan's A."""
    s = scenario
    ev = evaluate(s, instance, decisions)
    w = objective_weights(s, instance)
    problem = kkt_problem(s, instance, ev.rate_bps, w)
    if exact_fits(s.time.n_slots, s.users.count, s.uav.count, s.uav.tasks_per_slot_max):
        offload, kind = exact_offloading(problem).offload, "exact"
    else:
        offload, kind = local_search(problem, decisions.offload).offload, "search"
    offload, cpu = feasible_allocation(s, instance, offload, ev.rate_bps, w)
    ref = Decisions(decisions.pos_m, decisions.vel_m_s, decisions.acc_m_s2, offload, cpu)
    return min(evaluate(s, instance, ref).metrics.objective, ev.metrics.objective), kind


def bench(name: str, scenario: Scenario, seeds: int) -> bool:
    s = scenario
    print(f"\n== {name}: M={s.uav.count}, U={s.users.count}, N={s.time.n_slots}, S_max={s.uav.tasks_per_slot_max}, "
          f"seeds 0-{seeds - 1} ==")
    print(f"{'seed':>4} {'rho':>9} {'rho_ref':>9} {'ref':>6} {'gap_%':>7} {'wall_s':>7} {'outer':>5} {'sca':>4} "
          f"{'offload':>8} {'solved':>6} {'rho_assign':>10} {'gap_assign_%':>12} {'wall_assign_s':>13} {'gap_search_%':>12}")
    gaps, walls, gaps_assign, walls_assign, gaps_search = [], [], [], [], []
    steps = solved = 0  # SCA convex solves, and those that ended Solved (full accuracy)
    exact_ref = exact_fits(s.time.n_slots, s.users.count, s.uav.count, s.uav.tasks_per_slot_max)
    for seed in range(seeds):
        inst = generate_instance(s, seed)
        r = plan_jtoratc(s, inst)
        rho_ref, kind = reference_objective(s, inst, r.decisions)
        gap = 100 * (r.metrics.objective - rho_ref) / abs(rho_ref)
        a = plan_jtoratc(s, inst, offloading="assignment")
        rho_ref_a, _ = reference_objective(s, inst, a.decisions)
        gap_a = 100 * (a.metrics.objective - rho_ref_a) / abs(rho_ref_a)
        gap_s = float("nan")
        if exact_ref:  # the search alone in the loop, against the exact optimum at its own Q
            r_s = plan_jtoratc(s, inst, offloading="search")
            rho_ref_s, _ = reference_objective(s, inst, r_s.decisions)
            gap_s = 100 * (r_s.metrics.objective - rho_ref_s) / abs(rho_ref_s)
            gaps_search.append(gap_s)
        gaps.append(gap)
        walls.append(r.timings.wall_s)
        steps += len(r.sca_status)
        solved += r.sca_status.count("solved")
        gaps_assign.append(gap_a)
        walls_assign.append(a.timings.wall_s)
        print(f"{seed:>4} {r.metrics.objective:>9.5f} {rho_ref:>9.5f} {kind:>6} {gap:>7.4f} {r.timings.wall_s:>7.3f} "
              f"{r.outer_iterations:>5} {r.sca_iterations:>4} {r.details['offloading']:>8} "
              f"{r.sca_status.count('solved'):>3}/{len(r.sca_status):<2} "
              f"{a.metrics.objective:>10.5f} {gap_a:>12.4f} {a.timings.wall_s:>13.3f} {gap_s:>12.4f}")
    ok = True
    print(f"mean gap {statistics.mean(gaps):.4f} % (max {max(gaps):.4f} %); "
          f"linear assignment: mean {statistics.mean(gaps_assign):.3f} % (max {max(gaps_assign):.3f} %)")
    if gaps_search:
        print(f"offloading=search alone: mean gap {statistics.mean(gaps_search):.4f} % (max {max(gaps_search):.4f} %)")
    print(f"wall: median {statistics.median(walls):.3f} s, max {max(walls):.3f} s "
          f"(assignment: median {statistics.median(walls_assign):.3f} s)")
    print(f"SCA steps Solved to full accuracy: {solved}/{steps}; target all: {'yes' if solved == steps else 'NO'}")
    ok &= solved == steps
    target = GAP_TARGET[name]
    if target is not None:
        passed = statistics.mean(gaps) <= target
        ok &= passed
        print(f"target mean gap <= {target} %: {'yes' if passed else 'NO'}")
    if name in WALL_TARGET:
        figure = statistics.median(walls) if name == "default" else max(walls)
        passed = figure <= WALL_TARGET[name]
        ok &= passed
        print(f"target wall <= {WALL_TARGET[name]} s ({'median' if name == 'default' else 'max'}): "
              f"{'yes' if passed else 'NO'}")
    return ok


def exact_scaling() -> None:
    """Time one exact call at the reference loop per (M, U): where the exact method stops being practical."""
    print(f"{'M':>2} {'U':>3} {'N':>3} {'subsets':>8} {'est_ops':>9} {'tables_MB':>9} {'fits':>5} {'exact_s':>8}")
    for n_uav, n_user in SCALING_SIZES:
        s = Scenario.paper().replace(uav={"count": n_uav, "start_pos_m": []} if n_uav > 2 else {}, users={"count": n_user})
        inst = generate_instance(s, 0)
        loop = reference_loop(s)
        shape = (s.time.n_slots, n_user, n_uav)
        d = Decisions(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, np.zeros(shape, bool), np.zeros(shape))
        problem = kkt_problem(s, inst, evaluate(s, inst, d).rate_bps, objective_weights(s, inst))
        ops, table_bytes = exact_cost_estimate(s.time.n_slots, n_user, n_uav, s.uav.tasks_per_slot_max)
        k = sum(comb(n_user, j) for j in range(1, s.uav.tasks_per_slot_max + 1))
        start = time.perf_counter()
        exact_offloading(problem)
        took = time.perf_counter() - start
        fits = exact_fits(s.time.n_slots, n_user, n_uav, s.uav.tasks_per_slot_max)
        print(f"{n_uav:>2} {n_user:>3} {s.time.n_slots:>3} {k:>8} {ops:>9.2e} {table_bytes / 1e6:>9.1f} "
              f"{'yes' if fits else 'no':>5} {took:>8.3f}")


def _fleet(uavs: int, users: int, slots: int = 50, p: float = 0.6) -> Scenario:
    """The default scenario with these counts; the horizon stays 100 s (so N100 has 1 s slots)."""
    return Scenario.default().replace(uav={"count": uavs}, users={"count": users, "task_probability": p},
                                      time={"n_slots": slots})


FLEET = {
    "default": (Scenario.default, None, 3),
    "M10": (lambda: _fleet(10, 40), 1.0, 3),
    "M39": (lambda: _fleet(39, 156), 6.0, 3),
    "M20p1": (lambda: _fleet(20, 200, 100, 1.0), None, 1),
    "M100": (lambda: _fleet(100, 400), 30.0, 1),
}
FLEET_TARGET = {"default": 0.10, "M10": 1.0, "M39": 6.0, "M100": 30.0}  # s, plan wall median


def fleet_one(name: str, reps: int) -> dict:
    """Plan one fleet size ``reps`` times in this process; the figures as a dict."""
    from planner.constraints import check_constraints

    make, _, _ = FLEET[name]
    s = make()
    inst = generate_instance(s, 0)
    walls, cpus = [], []
    for _ in range(reps):
        c0, t0 = time.process_time(), time.perf_counter()
        r = plan_jtoratc(s, inst)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return {"name": name, "M": s.uav.count, "U": s.users.count, "N": s.time.n_slots, "p": s.users.task_probability,
            "wall_s": statistics.median(walls), "cpu_s": statistics.median(cpus), "solver_s": r.timings.solver_s,
            "sca": r.sca_iterations, "status": list(r.sca_status), "rho": r.metrics.objective,
            "ok": check_constraints(s, inst, r.decisions).ok, "offloading": r.details.get("offloading"),
            "maxrss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "reps": reps}


def phases(name: str) -> None:
    """CPU time per planner phase for one fleet size, by plain timers around each block (cProfile's
    per-call overhead inflates the Python-heavy queue bookings and misplaces the bottleneck)."""
    import collections

    import planner.jtoratc as jt
    import planner.trajectory as tr

    spent: dict[str, float] = collections.defaultdict(float)
    inside = [0]

    def timed(module, attr: str, label: str) -> None:
        inner = getattr(module, attr)

        def wrapper(*args, **kwargs):
            if inside[0]:  # a phase inside another counts to the outer one
                return inner(*args, **kwargs)
            inside[0] += 1
            start = time.process_time()
            try:
                return inner(*args, **kwargs)
            finally:
                spent[label] += time.process_time() - start
                inside[0] -= 1

        setattr(module, attr, wrapper)

    for module, attr, label in [(jt, "queued_offloading_levels", "queued A/F step"), (jt, "exact_offloading", "P1.1"),
                                (jt, "solve_offloading", "P1.1"), (jt, "offload_costs", "P1.1"),
                                (jt, "marginal_offload_costs", "P1.1"), (jt, "current_cost", "P1.1"),
                                (jt, "local_search", "P1.1"), (jt, "kkt_problem", "P1.1"),
                                (tr.ConicSession, "solve", "SCA conic solves"), (tr, "step_problem", "SCA assembly"),
                                (tr, "check_constraints", "SCA checks"), (tr, "step_objective_at", "SCA checks"),
                                (jt, "evaluate", "evaluate"), (tr, "evaluate", "evaluate")]:
        timed(module, attr, label)
    s = FLEET[name][0]()
    inst = generate_instance(s, 0)
    start = time.process_time()
    r = jt.plan_jtoratc(s, inst)
    total = time.process_time() - start
    print(f"{name}: plan CPU {total:.2f} s, rho {r.metrics.objective:.9f}, {r.sca_iterations} SCA solves; "
          f"load average {os.getloadavg()[0]:.2f}")
    for label, cpu in sorted(spent.items(), key=lambda kv: -kv[1]) + [("other", total - sum(spent.values()))]:
        print(f"  {label:18s} {cpu:8.3f} s {100 * cpu / total:5.1f} %")


def fleet(names: list[str], reps: int | None) -> bool:
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'size':>7} {'M':>3} {'U':>4} {'N':>4} {'p':>4} {'reps':>4} {'wall_s':>8} {'cpu_s':>8} {'solver_s':>8} "
          f"{'sca':>4} {'solved':>7} {'rho':>15} {'check':>5} {'maxrss_MiB':>10}  target")
    ok = True
    for name in names:
        n_reps = reps or FLEET[name][2]
        out = subprocess.run([sys.executable, __file__, "--fleet-one", name, "--reps", str(n_reps)],
                             capture_output=True, text=True, check=True)
        f = json.loads(out.stdout.strip().splitlines()[-1])
        solved = f["status"].count("solved")
        target = FLEET_TARGET.get(name)
        met = f["ok"] and solved == len(f["status"]) and (target is None or f["wall_s"] <= target)
        ok &= met
        print(f"{name:>7} {f['M']:>3} {f['U']:>4} {f['N']:>4} {f['p']:>4} {f['reps']:>4} {f['wall_s']:>8.3f} "
              f"{f['cpu_s']:>8.3f} {f['solver_s']:>8.3f} {f['sca']:>4} {solved:>3}/{len(f['status']):<3} "
              f"{f['rho']:>15.12f} {'ok' if f['ok'] else 'FAIL':>5} {f['maxrss_mib']:>10.0f}  "
              f"{'' if target is None else f'<= {target} s: ' + ('yes' if met else 'NO')}")
        print(f"        steps: {' '.join(f['status'])}")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return ok


def backend_rows(name: str, scenario: Scenario, seeds: int, backend: str) -> bool:
    """Fast path against ``solver.backend = backend`` on the same instances: walls, ρ, statuses."""
    s, other = scenario, scenario.replace(solver={"backend": backend})
    print(f"\n== {name}: fast vs {backend}, M={s.uav.count}, U={s.users.count}, N={s.time.n_slots}, seeds 0-{seeds - 1} ==")
    print(f"{'seed':>4} {'rho_fast':>10} {'rel_diff':>9} {'wall_fast_s':>11} {f'wall_{backend}_s':>12} {'ratio':>6} "
          f"{'sca':>4} {'solved':>6}")
    ok, walls_fast, walls_other = True, [], []
    for seed in range(seeds):
        inst = generate_instance(s, seed)
        fast, slow = plan_jtoratc(s, inst), plan_jtoratc(other, inst)
        rel = abs(slow.metrics.objective - fast.metrics.objective) / abs(fast.metrics.objective)
        solved = slow.sca_status.count("solved")
        ok &= rel <= 1e-6 and solved == len(slow.sca_status)
        walls_fast.append(fast.timings.wall_s)
        walls_other.append(slow.timings.wall_s)
        print(f"{seed:>4} {fast.metrics.objective:>10.6f} {rel:>9.1e} {fast.timings.wall_s:>11.3f} "
              f"{slow.timings.wall_s:>12.3f} {slow.timings.wall_s / fast.timings.wall_s:>6.1f} "
              f"{slow.sca_iterations:>4} {solved:>3}/{len(slow.sca_status):<2}")
    print(f"wall median: fast {statistics.median(walls_fast):.3f} s, {backend} {statistics.median(walls_other):.3f} s; "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"rho within 1e-6 and every SCA step Solved: {'yes' if ok else 'NO'}")
    return ok


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--large-seeds", type=int, default=3)
    parser.add_argument("--only", choices=sorted(SIZES))
    parser.add_argument("--exact-scaling", action="store_true", help="time the exact method per size and stop")
    parser.add_argument("--fleet", action="store_true", help="plan the fleet sizes of issue 23 and stop")
    parser.add_argument("--fleet-only", choices=sorted(FLEET), action="append", help="only these fleet sizes")
    parser.add_argument("--reps", type=int, help="plans per fleet size (default: 3, 1 for the largest)")
    parser.add_argument("--fleet-one", choices=sorted(FLEET), help=argparse.SUPPRESS)
    parser.add_argument("--phases", choices=sorted(FLEET), help="CPU time per planner phase for one fleet size")
    parser.add_argument("--backend", choices=["cvxpy"], help="time the fast path against this solver.backend and stop")
    args = parser.parse_args()
    if args.backend:
        name = args.only or "default"
        ok = backend_rows(name, SIZES[name], args.seeds if args.seeds != 10 else 3, args.backend)
        print("\nall targets met:", "yes" if ok else "NO")
        return
    if args.phases:
        phases(args.phases)
        return
    if args.fleet_one:
        print(json.dumps(fleet_one(args.fleet_one, args.reps or 1)))
        return
    if args.fleet:
        ok = fleet(args.fleet_only or [n for n in FLEET if n != "M100"], args.reps)
        print("\nall fleet targets met:", "yes" if ok else "NO")
        return
    if args.exact_scaling:
        exact_scaling()
        return
    ok = True
    for name, scenario in SIZES.items():
        if args.only in (None, name):
            ok &= bench(name, scenario, args.large_seeds if name == "large" else args.seeds)
    print("\nall targets met:", "yes" if ok else "NO")


if __name__ == "__main__":
    main()
