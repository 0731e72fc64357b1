"""The `mecflight` parser and entry point: one-line usage errors, signals, exit codes.

Each command group lives in its own module of :mod:`mecflight.cli` and registers its
subcommands through ``add_parsers(subparsers)``; this module only assembles them.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import re
import sys
from typing import Sequence

from planner.errors import InputError

from mecflight import __version__
from mecflight.cli.console import err, error_line
from mecflight.signals import exit_code, raise_on_signals

__all__ = ["COMMANDS", "Parser", "build_parser", "main"]


class Parser(argparse.ArgumentParser):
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
        error_line(f"{flag}: unrecognized option of `{self.prog}`{hint} (see `{self.prog} --help`)")
        sys.exit(2)

    def error(self, message: str):  # type: ignore[override]
        match = re.fullmatch(r"argument (?P<name>[^:]+): (?P<problem>.*)", message, flags=re.S)
        action = None if match is None else next(
            (a for a in self._actions if a.option_strings and "/".join(a.option_strings) == match["name"]), None)
        if action is not None:
            flag = next((s for s in action.option_strings if s.startswith("--")), action.option_strings[0])
            error_line(f"{flag}: {match['problem']}")
        else:
            error_line(f"{self.prog}: {message} (see `{self.prog} --help`)")
        sys.exit(2)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole parser; or, given a ``command`` of :data:`COMMANDS`, one with only its group's subcommands.

    ``main`` builds the one a command line names, so ``mecflight plan bad.toml`` imports the plan
    commands and their jobs, not the flight stack, the SITL and the sweeps too; a command line it
    cannot place (``--help``, ``--version``, a misspelt command) gets the whole parser and its messages."""
    parser = Parser(prog="mecflight", description="Plan, compare and fly multi-UAV MEC missions (JTORATC).")
    parser.add_argument("--version", action="version", version=f"mecflight {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    groups = _COMMAND_GROUPS if command is None else (COMMANDS[command],)
    for group in groups:
        importlib.import_module(f"mecflight.cli.{group}").add_parsers(sub)
    return parser


# Modules of this package that each register their own subcommands via add_parsers(subparsers), in help order.
_COMMAND_GROUPS: tuple[str, ...] = ("plan", "view", "experiments", "fly", "sitl", "pareto", "export", "trial")

# Each command -> the module that registers it (tests/unit/test_cli.py checks it against the whole parser).
COMMANDS: dict[str, str] = {"scenario": "plan", "plan": "plan", "evaluate": "plan", "view": "view",
                            "compare": "experiments", "sweep": "experiments", "fly": "fly", "sitl": "sitl",
                            "pareto": "pareto", "export": "export", "trial": "trial"}


def _command_of(argv: Sequence[str]) -> str | None:
    """The command a command line names, when its first word is one (the top parser's only options are
    ``--help`` and ``--version``, so a command comes first or not at all)."""
    return argv[0] if argv and argv[0] in COMMANDS else None


# Library errors name the parameter (``offloading``); the command line names its flag.
_FLAG_OF = {"method": "--method", "seed": "--seed", "output": "--output", "offloading": "--offloading", "values": "--values", "seeds": "--seeds",
            "methods": "--methods", "objectives": "--objectives", "points": "--points", "workers": "--workers",
            "cluster": "--cluster", "connect_timeout": "--connect-timeout", "backend": "--backend",
            "connect": "--connect", "speedup": "--speedup", "out_dir": "--out", "personality": "--personality",
            "signing_key": "--signing-key-file", "link_faults": "--link-faults", "link_loss_s": "--link-loss-s",
            "give_up_s": "--give-up-s", "edge_executor": "--edge-executor", "rerun": "--rerun",
            "replan_every": "--replan-every", "replan_budget_s": "--replan-budget-s", "compare": "--compare",
            "mode": "--mode", "control": "--control", "policies": "--policies"}


def _as_flag(exc: InputError) -> InputError:
    flag = _FLAG_OF.get(exc.source)
    return InputError(flag, exc.key, exc.problem) if flag else exc


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_of(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a usage error (its line is printed), --help or --version: a status, as from a job
        return 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 2
    try:
        # Installed whatever the parent left: a job started with `&` from a script inherits SIGINT ignored.
        with raise_on_signals():
            return args.func(args)
    except InputError as exc:
        error_line(str(_as_flag(exc)))
        return 2
    except KeyboardInterrupt as exc:
        err.print("interrupted")
        return exit_code(exc)


if __name__ == "__main__":
    sys.exit(main())
