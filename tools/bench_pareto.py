"""Pareto benchmark (issue 17): 16 points of the default scenario, serial vs a 2-worker process pool.

    nice python tools/bench_pareto.py [--points 16] [--workers 2] [--method jtoratc] [--out DIR]

Each run is ``mecflight pareto`` from scratch (``fresh``; the pool's start-up is
counted). Prints both wall times, their ratio (serial / pool) and the machine
load, and checks that both runs found the same points (every metric of every
point equal: the planner is deterministic, so where a point runs must not
matter). The ε points run after the scans (their bounds come from the scans),
so the pool idles during the short tail of each phase.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from mecflight.fronts import pareto

_KEY = ("point", "kind", "w_miss", "miss_bound", "delay_s", "uav_energy_j", "offloaded_bits", "deadline_misses",
        "objective")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=16)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--method", default="jtoratc")
    parser.add_argument("--out", type=Path, default=None, help="keep the runs here (default: a temporary directory)")
    args = parser.parse_args(argv)
    root = args.out or Path(tempfile.mkdtemp(prefix="bench_pareto_"))
    walls, points = {}, {}
    for workers in (1, args.workers):
        start = time.perf_counter()
        result = pareto(None, args.points, root / f"w{workers}", method=args.method, workers=workers, fresh=True)
        walls[workers] = time.perf_counter() - start
        points[workers] = [tuple(repr(r[k]) for k in _KEY) for r in result.points]  # repr: NaN bounds compare equal
        print(f"workers {workers}: {walls[workers]:.1f} s wall for {len(result.points)} points "
              f"({len(result.front)} on the front, hypervolume {result.hypervolume:.4f})")
    same = points[1] == points[args.workers]
    ratio = walls[1] / walls[args.workers]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"speed-up serial/{args.workers} workers: {ratio:.2f}x on {os.cpu_count()} cores, load {load:.1f}; "
          f"same points: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
