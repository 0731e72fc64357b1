"""Planner benchmark (issue 3): wall vs solver time, iterations and objectives.

    python tools/bench_planner.py [--seeds 5] [--only default|large]

Targets on the 2-core machine: default ≤ 2 s median wall, large ≤ 60 s,
wall ÷ solver ≤ 2, assignment ≤ rounding on every seed, JTORATC well below local.
"""

from __future__ import annotations

import argparse
import statistics

from planner.instance import generate_instance
from planner.jtoratc import plan_jtoratc
from planner.local import plan_local
from planner.scenario import Scenario

SIZES = {
    "default": Scenario(),
    "large": Scenario().replace(uav={"count": 6}, users={"count": 40}, time={"n_slots": 100, "horizon_s": 100.0}),
}


def bench(name: str, scenario: Scenario, seeds: int) -> bool:
    s = scenario
    print(f"\n== {name}: M={s.uav.count}, U={s.users.count}, N={s.time.n_slots}, {seeds} seeds ==")
    print(f"{'seed':>4} {'strategy':>10} {'wall_s':>8} {'solver_s':>9} {'ratio':>6} {'outer':>5} {'sca':>4} {'objective':>10} {'local':>8}")
    ok = True
    walls: dict[str, list[float]] = {"assignment": [], "rounding": []}
    ratios: list[float] = []
    for seed in range(seeds):
        inst = generate_instance(s, seed)
        local = plan_local(s, inst).metrics.objective
        objective = {}
        for strategy in ("assignment", "rounding"):
            r = plan_jtoratc(s, inst, offloading=strategy)
            t = r.timings
            ratio = t.wall_s / t.solver_s if t.solver_s else float("inf")
            walls[strategy].append(t.wall_s)
            ratios.append(ratio)
            objective[strategy] = r.metrics.objective
            print(f"{seed:>4} {strategy:>10} {t.wall_s:>8.3f} {t.solver_s:>9.3f} {ratio:>6.2f} {r.outer_iterations:>5} "
                  f"{r.sca_iterations:>4} {r.metrics.objective:>10.6f} {local:>8.4f}")
        if objective["assignment"] > objective["rounding"] + 1e-9:
            print(f"     seed {seed}: assignment {objective['assignment']:.6f} > rounding {objective['rounding']:.6f}")
            ok = False
    for strategy, values in walls.items():
        print(f"median wall ({strategy}): {statistics.median(values):.3f} s")
    print(f"median wall ÷ solver: {statistics.median(ratios):.2f} (max {max(ratios):.2f})")
    return ok


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--only", choices=sorted(SIZES))
    args = parser.parse_args()
    ok = True
    for name, scenario in SIZES.items():
        if args.only in (None, name):
            ok &= bench(name, scenario, args.seeds)
    print("\nassignment <= rounding on every seed:", "yes" if ok else "NO")


if __name__ == "__main__":
    main()
