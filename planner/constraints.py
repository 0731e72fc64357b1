"""Independent constraint checker: the worst violation per constraint family.

It recomputes everything from the scenario, the instance and the decisions,
sharing no code with the solvers beyond the model of :mod:`planner.model`, so
a planner bug cannot hide its own violations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.instance import Instance
from planner.keepout import Clearance, trajectory_clearance
from planner.model import Decisions, channel_gain, rate_bps, uav_user_distance_m
from planner.scenario import Scenario

__all__ = ["FAMILIES", "ConstraintReport", "Violation", "check_constraints"]

# family -> (unit, absolute tolerance)
FAMILIES: dict[str, tuple[str, float]] = {
    "speed_min": ("m/s", 1e-3),
    "speed_max": ("m/s", 1e-3),
    "accel_max": ("m/s²", 1e-4),
    "accel_jump": ("m/s²", 1e-4),
    "dynamics": ("m", 1e-3),
    "slot_distance": ("m", 1e-3),
    "separation": ("m", 1e-3),
    "periodic": ("m", 1e-3),
    "area": ("m", 1e-3),
    "single_uav": ("tasks", 0.0),
    "capacity": ("tasks", 0.0),
    "cpu_sum": ("Hz", 1.0),
    "cpu_share": ("Hz", 1.0),
    "offload_without_task": ("tasks", 0.0),
    "offload_deadline": ("s", 1e-6),
    "no_fly": ("m", 1e-3),  # inside a zone's margin, anywhere on a slot's straight chord
}


@dataclass(frozen=True)
class Violation:
    family: str
    amount: float  # ≥ 0; how far past the limit, in the family's unit
    where: str  # e.g. "uav 1, slot 7"

    @property
    def unit(self) -> str:
        return FAMILIES[self.family][0]

    def __str__(self) -> str:
        return f"{self.family}: {self.where}: exceeds the limit by {self.amount:.6g} {self.unit}"


@dataclass(frozen=True)
class ConstraintReport:
    """worst[family] is the largest violation (0 when satisfied); ``clearance`` the chord that comes closest
    to its no-fly zone's margin (None without zones)."""

    worst: dict[str, Violation]
    clearance: Clearance | None = None

    @property
    def violations(self) -> list[Violation]:
        return [v for v in self.worst.values() if v.amount > FAMILIES[v.family][1]]

    @property
    def ok(self) -> bool:
        return not self.violations

    def first(self) -> Violation | None:
        bad = self.violations
        return bad[0] if bad else None


def _worst(family: str, excess: np.ndarray, describe) -> Violation:
    if excess.size == 0:
        return Violation(family, 0.0, "-")
    idx = np.unravel_index(int(np.argmax(excess)), excess.shape)
    amount = float(excess[idx])
    return Violation(family, max(amount, 0.0), describe(*idx) if amount > 0 else "-")


