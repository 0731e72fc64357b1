"""Seeded draw of one problem instance: where users stand and what they ask.

Same scenario and seed give the same instance on every machine (numpy's
PCG64 via ``default_rng``); the instance is stored in the plan, so a plan can
be re-evaluated without re-drawing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.queueing import QueueState
from planner.scenario import Scenario

__all__ = ["Instance", "generate_instance"]


@dataclass(frozen=True, eq=False)
class Instance:
    """What the users ask for.

    seed: the seed it was drawn with.
    user_pos_m: (n_user, 2) ground positions, area frame (x east, y north).
    task_bits: (n_slot, n_user) task size D_u[n]; 0 where a user has no task.
    cycles_per_bit: (n_user,) computation intensity C_u.
    deadline_s: (n_user,) deadline tau_u.
    backlog: under the queued model, (servers (n_uav,), devices (n_user,)) the processors' bookings left at
      slot 0 by tasks before it, times relative to slot 0 (a replan mid-flight starts from the measured
      queues); None: every processor idle. Not stored in plan files, not compared.
    """

    seed: int
    user_pos_m: np.ndarray
    task_bits: np.ndarray
    cycles_per_bit: np.ndarray
    deadline_s: np.ndarray
    backlog: tuple[tuple[QueueState, ...], tuple[QueueState, ...]] | None = None

    @property
    def n_user(self) -> int:
        return self.user_pos_m.shape[0]

    @property
    def n_slot(self) -> int:
        return self.task_bits.shape[0]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Instance):
            return NotImplemented
        return self.seed == other.seed and all(
            np.array_equal(getattr(self, k), getattr(other, k))
            for k in ("user_pos_m", "task_bits", "cycles_per_bit", "deadline_s")
        )


def generate_instance(scenario: Scenario, seed: int) -> Instance:
    """Draw users, task sizes and deadlines for ``scenario``."""
    rng = np.random.default_rng(seed)
    users, area = scenario.users, scenario.area
    n_user, n_slot = users.count, scenario.time.n_slots
    if users.pos_m:
        user_pos_m = np.asarray(users.pos_m, dtype=float)
        rng.uniform(size=(n_user, 2))  # keep the stream aligned with drawn positions
    else:
        user_pos_m = rng.uniform(size=(n_user, 2)) * np.array([area.size_x_m, area.size_y_m])
    bits = rng.uniform(users.task_bits_min, users.task_bits_max, size=(n_slot, n_user))
    has_task = rng.uniform(size=(n_slot, n_user)) < users.task_probability
    task_bits = np.where(has_task, bits, 0.0)
    cycles_per_bit = np.full(n_user, users.cycles_per_bit)
    deadline_s = rng.uniform(users.deadline_min_s, users.deadline_max_s, size=n_user)
    return Instance(
        seed=int(seed),
        user_pos_m=user_pos_m,
        task_bits=task_bits,
        cycles_per_bit=cycles_per_bit,
        deadline_s=deadline_s,
    )
