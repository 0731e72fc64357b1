"""Argument types every ``mecflight`` subcommand shares, checked while the command line is parsed.

Each is an argparse ``type=`` callable: it returns the value, or raises
:class:`argparse.ArgumentTypeError` with ``VALUE: what is wrong``, which the CLI's parser
prints as one line ``FLAG: VALUE: what is wrong`` with exit status 2 — before anything is
planned, flown, written or printed. Values the library parses itself (URLs, sinks, fault
specs, method lists) go through the library's own parser (:func:`checked`), so the flag and
the Python API refuse the same values with the same words.
"""

from __future__ import annotations

import argparse
import math
import re
import socket
from typing import Callable, TypeVar

from planner.errors import InputError
from planner.experiments import parse_methods
from planner.front import parse_objectives
from planner.methods import METHODS

from mecflight.outputs import check_output_dir, check_output_file

__all__ = ["check_reachable", "checked", "dask_address", "edge_executor", "float_in", "int_at_least", "int_in", "link_faults", "mavlink_url",
           "method_list", "method_name", "non_negative_int", "objective_list", "output_dir", "output_file",
           "positive_float", "positive_int", "rerun_sink", "seconds", "speedup"]

T = TypeVar("T")


def _whole(text: str) -> int:
    try:
        return int(text.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text}: expected a whole number") from None


def int_at_least(minimum: int) -> Callable[[str], int]:
    """A whole number ≥ ``minimum`` (seeds ≥ 0, counts ≥ 1, …)."""

    def parse(text: str) -> int:
        value = _whole(text)
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{text}: must be at least {minimum}")
        return value

    parse.__name__ = f"int_at_least_{minimum}"
    return parse


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """A whole number in ``lo..hi``."""

    def parse(text: str) -> int:
        value = _whole(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text}: must be in {lo}..{hi}")
        return value

    parse.__name__ = f"int_in_{lo}_{hi}"
    return parse


non_negative_int = int_at_least(0)
positive_int = int_at_least(1)


def float_in(lo: float, hi: float, unit: str = "", closed: bool = False) -> Callable[[str], float]:
    """A finite number in the half-open interval (lo, hi], or in [lo, hi] when ``closed``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text}: expected a number{' of ' + unit if unit else ''}") from None
        if not (math.isfinite(value) and (lo <= value if closed else lo < value) and value <= hi):
            what = f"a number{' of ' + unit if unit else ''}"
            where = ("above 0" if lo == 0 and hi == math.inf and not closed
                     else f"in {'[' if closed else '('}{lo:g}, {hi:g}]")
            raise argparse.ArgumentTypeError(f"{text}: must be {what} {where}")
        return value

    parse.__name__ = f"float_in_{lo:g}_{hi:g}"
    return parse


positive_float = float_in(0.0, math.inf)
seconds = float_in(0.0, 86400.0, "seconds")


def speedup(text: str) -> float | str:
    """``--speedup`` of ``fly``: mission seconds per wall second in (0, 1000], or ``max`` for virtual time."""
    if text.strip().lower() == "max":
        return "max"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or max, got {text!r}") from None
    if not (math.isfinite(value) and 0 < value <= 1000):
        # str(value), as the library words it (fly(speedup=0.0) says "0.0")
        raise argparse.ArgumentTypeError(f"{value}: must be a number in (0, 1000] or max")
    return value


def checked(parse: Callable[[str], object], name: str) -> Callable[[str], str]:
    """An argparse type that runs the library's ``parse(text)`` and keeps ``text`` for the job.

    The library's InputError ``(source, key, problem)`` becomes ``key: problem``; the parser puts
    the flag in front."""

    def check(text: str) -> str:
        try:
            parse(text)
        except InputError as exc:
            raise argparse.ArgumentTypeError(f"{exc.key}: {exc.problem}" if exc.key else exc.problem) from None
        return text

    check.__name__ = name
    return check


def _output_file(text: str) -> None:
    check_output_file(text, source="output")


def _output_dir(text: str) -> None:
    check_output_dir(text, source="out_dir")


output_file = checked(_output_file, "output_file")
output_dir = checked(_output_dir, "output_dir")


def _sink(text: str) -> None:
    from mecflight.viz.sinks import DEFAULT_GRPC_PORT, listening, no_display, parse_sink

    sink = parse_sink(text)
    if sink.kind == "save":
        assert sink.path is not None
        check_output_file(sink.path, source="rerun")
    elif sink.kind == "spawn" and no_display() and not listening(DEFAULT_GRPC_PORT):
        # The recorder refuses this too, but only once it opens: after planning.
        raise InputError("rerun", "spawn", "no display for the native viewer (DISPLAY and WAYLAND_DISPLAY are "
                         "unset); use --rerun serve or --rerun save:PATH.rrd")


def _url(text: str) -> None:
    from mecflight.bridge.udp import parse_url

    parse_url(text)


def _edge_executor(text: str) -> None:
    from mecflight.observer import parse_edge_executor

    parse_edge_executor(text)


def _link_faults(text: str) -> None:
    from mecflight.faults import parse_link_faults

    parse_link_faults(text)


def _method(text: str) -> None:
    if text not in METHODS:
        raise InputError("method", text, f"unknown method (known: {', '.join(METHODS)})")


rerun_sink = checked(_sink, "rerun_sink")
mavlink_url = checked(_url, "mavlink_url")
edge_executor = checked(_edge_executor, "edge_executor")
link_faults = checked(_link_faults, "link_faults")
method_list = checked(parse_methods, "method_list")
method_name = checked(_method, "method_name")
objective_list = checked(parse_objectives, "objective_list")


_ADDRESS = re.compile(r"(?:(?P<scheme>tcp|tls|ws|wss|ucx)://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+):(?P<port>\d{1,5})")


def dask_address(text: str) -> str:
    """``--cluster``: a Dask scheduler address ``[tcp://]HOST:PORT`` (or tls://, ws://, wss://, ucx://)."""
    match = _ADDRESS.fullmatch(text.strip())
    if match is None or not 0 < int(match["port"]) < 65536:
        raise argparse.ArgumentTypeError(f"{text}: expected a Dask scheduler address tcp://HOST:PORT (port 1..65535)")
    return text.strip()


def check_reachable(flag: str, address: str | None, timeout_s: float, shown: str | None = None) -> None:
    """InputError unless a TCP connection to the scheduler at ``address`` opens within ``timeout_s``.

    Run before the job starts, so an unreachable cluster is the one line printed and no output
    directory is made; the job's own client connects again (and names the same failure if the
    scheduler goes away in between). Only plain TCP addresses are probed; ``shown`` is the value as the
    user wrote it, if not ``address``."""
    from mecflight.executor import UNREACHABLE  # the one wording, as mecflight.executor.connect

    if address is None:
        return
    match = _ADDRESS.fullmatch(address.strip())
    if match is None or match["scheme"] not in (None, "tcp"):
        return
    host = match["host"].strip("[]")
    try:
        with socket.create_connection((host, int(match["port"])), timeout=timeout_s):
            pass
    except OSError as exc:
        why = "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise InputError(flag, shown or address, f"{UNREACHABLE}: {why}") from None
