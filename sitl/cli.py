"""``mecflight sitl`` / ``python -m sitl``: run SITL vehicles until interrupted.

Parses, builds the configs, runs a :class:`~sitl.fleet.Fleet` and prints one
line per vehicle. Bad input is one line ``sitl: <what is wrong>`` on stderr
and exit status 2; a port that cannot be bound is exit status 1.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import signal
import sys
from pathlib import Path
from typing import Optional, Sequence

from .config import Personality, ScenarioError, configs_from_scenario
from .fleet import Fleet, ports_of

__all__ = ["main", "build_parser", "read_signing_key"]


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise _UsageError(message)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive number (got {text})")
    return value


def _int_in(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be in {lo}..{hi} (got {value})")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="sitl",
        description="Kinematic multirotor SITL speaking MAVLink 2 on PX4 SITL ports "
        "(instance i: sysid i+1, API 14580+i -> 14540+i, GCS 18570+i -> 14550).",
    )
    which = p.add_mutually_exclusive_group()
    which.add_argument("--count", type=_int_in(1, 100), metavar="M",
                       help="run instances 0..M-1 (default: the scenario's [uav].count, 2)")
    which.add_argument("--instance", type=_int_in(0, 254), metavar="I", help="run only instance I")
    p.add_argument("--scenario", type=Path, metavar="S", help="scenario TOML (origin, start positions, limits)")
    p.add_argument("--speedup", type=_positive_float, default=1.0, metavar="K",
                   help="sim seconds per wall second (default 1)")
    p.add_argument("--personality", choices=[x.value for x in Personality], default="px4")
    p.add_argument("--signing-key-file", type=Path, metavar="F",
                   help="file with a 32-byte MAVLink 2 signing key as 64 hex characters")
    p.add_argument("--bind", default="127.0.0.1", metavar="ADDR", help="local IPv4 address (default 127.0.0.1)")
    p.add_argument("--port-offset", type=_int_in(-14000, 40000), default=0, metavar="N",
                   help="add N to every port (default 0)")
    p.add_argument("--physics-hz", type=_positive_float, default=50.0, metavar="HZ",
                   help="physics rate in sim Hz, >= 50 (default 50)")
    return p


def read_signing_key(path: Path) -> bytes:
    """A 32-byte key from a file of 64 hex characters (whitespace ignored)."""
    try:
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise ValueError(f"signing key file {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"signing key file {path}: cannot read ({exc})") from None
    hexdigits = "".join(text.split())
    try:
        key = bytes.fromhex(hexdigits)
    except ValueError:
        raise ValueError(f"signing key file {path}: not hexadecimal") from None
    if len(key) != 32:
        raise ValueError(f"signing key file {path}: expected 64 hex characters (32 bytes), got {len(hexdigits)}")
    return key


async def _serve(fleet: Fleet, out) -> None:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    await fleet.start()
    try:
        for v in fleet.vehicles:
            ports = ports_of(v.config.instance, fleet.port_offset)
            c = v.config
            print(
                f"sitl: sysid {v.sysid} {c.personality.value} "
                f"api {fleet.bind}:{ports['api_local']} -> 127.0.0.1:{ports['api_remote']} "
                f"gcs {fleet.bind}:{ports['gcs_local']} -> 127.0.0.1:{ports['gcs_remote']} "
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
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.remove_signal_handler(sig)


def main(argv: Optional[Sequence[str]] = None, *, stdout=None, stderr=None) -> int:
    """Run the SITL; returns the exit status (0 after SIGINT/SIGTERM)."""
    out = stdout if stdout is not None else sys.stdout
    err = stderr if stderr is not None else sys.stderr
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except _UsageError as exc:
        print(f"sitl: {exc}", file=err)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    try:
        personality = Personality(args.personality)
        if args.instance is not None:
            configs = configs_from_scenario(args.scenario, count=args.instance + 1, personality=personality)
            configs = configs[args.instance:]
        else:
            configs = configs_from_scenario(args.scenario, count=args.count, personality=personality)
        key = read_signing_key(args.signing_key_file) if args.signing_key_file is not None else None
        fleet = Fleet(configs, speedup=args.speedup, bind=args.bind, port_offset=args.port_offset,
                      signing_key=key, physics_hz=args.physics_hz)
    except (ScenarioError, ValueError) as exc:
        print(f"sitl: {exc}", file=err)
        return 2
    try:
        asyncio.run(_serve(fleet, out))
    except OSError as exc:
        print(f"sitl: {exc.strerror or exc}", file=err)
        return 1
    except KeyboardInterrupt:
        return 0
    return 0
