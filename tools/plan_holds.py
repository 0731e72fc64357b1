"""Does the plan hold when flown? Plan, fly on the built-in SITL, compare planned with realised.

For each compute model (``queued``, the default; ``per-slot``, the paper's
eq. 4), method and seed: plan the default scenario, fly it with the dispatcher
(sampled channel: fading and shadowing on, flown positions) and record the
planned and the realised delay, deadline misses and ρ (``report.realized``).
Prints the markdown tables of docs/results.md §"Does the plan hold when
flown?" and writes one CSV row per flight.

    python tools/plan_holds.py --seeds 5                         # JTORATC, both models
    python tools/plan_holds.py --seeds 5 --methods all --models queued
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import tempfile
import time
from pathlib import Path

from planner.methods import METHODS
from planner.scenario import Scenario

from mecflight.planning import plan as plan_mission
from mecflight.flying import fly

COLUMNS = ["model", "method", "seed", "planned_objective", "realized_objective", "planned_delay_s", "realized_delay_s",
           "delay_ratio", "planned_misses", "realized_misses", "tasks", "tracking_rms_m", "wall_s"]


def _speedup(text: str) -> float | str:
    return text if text == "max" else float(text)


def run(models: list[str], methods: list[str], seeds: int, speedup: float | str, port_offset: int) -> list[dict]:
    rows = []
    for model in models:
        scenario = Scenario() if model == "queued" else Scenario.paper()
        for method in methods:
            for seed in range(seeds):
                plan = plan_mission(scenario, method, seed)
                t0 = time.perf_counter()
                with tempfile.TemporaryDirectory() as out:
                    report = fly(plan, speedup=speedup, out_dir=out, sitl_port_offset=port_offset)
                wall = time.perf_counter() - t0
                if not report.ok:
                    raise SystemExit(f"{model} {method} seed {seed}: flight failed: {report.data.get('error')}")
                planned, realized = report.data["planned"], report.data["realized"]
                row = {
                    "model": model, "method": method, "seed": seed,
                    "planned_objective": planned["objective"], "realized_objective": realized["objective"],
                    "planned_delay_s": planned["delay_s"], "realized_delay_s": realized["delay_s"],
                    "delay_ratio": realized["delay_s"] / planned["delay_s"],
                    "planned_misses": planned["deadline_misses"], "realized_misses": realized["deadline_misses"],
                    "tasks": report.data["jobs"]["total"],
                    "tracking_rms_m": max(u["tracking_rms_m"] for u in report.data["uavs"]), "wall_s": wall,
                }
                rows.append(row)
                print(f"{model:8s} {method:8s} seed {seed}: delay x{row['delay_ratio']:.3f}, misses "
                      f"{row['planned_misses']} -> {row['realized_misses']}, rho {row['planned_objective']:.4f} -> "
                      f"{row['realized_objective']:.4f} ({wall:.1f} s)", file=sys.stderr, flush=True)
    return rows


def tables(rows: list[dict]) -> str:
    lines = ["| model | method | seed | planned delay s | realised delay s | ratio | misses planned → realised "
             "(% of tasks) | ρ planned | ρ realised |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        dm = 100.0 * (r["realized_misses"] - r["planned_misses"]) / r["tasks"]
        lines.append(f"| {r['model']} | {r['method']} | {r['seed']} | {r['planned_delay_s']:.0f} | "
                     f"{r['realized_delay_s']:.0f} | ×{r['delay_ratio']:.3f} | {r['planned_misses']} → "
                     f"{r['realized_misses']} ({dm:+.1f} %) | {r['planned_objective']:.4f} | "
                     f"{r['realized_objective']:.4f} |")
    by = {}
    for r in rows:
        by.setdefault((r["model"], r["method"]), []).append(r)
    lines += ["", "| model | method | seeds | ρ planned (mean) | ρ realised (mean) | delay ratio (min–max) |",
              "|---|---|---|---|---|---|"]
    for (model, method), rs in by.items():
        ratios = [r["delay_ratio"] for r in rs]
        lines.append(f"| {model} | {method} | {len(rs)} | {statistics.mean(r['planned_objective'] for r in rs):.4f} | "
                     f"{statistics.mean(r['realized_objective'] for r in rs):.4f} | "
                     f"×{min(ratios):.3f}–×{max(ratios):.3f} |")
    queued = {(r["method"], r["seed"]): r for r in rows if r["model"] == "queued"}
    paper = {(r["method"], r["seed"]): r for r in rows if r["model"] == "per-slot"}
    pairs = [(queued[k]["realized_objective"] - paper[k]["realized_objective"]) for k in queued if k in paper]
    if pairs:
        lines += ["", f"Paired realised ρ, queued plan − per-slot plan, over {len(pairs)} flights: mean "
                      f"{statistics.mean(pairs):+.4f} (min {min(pairs):+.4f}, max {max(pairs):+.4f}); lower on "
                      f"{sum(p < 0 for p in pairs)} of {len(pairs)}."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5, help="seeds 0..K-1 (default 5)")
    p.add_argument("--methods", default="jtoratc", help="comma-separated, or all (default jtoratc)")
    p.add_argument("--models", default="queued,per-slot", help="compute models (default queued,per-slot)")
    p.add_argument("--speedup", type=_speedup, default=20.0, help="flight speed-up, or max (default 20)")
    p.add_argument("--port-offset", type=int, default=600, help="built-in SITL port offset (default 600)")
    p.add_argument("--csv", type=Path, default=None, help="also write the rows here")
    args = p.parse_args(argv)
    methods = sorted(METHODS) if args.methods == "all" else args.methods.split(",")
    rows = run(args.models.split(","), methods, args.seeds, args.speedup, args.port_offset)
    if args.csv is not None:
        with open(args.csv, "w", newline="") as fh:
            writer = csv.DictWriter(fh, COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
    print(tables(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
