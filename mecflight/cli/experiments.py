"""`mecflight compare` and `mecflight sweep`: parse, call :mod:`mecflight.sweeps`, print."""

from __future__ import annotations

import argparse
import math
import sys

from rich.table import Table

from planner.experiments import METRICS, SWEEPS, Summary, paired_difference, parse_values
from planner.scenario import load_scenario

from mecflight import sweeps
from mecflight.cli import args as cli_args
from mecflight.cli.console import ProgressBar, out

__all__ = ["add_parsers", "cmd_compare", "cmd_sweep"]


# metric -> (column header, scale, decimals)
_COLUMNS = {
    "objective": ("objective", 1.0, 4),
    "delay_s": ("delay s", 1.0, 1),
    "uav_energy_j": ("energy kJ", 1e-3, 2),
    "offloaded_bits": ("offload Gbit", 1e-9, 3),
    "deadline_misses": ("misses", 1.0, 1),
    "runtime_s": ("runtime s", 1.0, 2),
}


def _pm(summary: Summary, metric: str) -> str:
    mean, half = summary.mean[metric], summary.half[metric]
    if not math.isfinite(mean):
        return "—"
    _, scale, digits = _COLUMNS[metric]
    return f"{mean * scale:.{digits}f}±{half * scale:.{digits}f}"


def _report(result: sweeps.ExperimentResult) -> int:
    for row in result.failed:
        where = f", value {row['value']:g}" if "value" in row else ""
        sys.stderr.write(f"warning: {row['method']}, seed {row['seed']}{where}: no plan (NaN row)\n")
    for row in result.errors:
        where = f", value {row['value']:g}" if "value" in row else ""
        sys.stderr.write(f"error: {row['method']}, seed {row['seed']}{where}: {row['error']} (not written; re-run retries)\n")
    return 1 if result.errors else 0


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=cli_args.positive_int, default=10, metavar="K",
                        help="instances 0..K-1 (default 10)")
    parser.add_argument("--out", type=cli_args.output_dir, default="results", metavar="DIR",
                        help="output directory (default results/; its parent must exist)")
    parser.add_argument("--methods", type=cli_args.method_list, default=None,
                        help="comma-separated subset (default: all eight)")
    parser.add_argument("--workers", type=cli_args.positive_int, default=None, metavar="N",
                        help="local worker processes (default: CPU count; 1 = serial in this process)")
    parser.add_argument("--cluster", type=cli_args.dask_address, default=None, metavar="ADDRESS",
                        help="Dask scheduler, e.g. tcp://10.0.0.5:8786, instead of local processes")
    parser.add_argument("--connect-timeout", type=cli_args.seconds, default=30.0, metavar="SECONDS",
                        help="how long to wait for the Dask scheduler (default 30)")
    parser.add_argument("--fresh", action="store_true", help="recompute instead of resuming from the CSV")


def cmd_compare(args: argparse.Namespace) -> int:
    seeds = args.seeds
    scenario = load_scenario(args.scenario)  # a bad file is the one line printed, not a bar and then the line
    cli_args.check_reachable("--cluster", args.cluster, args.connect_timeout)
    with ProgressBar("compare") as bar:
        result = sweeps.compare(scenario, seeds, args.out, methods=args.methods, workers=args.workers,
                                cluster=args.cluster, fresh=args.fresh, progress=bar,
                                connect_timeout_s=args.connect_timeout)
    table = Table(title=f"compare: mean ± 95 % interval over {seeds} seeds")
    table.add_column("method")
    for metric in METRICS:
        table.add_column(_COLUMNS[metric][0], justify="right")
    table.add_column("Δobjective vs jtoratc (paired); seeds lower", justify="right")
    paired = paired_difference(result.rows)
    best = min((s for s in result.summary if math.isfinite(s.mean["objective"])),
               key=lambda s: s.mean["objective"], default=None)
    for s in result.summary:
        name = f"[bold]{s.method}[/bold]" if s is best else s.method
        mean, half, n, wins = paired.get((s.value, s.method), (math.nan, math.nan, 0, 0))
        delta = "—" if s.method == "jtoratc" or n == 0 else f"{mean:+.4f}±{half:.4f}, {wins}/{n} seeds"
        table.add_row(name, *(_pm(s, m) for m in METRICS), delta)
    out.print(table)
    out.print(f"{result.computed} cells run, {result.resumed} resumed; wrote {result.csv_path}")
    return _report(result)


def cmd_sweep(args: argparse.Namespace) -> int:
    seeds = args.seeds
    spec = sweeps.get_sweep(args.name)
    parse_values(spec, args.values)  # --values depends on NAME (whole numbers for uavs): checked here, first
    scenario = load_scenario(args.scenario)
    cli_args.check_reachable("--cluster", args.cluster, args.connect_timeout)
    with ProgressBar(f"sweep {spec.name}") as bar:
        result = sweeps.sweep(spec.name, scenario, args.values, seeds, args.out, methods=args.methods,
                              workers=args.workers, cluster=args.cluster, fresh=args.fresh, progress=bar,
                              connect_timeout_s=args.connect_timeout)
    values = sorted({s.value for s in result.summary})
    table = Table(title=f"sweep {spec.name}: objective, mean ± 95 % interval over {seeds} seeds")
    table.add_column(spec.label)
    for v in values:
        table.add_column(f"{v:g}", justify="right")
    by = {(s.method, s.value): s for s in result.summary}
    methods = list(dict.fromkeys(s.method for s in result.summary))
    for method in methods:
        table.add_row(method, *(_pm(by[(method, v)], "objective") if (method, v) in by else "—" for v in values))
    out.print(table)
    paths = ", ".join(str(p) for p in (result.csv_path, *result.figures))
    out.print(f"{result.computed} cells run, {result.resumed} resumed; wrote {paths}")
    return _report(result)


def add_parsers(sub: argparse._SubParsersAction) -> None:
    compare = sub.add_parser("compare", help="all eight methods on K seeded instances: a table and compare.csv")
    compare.add_argument("scenario", nargs="?", default=None,
                         help="scenario TOML (default: the embedded default, queued compute)")
    _common(compare)
    compare.set_defaults(func=cmd_compare)

    sweep = sub.add_parser("sweep", help="one of the paper's five experiments: NAME.csv and a four-panel figure",
                           description="Sweeps: " + "; ".join(f"{k} ({v.label}, default {','.join(f'{x:g}' for x in v.defaults)})"
                                                              for k, v in SWEEPS.items()))
    sweep.add_argument("name", metavar="NAME", help=f"one of: {', '.join(SWEEPS)}")
    sweep.add_argument("scenario", nargs="?", default=None,
                       help="scenario TOML (default: the embedded default, queued compute)")
    sweep.add_argument("--values", default=None, help="comma-separated grid, in the sweep's unit (see above)")
    _common(sweep)
    sweep.set_defaults(func=cmd_sweep)