def check_constraints(scenario: Scenario, instance: Instance, d: Decisions) -> ConstraintReport:
    uav, dt = scenario.uav, scenario.time.slot_s
    n_uav, n_slot = uav.count, scenario.time.n_slots
    expect = (n_uav, n_slot, 2)
    for name in ("pos_m", "vel_m_s", "acc_m_s2"):
        if getattr(d, name).shape != expect:
            raise ValueError(f"{name} has shape {getattr(d, name).shape}, expected {expect}")
    pos, vel, acc = d.pos_m, d.vel_m_s, d.acc_m_s2
    at_slot = lambda m, n: f"uav {m}, slot {n}"  # noqa: E731
    worst: dict[str, Violation] = {}
    speed = np.linalg.norm(vel, axis=2)
    worst["speed_min"] = _worst("speed_min", uav.speed_min_m_s - speed, at_slot)
    worst["speed_max"] = _worst("speed_max", speed - uav.speed_max_m_s, at_slot)
    # a[N-1] drives no transition; only a[0..N-2] are decisions.
    accel = np.linalg.norm(acc[:, :-1], axis=2)
    worst["accel_max"] = _worst("accel_max", accel - uav.accel_max_m_s2, at_slot)
    jump = np.linalg.norm(np.diff(acc[:, :-1], axis=1), axis=2)
    worst["accel_jump"] = _worst("accel_jump", jump - 0.5 * uav.jerk_max_m_s3 * dt, lambda m, n: at_slot(m, n + 1))
    pos_err = np.linalg.norm(pos[:, 1:] - (pos[:, :-1] + vel[:, :-1] * dt + 0.5 * acc[:, :-1] * dt**2), axis=2)
    vel_err = np.linalg.norm(vel[:, 1:] - (vel[:, :-1] + acc[:, :-1] * dt), axis=2) * dt
    worst["dynamics"] = _worst("dynamics", np.maximum(pos_err, vel_err), lambda m, n: at_slot(m, n + 1))
    step = np.linalg.norm(np.diff(pos, axis=1), axis=2)
    worst["slot_distance"] = _worst("slot_distance", step - uav.speed_max_m_s * dt, lambda m, n: at_slot(m, n + 1))
    if n_uav > 1:
        gap = np.linalg.norm(pos[:, None] - pos[None, :], axis=3)  # (M, M, N)
        gap[np.arange(n_uav), np.arange(n_uav)] = np.inf
        worst["separation"] = _worst("separation", uav.separation_min_m - gap, lambda m, i, n: f"uavs {m} and {i}, slot {n}")
    else:
        worst["separation"] = Violation("separation", 0.0, "-")
    start = np.asarray(uav.start_pos_m, dtype=float)
    ends = np.stack([pos[:, 0], pos[:, -1]], axis=1)  # (M, 2, 2)
    pinned = np.stack([start, np.asarray(uav.end_pos_m or uav.start_pos_m, dtype=float)], axis=1)  # q_I, q_F
    end_err = np.linalg.norm(ends - pinned, axis=2)
    worst["periodic"] = _worst("periodic", end_err, lambda m, k: f"uav {m}, {'first' if k == 0 else 'last'} slot")
    size = np.array([scenario.area.size_x_m, scenario.area.size_y_m])
    outside = np.maximum(-pos, pos - size).max(axis=2)
    worst["area"] = _worst("area", outside, at_slot)

    has_task = instance.task_bits > 0
    off = d.offload.astype(bool)
    at_task = lambda n, u: f"slot {n}, user {u}"  # noqa: E731
    worst["single_uav"] = _worst("single_uav", off.sum(axis=2) - 1.0, at_task)
    worst["capacity"] = _worst("capacity", off.sum(axis=1) - float(uav.tasks_per_slot_max), lambda n, m: f"uav {m}, slot {n}")
    cpu = np.where(off, d.cpu_hz, 0.0)
    # Under the queued model a server's capacity holds over time by construction (planner/queueing.py):
    # a slot's shares may sum above f_max because its tasks run one after another.
    slot_sum = cpu.sum(axis=1) - uav.cpu_max_hz if scenario.compute.occupancy == "per-slot" else np.zeros_like(cpu[:, 0])
    worst["cpu_sum"] = _worst("cpu_sum", slot_sum, lambda n, m: f"uav {m}, slot {n}")
    # An offloaded task must get a positive share no larger than the server.
    share_bad = np.where(off & has_task[:, :, None], np.maximum(-d.cpu_hz, d.cpu_hz - uav.cpu_max_hz), 0.0)
    share_bad = np.where(off & has_task[:, :, None] & ~(d.cpu_hz > 0), uav.cpu_max_hz, share_bad)
    worst["cpu_share"] = _worst("cpu_share", share_bad, lambda n, u, m: f"slot {n}, user {u}, uav {m}")
    worst["offload_without_task"] = _worst(
        "offload_without_task", (off & ~has_task[:, :, None]).any(axis=2).astype(float), at_task
    )
    dist = uav_user_distance_m(pos, instance.user_pos_m, uav.altitude_m)
    rate = rate_bps(channel_gain(dist, uav.altitude_m, scenario.channel), scenario)
    bits = instance.task_bits[:, :, None]
    work = bits * instance.cycles_per_bit[None, :, None]
    active = off & has_task[:, :, None] & (d.cpu_hz > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_off = np.where(active, bits / rate + work / np.where(active, d.cpu_hz, 1.0), 0.0)
    late = np.where(active, t_off - instance.deadline_s[None, :, None], 0.0)
    worst["offload_deadline"] = _worst("offload_deadline", late, lambda n, u, m: f"slot {n}, user {u}, uav {m}")
    # No-fly zones: the straight chord between slot points, not only the points (planner.keepout).
    clear = trajectory_clearance(scenario.no_fly, pos)
    worst["no_fly"] = Violation("no_fly", 0.0, "-")  # no zones: nothing to violate
    if clear is not None:
        where = f"zone #{clear.zone + 1}, uav {clear.uav}, slots {clear.slot}-{clear.slot + 1}"
        worst["no_fly"] = Violation("no_fly", max(clear.shortfall_m, 0.0), where if clear.shortfall_m > 0 else "-")
    return ConstraintReport(worst, clear)
