"""``mecflight sitl``: run built-in SITL vehicles until interrupted.

The vehicles come from the scenario through :mod:`mecflight.vehicles`, the
reader ``mecflight plan`` uses, so a vehicle's home is its UAV's start point
for any number of UAVs, and a bad scenario file gets the same one-line
``PATH: key: what is wrong`` and exit status 2 as from ``plan``. Other bad
input (``F: signing key: …`` for a key file, ``sitl: …`` for a port layout) is one line and exit 2;
a port that cannot be bound is exit status 1. One line per vehicle is printed
once its sockets are up.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
from dataclasses import replace
from pathlib import Path

from planner.errors import InputError
from planner.scenario import load_scenario
from sitl import Fleet, Personality, ports_of
from sitl.params import defaults_from_wire

from mecflight.bridge.codec import read_signing_key
from mecflight.cli.args import float_in, int_in, positive_float
from mecflight.signals import LoopSignals
from mecflight.vehicles import scenario_with_count, vehicle_configs
from mecflight.world import load_world, world_configs

__all__ = ["add_parsers", "cmd_sitl", "fleet_from_args"]

# uav.count's upper bound in the scenario; a fleet on PX4's port layout serves fewer (see sitl.Fleet).
_MAX_VEHICLES = 64


def add_parsers(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "sitl", help="run the built-in MAVLink 2 SITL autopilots (PX4 SITL ports)",
        description="Kinematic multirotor SITL speaking MAVLink 2 on PX4 SITL ports "
                    "(instance i: sysid i+1, API 14580+i -> 14540+i, GCS 18570+i -> 14550). "
                    "Homes are the scenario's UAV start points, as `mecflight plan` has them.")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--count", type=int_in(1, _MAX_VEHICLES), metavar="M",
                       help="run instances 0..M-1 (default: the scenario's uav.count, 2)")
    which.add_argument("--instance", type=int_in(0, _MAX_VEHICLES - 1), metavar="I",
                       help="run only instance I (one process per vehicle)")
    p.add_argument("--scenario", metavar="S",
                   help="scenario TOML (origin, start positions, limits; default: the embedded one)")
    p.add_argument("--speedup", type=positive_float, default=1.0, metavar="K",
                   help="sim seconds per wall second (default 1)")
    p.add_argument("--personality", choices=[x.value for x in Personality], default="px4")
    p.add_argument("--signing-key-file", type=Path, metavar="F",
                   help="file with a 32-byte MAVLink 2 signing key as 64 hex characters")
    p.add_argument("--bind", default="127.0.0.1", metavar="ADDR", help="local IPv4 address (default 127.0.0.1)")
    p.add_argument("--port-offset", type=int_in(-14000, 40000), default=0, metavar="N",
                   help="add N to every port (default 0)")
    p.add_argument("--learn-partner", action="store_true",
                   help="start each link without a partner and keep the first valid sender (with signing: the "
                        "first signed one), as PX4 without -o; default: send to the fixed PX4 SITL ports")
    p.add_argument("--physics-hz", type=float_in(50.0, 2000.0, "Hz", closed=True), default=50.0, metavar="HZ",
                   help="physics rate in sim Hz, in [50, 2000] (default 50)")
    p.add_argument("--world", metavar="W",
                   help="world TOML: its wind, turbulence, gusts and GPS errors (docs/design.md §11.8); gusts, "
                        "glitches and dropouts are timed from the SITL's start")
    p.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="boot every vehicle with this parameter value, as PARAM_SET would set it (wire name and "
                        "units of --personality, e.g. COM_OBL_RC_ACT=4); repeatable; docs/sitl.md lists them")
    p.set_defaults(func=cmd_sitl)
    return p


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"{text}: expected NAME=VALUE")
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text}: VALUE is not a number") from None
    if not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"{text}: VALUE must be finite")
    return name.strip().upper(), number


def fleet_from_args(args: argparse.Namespace) -> Fleet:
    """The fleet the arguments describe; InputError for the scenario, ValueError for the rest."""
    scenario = load_scenario(args.scenario)
    personality = Personality(args.personality)
    if args.instance is not None:
        count = max(scenario.uav.count, args.instance + 1)
        configs = vehicle_configs(scenario_with_count(scenario, count), personality)[args.instance:args.instance + 1]
    else:
        count = scenario.uav.count if args.count is None else args.count
        configs = vehicle_configs(scenario_with_count(scenario, count), personality)
    if args.world is not None:
        world = load_world(args.world)
        if world.has_link_faults or world.online:
            raise InputError(world.source, "uav_loss" if world.uav_loss else "blackout" if world.blackout else "tasks",
                             "is for `mecflight fly --world`: the SITL alone flies the world's weather and sensors")
        world.check_scenario(scenario_with_count(scenario, count))
        configs = world_configs(configs, world, uav_of=lambda config: config.instance)
    if args.param:
        try:
            overrides = defaults_from_wire(personality, dict(args.param))
        except ValueError as exc:
            raise ValueError(f"--param {exc}") from None
        configs = [replace(c, param_defaults={**c.param_defaults, **overrides}) for c in configs]
    key = read_signing_key(args.signing_key_file) if args.signing_key_file is not None else None
    return Fleet(configs, speedup=args.speedup, bind=args.bind, port_offset=args.port_offset,
                 signing_key=key, physics_hz=args.physics_hz, learn_partner=args.learn_partner)


async def _serve(fleet: Fleet, out) -> None:
    stop = asyncio.Event()
    # SIGINT, SIGTERM and SIGHUP stop the fleet, whatever the parent left (a job under `&` inherits SIGINT ignored)
    with LoopSignals(lambda _signum, _count: stop.set()):
        await _run_fleet(fleet, out, stop)


async def _run_fleet(fleet: Fleet, out, stop: asyncio.Event) -> None:
    await fleet.start()
    fleet.set_mission_origin()  # standalone: the world's times count from the SITL's start
    try:
        for v in fleet.vehicles:
            ports = ports_of(v.config.instance, fleet.port_offset)
            c = v.config
            api_to = "first sender" if fleet.learn_partner else f"127.0.0.1:{ports['api_remote']}"
            gcs_to = "first sender" if fleet.learn_partner else f"127.0.0.1:{ports['gcs_remote']}"
            print(
                f"sitl: sysid {v.sysid} {c.personality.value} "
                f"api {fleet.bind}:{ports['api_local']} -> {api_to} "
                f"gcs {fleet.bind}:{ports['gcs_local']} -> {gcs_to} "
                f"home {c.home_lat_deg:.7f},{c.home_lon_deg:.7f},{c.home_alt_m:.2f}",
                file=out,
                flush=True,
            )
        waiter = asyncio.ensure_future(stop.wait())
        runner = asyncio.ensure_future(fleet.wait_closed())
        done, _pending = await asyncio.wait({waiter, runner}, return_when=asyncio.FIRST_COMPLETED)
        waiter.cancel()
        if runner in done:
            runner.result()  # re-raise a loop failure
        else:
            runner.cancel()
    finally:
        await fleet.stop()


def cmd_sitl(args: argparse.Namespace, *, stdout=None) -> int:
    """Run the fleet until SIGINT, SIGTERM or SIGHUP (exit 0); InputError propagates to the CLI's one-line handler."""
    out = stdout if stdout is not None else sys.stdout
    try:
        fleet = fleet_from_args(args)
    except InputError:
        raise
    except ValueError as exc:
        sys.stderr.write(f"sitl: {exc}\n")
        return 2
    try:
        asyncio.run(_serve(fleet, out))
    except OSError as exc:
        sys.stderr.write(f"sitl: {exc.strerror or exc}\n")
        return 1
    except KeyboardInterrupt:
        return 0
    return 0
