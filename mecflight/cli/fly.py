"""``mecflight fly``: parse, call :func:`mecflight.flying.fly`, print progress and the report table.

Exit codes as the rest of the CLI: 0 every UAV flew and landed; 1 the flight
ran and something failed (a step timed out, a vehicle was lost or did not
land); 2 bad input; 128 + the signal on SIGINT, SIGTERM or SIGHUP (130, 143, 129: after landing or
returning the vehicles and writing the report; a second signal stops waiting for the landing).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from rich.table import Table

from planner.errors import InputError
from planner.methods import METHODS
from planner.model import overload_warning

from mecflight.cli import args as cli_args
from mecflight.executor import CONNECT_TIMEOUT_S
from mecflight.bridge.flight import ProgressEvent
from mecflight.bridge.codec import read_signing_key
from mecflight.flying import BACKENDS, CONTROLS, MODES, PERSONALITIES, FlyOptions, check_virtual, fly
from mecflight.observer import parse_edge_executor
from mecflight.report import FlyReport, planned_vs_realized
from mecflight.cli.console import err, out

__all__ = ["add_fly_parser", "add_parsers", "cmd_fly", "report_table"]



def add_fly_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "fly", help="fly a plan on the built-in SITL or on MAVLink vehicles, write a report",
        description="Plan (if given a scenario) and fly it: ruckig setpoints streamed over MAVLink to one autopilot "
                    "per UAV. Without --connect the built-in SITL runs in-process on loopback.")
    p.add_argument("source", nargs="?", default=None, metavar="SCENARIO | PLAN.json",
                   help="scenario TOML (planned here) or a plan JSON (default: the embedded default)")
    p.add_argument("--connect", nargs="+", action="extend", type=cli_args.mavlink_url, default=None, metavar="URL",
                   help="one MAVLink URL per UAV, in plan order: udpin://HOST:PORT or udpout://HOST:PORT; "
                        "`--connect A B` and `--connect A --connect B` are the same (default: start the built-in SITL)")
    p.add_argument("--speedup", type=speedup_arg, default=1.0, metavar="K|max",
                   help="mission seconds per wall second, in (0, 1000]; must match the vehicles' clocks (default 1). max: virtual "
                        "time, as fast as the CPU allows and independent of load (built-in SITL, pymavlink only)")
    p.add_argument("--out", type=cli_args.output_dir, default="flight", metavar="DIR",
                   help="where report.json and uav<ID>.tlog go (default ./flight; its parent must exist)")
    p.add_argument("--backend", choices=BACKENDS, default="pymavlink", help="MAVLink client (default pymavlink)")
    p.add_argument("--method", default=None, choices=sorted(METHODS),
                   help="planning method when SOURCE is a scenario (default jtoratc if available)")
    # Options that apply to one kind of flight only default to None: given where they do not apply, they are refused
    # (_check_applicable) rather than silently dropped.
    p.add_argument("--seed", type=cli_args.non_negative_int, default=None, help="instance seed when planning, ≥ 0 (default 0)")
    p.add_argument("--personality", choices=PERSONALITIES, default=None, help="built-in SITL dialect (default px4)")
    p.add_argument("--rerun", type=cli_args.rerun_sink, default=None, metavar="SINK", help="show the flight in rerun: spawn, serve or save:PATH.rrd")
    p.add_argument("--edge-executor", type=cli_args.edge_executor, default="emulated", metavar="EXEC",
                   help="where offloaded tasks run: emulated (default) or dask://HOST:PORT")
    p.add_argument("--sitl-port-offset", type=cli_args.int_in(-14000, 40000), default=None, metavar="N",
                   help="added to the built-in SITL's ports 14540+i (default 0)")
    p.add_argument("--link-faults", type=cli_args.link_faults, default=None, metavar="SPEC",
                   help="fault proxy between the built-in SITL and the bridge: loss=0.1,delay_ms=20,jitter_ms=30,"
                        "duplicate=0.01,reorder=0.05,blackout=20s+3s,seed=1,uav=1 (ms and s are mission time; "
                        "blackouts count from slot 0)")
    p.add_argument("--link-loss-s", type=cli_args.float_in(0, 3600, "mission seconds"), default=None, metavar="S",
                   help="mission s without a message before a vehicle's link is declared down (default 3)")
    p.add_argument("--give-up-s", type=cli_args.float_in(0, 3600, "mission seconds"), default=None, metavar="S",
                   help="mission s without a message before a vehicle is given up and its tasks re-routed (default 10)")
    p.add_argument("--signing-key-file", default=None, metavar="F",
                   help="MAVLink 2 signing: a 32-byte key as 64 hex characters; the bridge signs everything it sends "
                        "and believes only signed frames, the built-in SITL gets the same key (pymavlink backend only; "
                        "MAVSDK cannot sign)")
    p.add_argument("--world", default=None, metavar="W.toml",
                   help="what the flight meets instead of the planner's model: true tasks (clairvoyant or online), "
                        "the channel, UAV losses and link blackouts in mission time (docs/flying.md, Worlds)")
    p.add_argument("--control", choices=CONTROLS, default="open",
                   help="open (default): every real task is routed by the plan's decision for its slot and user; "
                        "closed: the planner's per-slot step routes each slot's real tasks at the flown positions and "
                        "current queues, and the remaining horizon is replanned (docs/flying.md, Closed loop)")
    p.add_argument("--replan-every", type=int, default=None, metavar="K",
                   help="closed loop: replan the remaining horizon every K slots, and on events (default 10; 0: on "
                        "events only)")
    p.add_argument("--replan-budget-s", type=float, default=None, metavar="S",
                   help="closed loop: a replan's result takes effect S mission seconds after it starts (default 2, "
                        "one slot); its wall time is reported")
    p.add_argument("--mode", choices=MODES, default="offboard",
                   help="offboard (default): stream setpoints; mission: upload mission, geofence and rally points, "
                        "verify them, start every vehicle on the mission clock and let it fly by itself "
                        "(docs/flying.md, Missions; pymavlink backend)")
    p.add_argument("--compare", default=None, metavar="REPORT.json",
                   help="with --mode mission: an offboard flight's report.json of the same plan, for the report's "
                        "mission.comparison")
    p.add_argument("--resume", default=None, metavar="DIR",
                   help="after the controller died: reconnect to DIR's vehicles and fly the rest of its mission "
                        "(plan, URLs and journal from DIR; docs/reliability.md, Resume)")
    p.add_argument("--relaunch", action="store_true",
                   help="with --resume: arm and take off a vehicle found on the ground, instead of reporting it")
    p.set_defaults(func=cmd_fly)
    return p


speedup_arg = cli_args.speedup  # ``--speedup``: a number in (0, 1000], or ``max`` for virtual time


def _speed(speedup) -> str:
    return "virtual time" if speedup == "max" else f"x{speedup:g}"


add_parsers = add_fly_parser  # the CLI's module registry calls add_parsers(subparsers)


def _progress(event: ProgressEvent) -> None:
    t = f"{event.t_s:7.1f} s" if math.isfinite(event.t_s) else "   --   "
    who = event.vehicle or "fleet"
    err.print(f"[{t}] {who}: {event.step}" + (f" — {event.detail}" if event.detail else ""))


def _fmt(x, digits: int = 2) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "[red]no[/red]"
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return str(x)


def report_table(report: FlyReport) -> Table:
    d = report.report
    timing = d.clock.setpoint_timing if d.clock is not None else "wall"
    table = Table(title=f"flight: {d.method} plan, seed {d.seed}, {d.backend}, {_speed(d.speedup)}",
                  caption=f"tracking at slot boundaries; energy over the horizon; jitter of setpoint sends ({timing} ms)")
    # Short headers so the table fits 80 columns: autopilot, tracking RMS/max (m), energy planned/flown (kJ),
    # achieved setpoint rate (mission Hz), inter-send jitter p99 (wall ms).
    for col in ("uav", "ap", "rms m", "max m", "plan kJ", "flown kJ", "sp Hz", "p99 ms", "landed", "lost"):
        table.add_column(col, justify="right")
    for u in d.uavs:
        kj = [None if e is None else e / 1e3 for e in (u.planned_energy_j, u.flown_energy_j)]
        lost = "[red]yes[/red]" if u.lost else "no"
        table.add_row(str(u.id), _fmt(u.autopilot), _fmt(u.tracking_rms_m), _fmt(u.tracking_max_m),
                      _fmt(kj[0]), _fmt(kj[1]), _fmt(u.setpoint_rate_hz), _fmt(u.setpoint_jitter_p99_ms),
                      _fmt(u.landed), lost)
    return table


def jobs_table(report: FlyReport) -> Table:
    jobs = report.report.jobs
    table = Table(title="edge jobs: planned vs realised (sampled channel, flown positions, server queues)",
                  caption=", ".join(f"{k} {v}" for k, v in jobs.to_json().items()))
    for col in ("metric", "planned", "realised", "ratio"):
        table.add_column(col, justify="right")
    for key, planned, realized, ratio in planned_vs_realized(report.report):
        table.add_row(key, _fmt(planned, 1) if planned is not None else "-", _fmt(realized, 1) if realized is not None else "-",
                      f"{ratio:.3f}" if ratio is not None else "-")
    return table


def mission_line(mission) -> str:
    """One line: the lateness at the slot boundaries and the objective against the plan (and offboard)."""
    c = mission.comparison
    late = "-" if mission.lateness_p95_s is None else f"{mission.lateness_p95_s:.2f} s"
    worst = "-" if mission.lateness_max_s is None else f"{mission.lateness_max_s:.2f} s"
    text = f"mission: lateness at slot boundaries p95 {late}, max {worst}"
    if c is not None and c.objective is not None:
        text += f"; objective {c.objective:.6g} (planned {c.planned_objective:.6g}"
        if c.objective_vs_offboard is not None:
            text += f", offboard {c.offboard_objective:.6g}: {100 * c.objective_vs_offboard:+.2f} %"
        text += ")"
    return text


def signing_kwargs(args: argparse.Namespace) -> dict:
    """``{"signing_key": bytes}`` from ``--signing-key-file``, or ``{}``; InputError for a bad file or backend."""
    path = getattr(args, "signing_key_file", None)
    if path is None:
        return {}
    key = read_signing_key(path)
    if args.backend == "mavsdk":
        raise InputError("--backend", "mavsdk", "MAVSDK cannot sign MAVLink 2 messages; use --backend pymavlink "
                         "with --signing-key-file, or fly unsigned")
    # the file's absolute path (never the key) goes into run.json, so `fly --resume DIR` signs with it again
    return {"signing_key": key, "signing_key_file": str(Path(path).resolve())}


def _check_applicable(args: argparse.Namespace) -> None:
    """Refuse an option this flight would ignore; then give the unset ones their defaults."""
    if args.seed is not None and args.source is not None and str(args.source).endswith(".json"):
        raise InputError("--seed", str(args.seed), "only applies when flying a scenario; a plan file has its instance")
    for flag, value in (("--personality", args.personality), ("--sitl-port-offset", args.sitl_port_offset)):
        if value is not None and args.connect:
            raise InputError(flag, str(value), "applies to the built-in SITL; drop it with --connect")
    for flag, value in (("--replan-every", args.replan_every), ("--replan-budget-s", args.replan_budget_s)):
        if value is not None and args.control != "closed" and args.resume is None:
            raise InputError(flag, str(value), "applies to --control closed only")
    defaults = FlyOptions()
    for name in ("seed", "personality", "sitl_port_offset", "replan_every", "replan_budget_s"):
        if getattr(args, name) is None:
            setattr(args, name, getattr(defaults, name))


def cmd_fly(args: argparse.Namespace) -> int:
    _check_applicable(args)
    signing = signing_kwargs(args)  # a bad key file fails before anything is planned or flown
    if args.speedup == "max":
        check_virtual(args.backend, args.connect, args.edge_executor)
    # fly() connects to the edge cluster only after planning; an unreachable one is refused first (a resume: the
    # cluster run.json names, in resume_options).
    if args.resume is None:
        cli_args.check_reachable("--edge-executor", parse_edge_executor(args.edge_executor), CONNECT_TIMEOUT_S, args.edge_executor)

    where = ", ".join(args.connect) if args.connect else f"the built-in SITL ({args.personality})"
    where = f"{args.resume}'s vehicles (resuming)" if args.resume else where

    def on_plan(plan, speed) -> None:
        # Printed once the plan is made and checked: a bad input before it is the only line printed.
        signed = options.signing_key is not None  # a resume may take the key file run.json names
        err.print(f"flying on {where} {'in' if options.speedup == 'max' else 'at'} {_speed(options.speedup)}"
                  f"{', MAVLink 2 signed' if signed else ''}; Ctrl-C lands the vehicles")
        err.print(f"plan: {plan.method}, seed {plan.instance.seed}, {plan.scenario.uav.count} UAVs, "
                  f"{plan.scenario.time.n_slots} slots of {plan.scenario.time.slot_s:g} s; setpoints: {speed.describe()}")
        if not speed.ok:
            err.print(f"[yellow]warning:[/yellow] {speed.describe()}")
        overload = overload_warning(plan.metrics)
        if overload is not None:
            err.print(f"[yellow]warning:[/yellow] {overload}")

    def plan_progress(iteration: int, objective: float) -> None:
        err.print(f"planning: outer iteration {iteration}: objective {objective:.6f}")

    options = FlyOptions(connect=args.connect, speedup=args.speedup, out_dir=args.out, backend=args.backend,
                         method=args.method, seed=args.seed, personality=args.personality,
                         sitl_port_offset=args.sitl_port_offset, progress=_progress, plan_progress=plan_progress,
                         on_plan=on_plan, rerun=args.rerun, edge_executor=args.edge_executor,
                         link_faults=args.link_faults, link_loss_s=args.link_loss_s, give_up_s=args.give_up_s,
                         world=args.world, control=args.control,
                         replan_every=args.replan_every, replan_budget_s=args.replan_budget_s,
                         say=lambda line: err.print(line, markup=False), mode=args.mode, compare=args.compare, **signing)
    if args.resume is not None or args.relaunch:
        from mecflight.resume import resume_options

        source, options = resume_options(args, options)
    else:
        source = args.source
    report = fly(source, options)
    out.print(report_table(report))
    doc = report.report
    if doc.jobs:
        out.print(jobs_table(report))
    if doc.mission is not None:
        out.print(mission_line(doc.mission))
    out.print(f"wrote {report.path} and {len(doc.uavs)} tlog(s) in {report.path.parent}")
    if doc.jobs:
        out.print(f"wrote {report.path.parent / 'jobs.csv'}")
        if doc.jobs.lost:
            sys.stderr.write(f"{doc.jobs.lost} task(s) lost\n")
    if doc.error:
        sys.stderr.write(f"flight failed: {doc.error}\n")
    for u in doc.uavs:
        if u.lost or not u.landed:
            sys.stderr.write(f"uav{u.id}: {'lost' if u.lost else 'did not land'}\n")
    return 0 if report.ok else 1
