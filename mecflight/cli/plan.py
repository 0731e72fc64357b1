"""`mecflight scenario init`, `mecflight plan` and `mecflight evaluate`: parse, call :mod:`mecflight.planning`, print."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.table import Table

from planner.errors import InputError
from planner.methods import DEFAULT_METHOD, METHODS
from planner.model import overload_warning
from planner.solvers import BACKENDS as SOLVER_BACKENDS
from planner.plan import write_plan
from planner.scenario import Scenario

from mecflight import planning
from mecflight.cli import args as cli_args
from mecflight.cli.console import err, error_line, metrics_table, out
from mecflight.outputs import check_output_file
from mecflight.planning import PlanFailed, check_plan

__all__ = ["add_parsers", "cmd_evaluate", "cmd_plan", "cmd_scenario_init"]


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
    if args.scenario is not None and Path(args.output).resolve() == Path(args.scenario).resolve():
        raise InputError("--output", str(args.output), "is the scenario being planned; give the plan another path")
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
        error_line(f"no plan: {exc}")
        return 1
    write_plan(plan, args.output)
    warning = overload_warning(plan.metrics)
    if warning is not None:
        error_line(f"warning: {warning}")
    infeasible = plan.history["details"].get("infeasible_tasks")
    if infeasible:
        error_line(f"warning: {len(infeasible)} tasks meet their deadline nowhere (hard deadlines); "
                    f"listed as [slot, user] in the plan's history.details.infeasible_tasks")
    timings = plan.history["timings"]
    out.print(metrics_table(f"{plan.method} plan, seed {plan.instance.seed} ({plan.status.value})",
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
    out.print(metrics_table(f"{args.plan}: {check.plan.method}", {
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
        error_line(f"{args.plan}: metrics: stored values differ from the recomputed ones")
    if bad:
        error_line(f"{args.plan}: {len(bad)} constraint famil{'y' if len(bad) == 1 else 'ies'} violated; first: {bad[0]}")
    else:
        out.print("0 violations")
    return 1 if bad or not check.metrics_match else 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    scen = sub.add_parser("scenario", help="scenario files")
    scen_sub = scen.add_subparsers(dest="scenario_command", required=True, metavar="ACTION")
    init = scen_sub.add_parser("init", help="write the default scenario as TOML (queued compute; --paper: the paper's)")
    init.add_argument("path", nargs="?", default="scenario.toml")
    init.add_argument("--force", action="store_true", help="overwrite an existing file")
    init.add_argument("--paper", action="store_true",
                      help="the paper's exact setting: compute.occupancy = \"per-slot\" (eq. 4: every slot a fresh "
                           "f_max per server) instead of the default \"queued\"")
    init.set_defaults(func=cmd_scenario_init)

    plan = sub.add_parser("plan", help="plan a mission and write PLAN.json")
    plan.add_argument("scenario", nargs="?", default=None,
                      help="scenario TOML (default: the embedded default, queued compute)")
    plan.add_argument("--method", default=DEFAULT_METHOD, choices=sorted(METHODS))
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
