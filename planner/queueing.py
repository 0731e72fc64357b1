"""Processors that keep their tasks: the queued compute model.

The paper's eq. (4) gives every slot a fresh f_max per server and lets a
device run each of its tasks on its own, although a default task computes
for about 5 s on a 2 s slot. Under ``compute.occupancy = "queued"`` every
processor — each user's device and each UAV's edge server — has its capacity
over time, and this module is the one implementation of how it is shared. The
planner's evaluation (:func:`planner.model.evaluate`) and the dispatcher's
emulated executor (``mecflight.dispatch``) both book tasks through
:func:`admit`, so a plan and its flight cannot disagree on the discipline.

Discipline: FIFO with planned shares. Tasks are booked on a processor in
release order (slot, then user). A task holds ``share_hz`` of its processor's
``capacity_hz`` from its start until it has done ``work_cycles``; it starts at
the earliest time t with

* t ≥ its ready time (release, plus the upload for an offloaded task),
* t ≥ the start of the task booked before it (no overtaking), and
* the shares of the tasks still running at t leave room for its own.

Every earlier task has started by t, so the capacity in use only falls after
t and checking at t is enough. A share above the capacity is clipped to it.
A device books each task at its full f_u: one task at a time. The choice of
FIFO over a work-conserving share of the free capacity keeps each task's
compute rate the one the plan chose (its energy κ f² W is then exact) and
makes a task's finish independent of later bookings.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

__all__ = ["CAPACITY_RTOL", "QueueState", "admit"]

CAPACITY_RTOL = 1e-12  # shares summing to the capacity up to rounding still fit


@dataclass(frozen=True)
class QueueState:
    """One processor's bookings: the last start and the running tasks as (finish_s, share_hz), by finish."""

    last_start_s: float = -math.inf
    running: tuple[tuple[float, float], ...] = ()

    def busy_until_s(self) -> float:
        """When the last booked task finishes (−inf for an idle processor)."""
        return max((f for f, _ in self.running), default=-math.inf)


def admit(state: QueueState, capacity_hz: float, ready_s: float, share_hz: float,
          work_cycles: float) -> tuple[float, float, QueueState]:
    """Book one task: ``(start_s, finish_s, new_state)``; the state is not modified."""
    share = min(share_hz, capacity_hz)
    if not share > 0.0:
        raise ValueError(f"a task needs a positive CPU share (got {share_hz!r} Hz)")
    t = max(ready_s, state.last_start_s)
    jobs = [j for j in state.running if j[0] > t]
    if jobs and share + min(s for _, s in jobs) > capacity_hz * (1.0 + CAPACITY_RTOL):
        # No running job fits beside this one (any non-empty subset of them leaves no room), so the
        # loop below would wait for every one: start at the last finish, in one step, not len(jobs).
        t, jobs = jobs[-1][0], []
    while jobs and sum(s for _, s in jobs) + share > capacity_hz * (1.0 + CAPACITY_RTOL):
        t = jobs[0][0]  # wait for the next finish
        jobs = [j for j in jobs if j[0] > t]
    finish = t + work_cycles / share
    bisect.insort(jobs, (finish, share))
    return t, finish, QueueState(t, tuple(jobs))
