"""Benchmark setpoint generation (ruckig segments sampled by numpy) for the default mission.

    python tools/bench_setpoints.py               # 10 runs of the default scenario's local plan
    python tools/bench_setpoints.py --runs 30

Prints the best and median wall time of ``mecflight.setpoints.generate_setpoints`` for a timeline made afresh
(its segment cache cleared before each run) and the best's ratio to the target, 100 ms for the default mission
(2 UAVs, 50 slots, 20 Hz); then the same for the flight's second timeline, from homes a few millimetres off the
start points, which reuses the first one's start-independent segments. A test once held the target; on a loaded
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
    import numpy as np

    from mecflight.planning import plan as plan_mission
    from mecflight.setpoints import clear_segment_cache, generate_setpoints
    from planner.scenario import Scenario

    plan = plan_mission(Scenario(), "local", 0)
    homes = np.asarray(plan.scenario.uav.start_pos_m, dtype=float) + 0.003
    generate_setpoints(plan)  # warm-up: imports, ruckig's first call
    afresh, reused = [], []
    for _ in range(max(1, args.runs)):
        clear_segment_cache()
        afresh.append(_timed(lambda: generate_setpoints(plan)))
        reused.append(_timed(lambda: generate_setpoints(plan, start_pos_m=homes)))
    best = min(afresh)
    print(f"generate_setpoints, default mission: best {best * 1e3:.1f} ms, median {statistics.median(afresh) * 1e3:.1f} ms "
          f"over {len(afresh)} runs; target {TARGET_S * 1e3:.0f} ms: best/target = {best / TARGET_S:.2f}")
    print(f"the second timeline, from the measured homes (segments reused): best {min(reused) * 1e3:.1f} ms, "
          f"median {statistics.median(reused) * 1e3:.1f} ms")


def _timed(f) -> float:
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()
