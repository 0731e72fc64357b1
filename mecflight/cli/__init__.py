"""`mecflight` command line: parses, calls a typed job, prints.

One module per command group (``plan``, ``experiments``, ``pareto``, ``fly``, ``sitl``,
``view``, ``export``, ``trial``), the shared argument types in :mod:`mecflight.cli.args`
and the consoles in :mod:`mecflight.cli.console`.

Exit codes: 0 ok; 1 the job ran and failed (infeasible, violations); 2 bad
input (one line ``PATH: key: what is wrong`` on stderr); 128 + the signal when
interrupted by SIGINT, SIGTERM or SIGHUP (130, 143, 129; :mod:`mecflight.signals`).
"""

from mecflight.cli.app import build_parser, main

__all__ = ["build_parser", "main"]
