"""`mecflight pareto`: parse, call :func:`mecflight.fronts.pareto`, print the front."""

from __future__ import annotations

import argparse

from rich.table import Table

from planner.methods import DEFAULT_METHOD
from planner.scenario import load_scenario

from mecflight import fronts as job
from mecflight.cli import args as cli_args
from mecflight.cli.console import ProgressBar, out

__all__ = ["add_parsers", "cmd_pareto"]


def cmd_pareto(args: argparse.Namespace) -> int:
    points, seed = args.points, args.seed
    scenario = load_scenario(args.scenario)  # a bad file is the one line printed, not a bar and then the line
    cli_args.check_reachable("--cluster", args.cluster, args.connect_timeout)
    with ProgressBar(f"pareto {args.method}") as bar:
        result = job.pareto(scenario, points, args.out, objectives=args.objectives, method=args.method,
                            seed=seed, workers=args.workers, cluster=args.cluster, fresh=args.fresh, progress=bar,
                            connect_timeout_s=args.connect_timeout)
    table = Table(title=f"{args.method} front, seed {seed}: {len(result.front)} non-dominated plans")
    for name in ("point", "kind", "w delay/energy/bits/miss", "ε misses", "delay s", "energy kJ", "offload Gbit",
                 "misses", "plan"):
        table.add_column(name, justify="left" if name in ("kind", "plan") else "right")
    for r in result.front:
        star = " ★" if r["kind"] == "default" else ""
        bound = "—" if r["miss_bound"] != r["miss_bound"] else f"{r['miss_bound']:g}"
        table.add_row(str(r["point"]), r["kind"] + star,
                      "/".join(f"{r[c]:.2f}" for c in ("w_delay", "w_energy", "w_bits", "w_miss")), bound,
                      f"{r['delay_s']:.1f}", f"{r['uav_energy_j'] * 1e-3:.2f}", f"{r['offloaded_bits'] * 1e-9:.3f}",
                      f"{r['deadline_misses']:g}", r["plan"])
    out.print(table)
    default = "not planned" if result.default is None else (
        "on the front" if any(r["point"] == result.default["point"] for r in result.front) else "dominated")
    out.print(f"{len(result.points)} points ({result.computed} run, {result.resumed} resumed): "
              f"{len(result.front)} on the front, {result.dominated} dominated filtered, {result.failed} without a flyable plan; "
              f"default-weight plan {default}; hypervolume {result.hypervolume:.4f} (reference {job.REFERENCE} "
              f"on normalised axes)")
    out.print(f"wrote {result.csv_path}, {result.summary_path}" + "".join(f", {p}" for p in result.figures))
    for row in result.errors:
        out.print(f"error: point {row['point']}: {row['error']} (not written; re-run retries)", markup=False)
    return 1 if result.errors else 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pareto", help="the trade-off front of one method: pareto.csv of flyable plans and a figure",
                       description="One anchor per objective, weight scans of ρ's terms scaled by the anchors' "
                                   "ranges, and ε-constraints on deadline misses (docs/model.md, Pareto fronts); "
                                   "writes DIR/pareto.csv (non-dominated "
                                   "plans only), DIR/points.csv (every point, for resume), DIR/pareto.json, "
                                   "DIR/pareto.png/.svg and DIR/plans/*.json.")
    p.add_argument("scenario", nargs="?", default=None, help="scenario TOML (default: the embedded default)")
    p.add_argument("--points", type=cli_args.int_at_least(2), default=16, metavar="N",
                   help="weight/bound points to plan, ≥ 2 (default 16)")
    p.add_argument("--objectives", type=cli_args.objective_list, default="delay,energy,bits,misses",
                   help="two to four of delay,energy,bits,misses (default all four)")
    p.add_argument("--method", type=cli_args.method_name, default=DEFAULT_METHOD, help=f"planning method (default {DEFAULT_METHOD})")
    p.add_argument("--seed", type=cli_args.non_negative_int, default=0, help="instance seed, ≥ 0 (default 0)")
    p.add_argument("--out", type=cli_args.output_dir, default="pareto", metavar="DIR",
                   help="output directory (default pareto/; its parent must exist)")
    p.add_argument("--workers", type=cli_args.positive_int, default=None, metavar="N",
                   help="local worker processes (default: CPU count; 1 = serial)")
    p.add_argument("--cluster", type=cli_args.dask_address, default=None, metavar="ADDRESS", help="Dask scheduler, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--connect-timeout", type=cli_args.seconds, default=30.0, metavar="SECONDS",
                   help="how long to wait for the Dask scheduler (default 30)")
    p.add_argument("--fresh", action="store_true", help="recompute instead of resuming from DIR/points.csv")
    p.set_defaults(func=cmd_pareto)
