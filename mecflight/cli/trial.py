"""``mecflight trial``: parse, call :func:`mecflight.trial.trial`, print the table (docs/flying.md, Trials)."""

from __future__ import annotations

import argparse
import math
import sys

from rich.table import Table

from planner.errors import InputError

from mecflight.trial import POLICIES, summary, trial
from mecflight.cli.console import err, out

__all__ = ["add_parsers", "cmd_trial"]



def add_parsers(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "trial", help="fly every (world, policy, seed) in virtual time, write trial.csv",
        description="Open loop, closed loop and a clairvoyant plan, each flown in every world and seed in virtual "
                    "time; DIR/trial.csv gets one row per flight and resumes.")
    p.add_argument("source", nargs="?", default=None, metavar="SCENARIO",
                   help="scenario TOML (default: the embedded default scenario, queued compute)")
    # Checked in cmd_trial, not by argparse: a misspelt option is then named before a missing --world.
    p.add_argument("--world", action="append", metavar="W.toml", help="a world file (needed); repeat for more")
    p.add_argument("--policies", default=",".join(POLICIES), metavar="P,P",
                   help=f"comma-separated, of {', '.join(POLICIES)} (default all)")
    p.add_argument("--seeds", default="0-4", metavar="A-B", help="seeds, e.g. 0-4 or 0,3 (default 0-4)")
    p.add_argument("--speedup", default="max", choices=["max"], help="virtual time (the only choice)")
    p.add_argument("--out", default="trial", metavar="DIR", help="where trial.csv goes (default ./trial)")
    p.add_argument("--workers", type=int, default=1, metavar="N", help="processes (default 1)")
    p.add_argument("--cluster", default=None, metavar="tcp://HOST:PORT", help="run the flights on a Dask scheduler")
    p.add_argument("--fresh", action="store_true", help="ignore an existing trial.csv and start over")
    p.add_argument("--replan-every", type=int, default=10, metavar="K", help="closed loop: replan every K slots")
    p.add_argument("--replan-budget-s", type=float, default=2.0, metavar="S", help="closed loop: replan latency budget")
    p.set_defaults(func=cmd_trial)
    return p


def _fmt(x, digits: int = 4) -> str:
    if isinstance(x, bool):
        return "yes" if x else "[red]no[/red]"
    if isinstance(x, float):
        return "-" if math.isnan(x) else f"{x:.{digits}f}"
    return str(x)


def cmd_trial(args: argparse.Namespace) -> int:
    def progress(done: int, total: int) -> None:
        err.print(f"trial: {done}/{total} flights")

    if not args.world:
        raise InputError("--world", "", "at least one world file is needed (repeat --world for more)")
    result = trial(args.source, args.world, args.policies, args.seeds, args.out, speedup=args.speedup,
                   workers=args.workers, cluster=args.cluster, fresh=args.fresh, replan_every=args.replan_every,
                   replan_budget_s=args.replan_budget_s, progress=progress)
    table = Table(title="trial: realised ρ (true tasks' weights), mean over seeds")
    for col in ("world", "policy", "seeds", "rho_mean", "misses", "lost", "replans", "rejected", "landed", "speed_ok"):
        table.add_column(col, justify="right")
    for row in summary(result.rows):
        table.add_row(*(_fmt(row[c]) for c in ("world", "policy", "seeds", "rho_mean", "misses", "lost", "replans",
                                               "rejected", "landed", "speed_ok")))
    out.print(table)
    out.print(f"wrote {result.csv_path} ({result.computed} flown, {result.resumed} resumed)")
    for e in result.errors:
        sys.stderr.write(f"{e['world']} {e['policy']} seed {e['seed']}: {e['error']}\n")
    return 1 if result.errors else 0
