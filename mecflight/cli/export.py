"""`mecflight export PLAN.json --format qgc-plan|wpl --out DIR`: a plan as ground-station mission files."""

from __future__ import annotations

import argparse

from planner.errors import InputError
from planner.plan import read_plan

from mecflight import export as job

__all__ = ["add_parsers", "cmd_export"]

_FORMATS = tuple(f.value for f in job.MissionFormat)
_PERSONALITIES = ("px4", "ardupilot")


def cmd_export(args: argparse.Namespace) -> int:
    # every flag is checked before the plan is read, and nothing is written unless all of it is good
    if args.format not in _FORMATS:
        raise InputError("--format", "", f"must be one of {', '.join(_FORMATS)}, got {args.format!r}")
    if args.personality not in _PERSONALITIES:
        raise InputError("--personality", "", f"must be px4 or ardupilot, got {args.personality!r}")
    if not args.out.strip():
        raise InputError("--out", "", "must name a directory")
    plan = read_plan(args.plan)
    from mecflight.flying import preflight_check

    preflight_check(plan, args.plan, "export")  # what `fly` refuses, no ground station gets either
    result = job.export_mission(plan, args.out, args.format, personality=args.personality)
    for m in result.missions:
        print(f"UAV {m.uav}: {len(m.mission)} mission items, {len(m.fence)} fence items, {len(m.rally)} rally points")
    print("wrote " + ", ".join(str(p) for p in result.files))
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", allow_abbrev=False, help="write a plan as QGroundControl .plan or QGC WPL mission files",
                       description="Per UAV: take-off, speed changes, one waypoint per slot boundary, land or RTL; "
                                   "the area as geofence, the start points as rally points. qgc-plan writes "
                                   "DIR/uavN.plan; wpl writes DIR/uavN.waypoints (home as item 0), "
                                   "DIR/uavN.fence.waypoints and DIR/uavN.rally.waypoints (docs/flying.md, Missions).")
    p.add_argument("plan", help="a plan file written by `mecflight plan`")
    p.add_argument("--format", default="qgc-plan", metavar="FORMAT", help="qgc-plan (default) or wpl")
    p.add_argument("--out", default="missions", metavar="DIR", help="output directory (default missions/)")
    p.add_argument("--personality", default="px4", metavar="AUTOPILOT",
                   help="px4 (default) or ardupilot: the .plan's firmwareType")
    p.set_defaults(func=cmd_export)
