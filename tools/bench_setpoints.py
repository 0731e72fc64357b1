"""Benchmark setpoint generation (ruckig segments sampled by numpy) for the default mission.

    python tools/bench_setpoints.py               # 10 runs of the default scenario's local plan
    python tools/bench_setpoints.py --runs 30

Prints the best and median wall time of ``mecflight.setpoints.generate_setpoints`` and their ratio to the
target, 100 ms for the default mission (2 UAVs, 50 slots, 20 Hz). A test once held that target; on a loaded
machine it failed for want of CPU, not of speed, so it lives here.
"""

from __future__ import annotations

import argparse
import statistics
import time

TARGET_S = 0.1


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=10, help="timed runs after one warm-up (default 10)")
    args = p.parse_args()
    from mecflight.planning import plan as plan_mission
    from mecflight.setpoints import generate_setpoints
    from planner.scenario import Scenario

    plan = plan_mission(Scenario(), "local", 0)
    generate_setpoints(plan)  # warm-up: imports, ruckig's first call
    times = []
    for _ in range(max(1, args.runs)):
        t0 = time.perf_counter()
        generate_setpoints(plan)
        times.append(time.perf_counter() - t0)
    best, median = min(times), statistics.median(times)
    print(f"generate_setpoints, default mission: best {best * 1e3:.1f} ms, median {median * 1e3:.1f} ms "
          f"over {len(times)} runs; target {TARGET_S * 1e3:.0f} ms: best/target = {best / TARGET_S:.2f}")


if __name__ == "__main__":
    main()
