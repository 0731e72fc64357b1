"""Sweep benchmark (issue 4): all five sweeps × 8 methods × K seeds, 1 worker vs 2.

    nice python tools/bench_sweep.py [--seeds 10] [--workers 1,2] [--out DIR] [--sweeps uavs,cpu,...]

Each sweep runs as ``mecflight sweep NAME`` would (``fresh``: nothing resumed),
once per worker count: 1 is the serial in-process path, more is the
process pool (its start-up is counted). Reports the wall time per sweep and
in total, the speed-up of the largest worker count over 1 (target ≥ 1.7× on
the 2-core machine) and the machine load, and checks that every worker count
wrote the same CSV (all columns but ``runtime_s``). The figures of the last
worker count are kept in ``OUT/w<N>/`` (``docs/figures/`` is a copy of one).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
import time
from pathlib import Path

from mecflight import sweeps as experiments
from planner.experiments import SWEEPS, get_sweep


def _metric_rows(path: Path) -> list[dict]:
    with path.open(newline="") as fh:
        return [{k: v for k, v in r.items() if k != "runtime_s"} for r in csv.DictReader(fh)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--workers", default="1,2", help="worker counts to time, e.g. 1,2")
    parser.add_argument("--sweeps", default=",".join(SWEEPS))
    parser.add_argument("--out", default=None, help="keep CSVs and figures here (default: a temporary directory)")
    args = parser.parse_args(argv)
    counts = [int(w) for w in args.workers.split(",")]
    names = [get_sweep(n).name for n in args.sweeps.split(",")]
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    cores = os.cpu_count()
    print(f"{len(names)} sweeps × 8 methods × {args.seeds} seeds on {cores} cores; output in {root}")
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    wall: dict[int, dict[str, float]] = {}
    busy: dict[int, float] = {}  # Σ runtime_s of the cells: the planning time itself
    cells: dict[str, int] = {}
    for count in counts:
        wall[count] = {}
        busy[count] = 0.0
        for name in names:
            start = time.perf_counter()
            result = experiments.sweep(name, None, None, args.seeds, root / f"w{count}", workers=count, fresh=True,
                                       figure=count == counts[-1])
            wall[count][name] = time.perf_counter() - start
            cells[name] = len(result.rows)
            busy[count] += sum(float(r["runtime_s"]) for r in result.rows)
            if result.errors:
                print(f"  {name}: {len(result.errors)} cells raised: {result.errors[0]['error']}", file=sys.stderr)
                return 1
            print(f"  workers={count} {name:>10}: {cells[name]:4d} cells, {wall[count][name]:7.1f} s", flush=True)
    print(f"load average after:  {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print()
    header = "| sweep | cells | " + " | ".join(f"{c} worker{'s' if c > 1 else ''} (s)" for c in counts) + " |"
    print(header)
    print("|" + "---|" * (2 + len(counts)))
    for name in names:
        print(f"| {name} | {cells[name]} | " + " | ".join(f"{wall[c][name]:.1f}" for c in counts) + " |")
    totals = {c: sum(wall[c].values()) for c in counts}
    print(f"| **all five** | {sum(cells.values())} | " + " | ".join(f"**{totals[c]:.1f}**" for c in counts) + " |")
    ok = True
    if len(counts) > 1:
        base, best = counts[0], counts[-1]
        speedup = totals[base] / totals[best]
        print(f"\nspeed-up {best} workers over {base}: {speedup:.2f}× (target ≥ 1.7×)")
        for c in counts:
            print(f"  {c} worker(s): Σ cell runtime {busy[c]:.1f} s in {totals[c]:.1f} s wall → "
                  f"{busy[c] / totals[c]:.2f} cells' worth of planning at a time")
        for name in names:
            same = _metric_rows(root / f"w{base}" / f"{name}.csv") == _metric_rows(root / f"w{best}" / f"{name}.csv")
            ok &= same
            if not same:
                print(f"  {name}: the CSVs of {base} and {best} workers differ!")
        print("CSVs identical across worker counts" if ok else "CSV MISMATCH")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
