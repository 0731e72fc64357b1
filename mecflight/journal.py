"""The task journal: ``jobs.csv`` written as the flight goes, so a killed ground station loses no finished task.

The columns are the ledger's (docs/design.md §11.4, :meth:`mecflight.dispatch.Ledger.write_csv`). While a flight
runs the file is a journal: after the header, a ``routed`` row each time a task is released on a route (or moved
to another), and its terminal row (``done_local``, ``done_uav``, ``missed_deadline``) when it finishes, in the
order they happen. The flight's end replaces it by the compacted ledger, one row per task. ``fly --resume``
(:mod:`mecflight.resume`) reads either with :func:`read_journal` and appends to it.
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from planner.errors import InputError

from mecflight.dispatch import JobState, Route, Task, TaskResult

__all__ = ["COLUMNS", "ROUTED", "Journal", "JournalState", "csv_line", "jobs_row", "read_journal"]

COLUMNS = ("task_id", "slot", "user", "bits", "deadline_s", "planned_where", "planned_delay_s", "where",
           "realized_delay_s", "met_deadline", "state", "rerouted", "rate_bps", "cpu_hz", "queue_wait_s",
           "plan_version", "routed_by")
ROUTED = "routed"  # a journal row's state when the task is released on a route (not a terminal state)


def csv_line(values) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


def jobs_row(task: Task, r: TaskResult | None, route: Route | None, rerouted: bool, state: str | None = None) -> list:
    """One jobs.csv row: the task's result (terminal), or with ``state`` ``routed`` or ``lost`` only its route."""
    planned = "local" if task.planned_uav is None else f"uav{task.planned_uav}"
    planned = planned if task.foreseen else "unforeseen"
    planned_delay = f"{task.planned_delay_s:.6f}" if task.foreseen else ""
    version = [route.plan_version, route.routed_by] if route is not None else ["", ""]
    head = [task.task_id, task.slot, task.user, task.bits, task.deadline_s, planned, planned_delay]
    if r is None:
        if state == ROUTED and route is not None:
            where = "local" if route.uav is None else f"uav{route.uav}"
            return [*head, where, "", "", ROUTED, route.rerouted, "", route.cpu_hz if route.uav is not None else "", "",
                    *version]
        return [*head, "", "", "", "lost", rerouted, "", "", "", *version]
    cpu = (route.cpu_hz if route is not None and route.uav is not None else task.planned_cpu_hz)
    return [*head, r.where, f"{r.delay_s:.6f}", r.met_deadline, r.state.value, r.rerouted, f"{r.rate_bps:.1f}",
            cpu if r.uav is not None else "", f"{r.queue_wait_s:.6f}", *version]


class Journal:
    """``jobs.csv`` while a flight runs: the header, then a ``routed`` row when a task is released (or re-routed)
    and a terminal row when it finishes, in the order they happen.

    Each row is one ``os.write`` of a whole line on an ``O_APPEND`` descriptor, so a SIGKILL at any moment leaves
    whole rows (the kernel has them; no fsync: the threat is the process dying, not the machine) and every task that
    finished before it. The end of the flight replaces the journal by the compacted ledger
    (:meth:`Ledger.write_csv`, same columns). ``append``: keep what is there (``fly --resume``).
    """

    def __init__(self, path: str | Path, append: bool = False) -> None:
        self.path = Path(path)
        fresh = not append or not self.path.exists() or self.path.stat().st_size == 0
        flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND | (os.O_TRUNC if fresh else 0)
        self._fd: int | None = os.open(self.path, flags, 0o644)
        if fresh:
            self._write(csv_line(COLUMNS))
        elif not self.path.read_bytes().endswith(b"\n"):
            self._write("\n")  # a row torn by the kill ends here; the reader skips it

    def _write(self, line: str) -> None:
        if self._fd is not None:
            os.write(self._fd, line.encode())

    def routed(self, task: Task, route: Route) -> None:
        self._write(csv_line(jobs_row(task, None, route, route.rerouted, state=ROUTED)))

    def finished(self, result: TaskResult, route: Route | None) -> None:
        self._write(csv_line(jobs_row(result.task, result, route, result.rerouted)))

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


