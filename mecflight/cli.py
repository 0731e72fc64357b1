"""`mecflight` command line: parses, calls a typed job, prints.

Exit codes: 0 ok; 1 the job ran and failed (infeasible, violations); 2 bad
input (one line ``PATH: key: what is wrong`` on stderr); 128 + the signal when
interrupted by SIGINT, SIGTERM or SIGHUP (130, 143, 129; :mod:`mecflight.signals`).
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import re
import sys
from typing import Sequence

from rich.console import Console
from rich.table import Table

from planner.errors import InputError
from planner.methods import METHODS
from planner.model import overload_warning
from planner.solvers import BACKENDS as SOLVER_BACKENDS
from planner.plan import write_plan
from planner.scenario import Scenario

from mecflight import __version__
from mecflight import cli_args, planning
from mecflight.outputs import check_output_file
from mecflight.signals import exit_code, raise_on_signals
from mecflight.planning import PlanFailed, check_plan

__all__ = ["build_parser", "main"]

out = Console(highlight=False)
err = Console(stderr=True, highlight=False)


def _error_line(message: str) -> None:
    """One unwrapped line on stderr, whatever the terminal width."""
    sys.stderr.write(message.replace("\n", " ") + "\n")


def _metrics_table(title: str, rows: dict[str, dict[str, float]]) -> Table:
    table = Table(title=title)
    table.add_column("metric")
    for column in rows:
        table.add_column(column, justify="right")
    keys = next(iter(rows.values())).keys()
    for key in keys:
        table.add_row(key, *(_fmt(rows[c][key]) for c in rows))
    return table


def _fmt(value: float) -> str:
    if isinstance(value, int):
        return str(value)
    return f"{value:.6g}"


def cmd_scenario_init(args: argparse.Namespace) -> int:
    path = check_output_file(args.path)  # a missing directory or a directory here: one line, nothing written
    if path.exists() and not args.force:
        raise InputError(str(path), "", "already exists (use --force to overwrite)")
    scenario = Scenario.paper() if args.paper else Scenario()
    path.write_text(scenario.to_toml(), encoding="utf-8")
    which = "the paper's exact scenario (per-slot compute)" if args.paper else "the default scenario (queued compute)"
    out.print(f"wrote {which} to {path}")
    return 0


def cmd_plan(args: argparse.Namespace) -> int:
    options = {}
    if args.offloading is not None:
        options["offloading"] = args.offloading
    if args.solver is not None:
        options["solver"] = args.solver

    sink = None
    if args.rerun is not None:  # checked while parsing (cli_args.rerun_sink); parsed here for its kind
        from mecflight.viz import parse_sink

        sink = parse_sink(args.rerun)

    def progress(iteration: int, objective: float) -> None:
        err.print(f"[{args.method}] outer iteration {iteration}: objective {objective:.6f}", markup=False)

    try:
        plan = planning.plan(args.scenario, args.method, args.seed, progress=progress, **options)
    except PlanFailed as exc:
        _error_line(f"no plan: {exc}")
        return 1
    write_plan(plan, args.output)
    warning = overload_warning(plan.metrics)
    if warning is not None:
        _error_line(f"warning: {warning}")
    infeasible = plan.history["details"].get("infeasible_tasks")
    if infeasible:
        _error_line(f"warning: {len(infeasible)} tasks meet their deadline nowhere (hard deadlines); "
                    f"listed as [slot, user] in the plan's history.details.infeasible_tasks")
    timings = plan.history["timings"]
    out.print(_metrics_table(f"{plan.method} plan, seed {plan.instance.seed} ({plan.status.value})",
                             {"value": plan.metrics.to_dict()}))
    out.print(f"outer iterations {plan.history['outer_iterations']}, wall {timings['wall_s']:.3f} s, "
              f"solver {timings['solver_s']:.3f} s; wrote {args.output}")
    if sink is not None:
        from mecflight.viz import view_plan

        recorder = view_plan(plan, sink, announce=out.print)
        try:
            if sink.kind == "serve":
                out.print("serving; press Ctrl-C to stop")
                recorder.wait()
        except KeyboardInterrupt:
            pass
        finally:
            recorder.close()
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    check = check_plan(args.plan)
    out.print(_metrics_table(f"{args.plan}: {check.plan.method}", {
        "stored": check.plan.metrics.to_dict(), "recomputed": check.recomputed.to_dict()}))
    table = Table(title="constraints (worst violation per family)")
    for column in ("family", "worst", "unit", "where", "ok"):
        table.add_column(column)
    for v in check.constraints.worst.values():
        ok = v not in check.constraints.violations
        table.add_row(v.family, f"{v.amount:.3g}", v.unit, v.where, "yes" if ok else "[red]NO[/red]")
    out.print(table)
    clear = check.constraints.clearance
    if clear is not None:  # the closest any slot's straight chord comes to a no-fly zone (planner.keepout)
        out.print(f"no-fly clearance: min {clear.clearance_m:.1f} m (margin {clear.margin_m:g} m) at zone "
                  f"#{clear.zone + 1}, uav {clear.uav}, slots {clear.slot}-{clear.slot + 1}")
    bad = check.constraints.violations
    if not check.metrics_match:
        _error_line(f"{args.plan}: metrics: stored values differ from the recomputed ones")
    if bad:
        _error_line(f"{args.plan}: {len(bad)} constraint famil{'y' if len(bad) == 1 else 'ies'} violated; first: {bad[0]}")
    else:
        out.print("0 violations")
    return 1 if bad or not check.metrics_match else 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit 2, for every subcommand.

    A bad flag value is ``FLAG: VALUE: what is wrong`` (as :class:`InputError` words it); any other
    usage error is ``mecflight sitl: … (see `mecflight sitl --help`)``. Abbreviated long options
    are refused on every parser (subparsers are made by this class, so they inherit it): with
    abbreviations ``compare --seed 3`` silently meant ``--seeds 3``.
    """

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        self.set_defaults(_parser=self)  # the deepest subcommand's parser wins: it names unknown options

    def parse_args(self, args=None, namespace=None):  # type: ignore[override]
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            getattr(parsed, "_parser", self).unknown(extras)
        return parsed

    def unknown(self, extras: list[str]) -> None:
        first = extras[0]
        if not first.startswith("-") or first == "-":
            self.error(f"unexpected argument {first!r}")
        flag = first.split("=", 1)[0]
        known = [s for a in self._actions for s in a.option_strings if s.startswith("--")]
        # What an abbreviation would have meant first (--seed for compare's --seeds), else the nearest spelling.
        close = sorted(s for s in known if s.startswith(flag)) or difflib.get_close_matches(flag, known, n=1)
        hint = f"; did you mean {' or '.join(close)}?" if close else ""
        _error_line(f"{flag}: unrecognized option of `{self.prog}`{hint} (see `{self.prog} --help`)")
        sys.exit(2)

    def error(self, message: str):  # type: ignore[override]
        match = re.fullmatch(r"argument (?P<name>[^:]+): (?P<problem>.*)", message, flags=re.S)
        action = None if match is None else next(
            (a for a in self._actions if a.option_strings and "/".join(a.option_strings) == match["name"]), None)
        if action is not None:
            flag = next((s for s in action.option_strings if s.startswith("--")), action.option_strings[0])
            _error_line(f"{flag}: {match['problem']}")
        else:
            _error_line(f"{self.prog}: {message} (see `{self.prog} --help`)")
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mecflight", description="Plan, compare and fly multi-UAV MEC missions (JTORATC).")
    parser.add_argument("--version", action="version", version=f"mecflight {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    scen = sub.add_parser("scenario", help="scenario files")
    scen_sub = scen.add_subparsers(dest="scenario_command", required=True, metavar="ACTION")
    init = scen_sub.add_parser("init", help="write the paper's default scenario as TOML")
    init.add_argument("path", nargs="?", default="scenario.toml")
    init.add_argument("--force", action="store_true", help="overwrite an existing file")
    init.add_argument("--paper", action="store_true",
                      help="the paper's exact setting: compute.occupancy = \"per-slot\" (eq. 4: every slot a fresh "
                           "f_max per server) instead of the default \"queued\"")
    init.set_defaults(func=cmd_scenario_init)

    plan = sub.add_parser("plan", help="plan a mission and write PLAN.json")
    plan.add_argument("scenario", nargs="?", default=None, help="scenario TOML (default: the embedded paper default)")
    plan.add_argument("--method", default=_default_method(), choices=sorted(METHODS))
    plan.add_argument("--seed", type=cli_args.non_negative_int, default=0, help="instance seed, ≥ 0 (default 0)")
    plan.add_argument("--offloading", choices=["auto", "exact", "search", "assignment", "rounding"], default=None,
                      help="P1.1 solver (default auto: exact where it fits the budget, else search)")
    plan.add_argument("--solver", default=None, choices=list(SOLVER_BACKENDS),
                      help="convex solver: the offloading LP takes any; the trajectory step takes clarabel or scs; "
                           "cvxpy: CPU shares and trajectory steps through the readable cvxpy formulation")
    plan.add_argument("-o", "--output", type=cli_args.output_file, default="plan.json",
                      help="where the plan goes (default plan.json); its directory must exist")
    plan.add_argument("--rerun", type=cli_args.rerun_sink, default=None, metavar="SINK", help="also show the plan in rerun: spawn, serve or save:PATH.rrd")
    plan.set_defaults(func=cmd_plan)

    ev = sub.add_parser("evaluate", help="re-compute a plan's metrics and check its constraints")
    ev.add_argument("plan")
    ev.set_defaults(func=cmd_evaluate)

    for module_name in _COMMAND_MODULES:
        importlib.import_module(module_name).add_parsers(sub)
    return parser


# Modules that each register their own subcommands via add_parsers(subparsers).
_COMMAND_MODULES: tuple[str, ...] = ("mecflight.cli_view", "mecflight.cli_experiments", "mecflight.cli_fly",
                                     "mecflight.cli_sitl", "mecflight.cli_pareto", "mecflight.cli_export",
                                     "mecflight.cli_trial")


def _default_method() -> str:
    return "jtoratc" if "jtoratc" in METHODS else "local"


# Library errors name the parameter (``offloading``); the command line names its flag.
_FLAG_OF = {"method": "--method", "seed": "--seed", "output": "--output", "offloading": "--offloading", "values": "--values", "seeds": "--seeds",
            "methods": "--methods", "objectives": "--objectives", "points": "--points", "workers": "--workers",
            "cluster": "--cluster", "connect_timeout": "--connect-timeout", "backend": "--backend",
            "connect": "--connect", "speedup": "--speedup", "out_dir": "--out", "personality": "--personality",
            "signing_key": "--signing-key-file", "link_faults": "--link-faults", "link_loss_s": "--link-loss-s",
            "give_up_s": "--give-up-s", "edge_executor": "--edge-executor", "rerun": "--rerun"}


def _as_flag(exc: InputError) -> InputError:
    flag = _FLAG_OF.get(exc.source)
    return InputError(flag, exc.key, exc.problem) if flag else exc


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a usage error (its line is printed), --help or --version: a status, as from a job
        return 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 2
    try:
        # Installed whatever the parent left: a job started with `&` from a script inherits SIGINT ignored.
        with raise_on_signals():
            return args.func(args)
    except InputError as exc:
        _error_line(str(_as_flag(exc)))
        return 2
    except KeyboardInterrupt as exc:
        err.print("interrupted")
        return exit_code(exc)


if __name__ == "__main__":
    sys.exit(main())
