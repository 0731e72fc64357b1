"""What every command prints with: the two consoles, the one-line error, the progress bar.

Shared by the command modules of :mod:`mecflight.cli`, so a piped table is as wide and an
error line as unwrapped in ``plan`` as in ``sweep``.
"""

from __future__ import annotations

import sys

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

__all__ = ["ProgressBar", "err", "error_line", "metrics_table", "out"]

out = Console(highlight=False)
if not out.is_terminal:
    out = Console(highlight=False, width=160)  # a piped table is not folded to 80 columns
err = Console(stderr=True, highlight=False)


def error_line(message: str) -> None:
    """One unwrapped line on stderr, whatever the terminal width."""
    sys.stderr.write(message.replace("\n", " ") + "\n")


def metrics_table(title: str, rows: dict[str, dict[str, float]]) -> Table:
    """One row per metric, one column per entry of ``rows`` (e.g. stored, recomputed)."""
    table = Table(title=title)
    table.add_column("metric")
    for column in rows:
        table.add_column(column, justify="right")
    keys = next(iter(rows.values())).keys()
    for key in keys:
        table.add_row(key, *(_number(rows[c][key]) for c in rows))
    return table


def _number(value: float) -> str:
    if isinstance(value, int):
        return str(value)
    return f"{value:.6g}"


class ProgressBar:
    """A rich progress bar over cells on stderr, started by the job's first report.

    Not on entering the block: the job checks its inputs (a CSV of another scenario, an
    unreachable cluster) before it reports, and a bad one must be the only line printed."""

    def __init__(self, label: str) -> None:
        self.progress = Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                                 TimeRemainingColumn(), console=err, transient=False)
        self.task = None

    def __enter__(self) -> "ProgressBar":
        return self

    def __call__(self, done: int, total: int) -> None:
        if self.task is None:
            self.progress.start()
            self.task = self.progress.add_task("cells", total=total)
        self.progress.update(self.task, completed=done, total=total)

    def __exit__(self, *exc) -> None:
        if self.task is not None:
            self.progress.stop()