@dataclass(frozen=True)
class JournalState:
    """What a journal says happened: terminal results and last routes by task id, rerouted ids, torn rows skipped."""

    results: dict[int, TaskResult]
    routes: dict[int, Route]
    rerouted: frozenset[int]
    torn_rows: int


def read_journal(path: str | Path, tasks: list[Task], scenario) -> JournalState:
    """Read a journal (or a compacted ledger) of ``tasks``; :class:`InputError` for a file that is not one.

    A row cut short by a kill (the last line without its newline, or a line with fewer fields than the header,
    which an appending resume leaves behind) is skipped and counted; a full row with bad values, a task that is
    not the plan's, or two terminal rows of one task are refused."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(str(path), "", f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise InputError(str(path), "", "not a jobs.csv journal (not UTF-8 text)") from None
    lines = text.split("\n")
    torn = 0
    if lines and lines[-1] != "":
        lines, torn = lines[:-1], 1  # the last row was being written when the process died
    lines = [line for line in lines if line != ""]
    if not lines or next(csv.reader([lines[0]])) != list(COLUMNS):
        raise InputError(str(path), "header", f"not a jobs.csv journal (expected the columns {','.join(COLUMNS)})")
    by_id = {t.task_id: t for t in tasks}
    results: dict[int, TaskResult] = {}
    routes: dict[int, Route] = {}
    rerouted: set[int] = set()
    for number, line in enumerate(lines[1:], start=2):
        values = next(csv.reader([line]), [])
        if len(values) < len(COLUMNS):
            torn += 1  # cut by an earlier kill (a resumed journal ended it with a newline and went on)
            continue
        try:
            row = dict(zip(COLUMNS, values, strict=True))
            task = by_id[int(row["task_id"])]
            if (int(row["slot"]), int(row["user"])) != (task.slot, task.user):
                raise KeyError(row["task_id"])
            route = _route_of(row)
        except (ValueError, KeyError, StopIteration) as exc:
            raise InputError(str(path), f"line {number}", f"not a row of this plan's tasks ({type(exc).__name__}: "
                             f"{exc})") from None
        if row["rerouted"] == "True":
            rerouted.add(task.task_id)
        if row["state"] in (ROUTED, "lost"):
            if route is not None:
                routes[task.task_id] = route
            continue
        if task.task_id in results:
            raise InputError(str(path), f"line {number}", f"task {task.task_id} has a second terminal state")
        try:
            results[task.task_id] = _result_of(task, row, scenario)
        except ValueError as exc:
            raise InputError(str(path), f"line {number}", f"bad terminal row ({exc})") from None
        if route is not None:
            routes.setdefault(task.task_id, route)
    return JournalState(results, routes, frozenset(rerouted), torn)


def _route_of(row: Mapping[str, str]) -> Route | None:
    if row["routed_by"] == "":
        return None
    where = row["where"]
    uav = None if where in ("", "local") else int(where.removeprefix("uav"))
    cpu = float(row["cpu_hz"]) if row["cpu_hz"] else 0.0
    return Route(uav, cpu, rerouted=row["rerouted"] == "True", plan_version=int(row["plan_version"]),
                 routed_by=row["routed_by"])


def _result_of(task: Task, row: Mapping[str, str], scenario) -> TaskResult:
    """A terminal row back as the result it was written from (times to the row's µs; energy from the share)."""
    where = row["where"]
    if row["state"] not in {s.value for s in JobState}:
        raise ValueError(f"unknown state {row['state']!r}")
    uav = None if where == "local" else int(where.removeprefix("uav"))
    finish = task.release_s + float(row["realized_delay_s"])
    energy = 0.0
    if uav is not None:
        share = min(float(row["cpu_hz"]), scenario.uav.cpu_max_hz)
        energy = scenario.uav.switched_capacitance * share**2 * task.work_cycles
    return TaskResult(task, uav, task.release_s, finish, float(row["rate_bps"]), float(row["queue_wait_s"]), energy,
                      row["rerouted"] == "True")
