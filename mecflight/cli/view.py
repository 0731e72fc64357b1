"""``mecflight view PLAN.json [--rerun spawn|serve|save:PATH.rrd]``: look at a plan in rerun.

A ``DIR/pareto.csv`` argument shows a Pareto front instead (:mod:`mecflight.viz.pareto`).

The sink defaults to ``spawn`` (the native viewer in the rerun-sdk wheel): running
``view`` on a plan is asking to see it. Without a display that is a one-line error
that names ``serve`` and ``save:PATH.rrd``. ``serve`` prints the web viewer's
localhost URL and keeps serving until Ctrl-C, SIGTERM or SIGHUP (exit 0; the CLI
installs the handlers, also when the parent left SIGINT ignored), then stops
its ``rerun --serve-web`` server, which also dies if ``view`` is SIGKILLed
(:mod:`mecflight.signals`). rerun is imported only when the command runs, so
other commands do not pay for it.
"""

from __future__ import annotations

import argparse
import sys

from planner.plan import read_plan

from mecflight.cli.args import rerun_sink

__all__ = ["add_parsers", "cmd_view"]

SINK_HELP = ("where the recording goes: spawn (native viewer; default), serve (web viewer on localhost, "
             "prints the URL) or save:PATH.rrd")


def add_parsers(subparsers: argparse._SubParsersAction) -> None:
    view = subparsers.add_parser("view", help="show a plan in rerun: trajectories, offloads, metrics",
                                 description="Show PLAN.json in rerun. " + SINK_HELP + ".")
    view.add_argument("plan", help="a plan file written by `mecflight plan`, or a DIR/pareto.csv of `mecflight pareto`")
    # No string default: argparse would check it (the display) before it names an unknown option.
    view.add_argument("--rerun", type=rerun_sink, default=None, metavar="SINK", help=SINK_HELP)
    view.set_defaults(func=cmd_view)


def cmd_view(args: argparse.Namespace) -> int:
    if args.rerun is None:
        args.rerun = "spawn"  # without a display the recorder refuses it in one line, before logging anything
    if str(args.plan).endswith(".csv"):
        from mecflight.viz.pareto import view_front

        n = view_front(args.plan, args.rerun, announce=lambda line: print(line, flush=True))
        print(f"logged {args.plan}: {n} front plans on the front_point timeline -> {args.rerun}")
        return 0
    from mecflight.viz import RecorderError, parse_sink, view_plan

    sink = parse_sink(args.rerun)  # checked while parsing (rerun_sink), before the plan is read
    plan = read_plan(args.plan)
    say = lambda line: print(line, flush=True)  # noqa: E731
    rec = view_plan(plan, sink, announce=say)
    try:
        if sink.kind == "serve":
            say("serving; press Ctrl-C to stop")
            rec.wait()
        rec.close()
    except RecorderError as exc:
        sys.stderr.write(f"{exc}\n")
        return 1
    except KeyboardInterrupt:
        rec.close()
    sc = plan.scenario
    say(f"logged {args.plan}: {plan.method}, {sc.uav.count} UAVs, {sc.users.count} users, "
        f"{sc.time.n_slots} slots -> {sink}")
    return 0
