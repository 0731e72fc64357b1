"""A plan as the per-slot series the recordings show (positions, who serves whom, metrics per slot)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.model import airspeed_m_s, evaluate, propulsion_power_w
from planner.plan import Plan

from mecflight.viz.style import LOCAL_TASK, NO_TASK

__all__ = ["plan_series", "plan_summary", "PlanSeries"]


@dataclass(frozen=True, eq=False)
class PlanSeries:
    """Per-slot views of a plan, as they are logged.

    t_s: (n_slot,) slot start times; pos_xyz_m: (n_uav, n_slot, 3) planned positions at altitude;
    user_xyz_m: (n_user, 3) on the ground; serving: (n_slot, n_user) int, the UAV index a task
    is offloaded to, -1 local, -2 no task; delay_s: (n_slot,) total task delay;
    uav_energy_j: (n_slot, n_uav) flight + compute energy; offloaded_bits: (n_slot,).
    """

    t_s: np.ndarray
    pos_xyz_m: np.ndarray
    user_xyz_m: np.ndarray
    serving: np.ndarray
    delay_s: np.ndarray
    uav_energy_j: np.ndarray
    offloaded_bits: np.ndarray


def plan_series(plan: Plan) -> PlanSeries:
    """Slot-level series of a plan; sums over slots give the plan's metrics."""
    sc, inst, d = plan.scenario, plan.instance, plan.decisions
    n_uav, n_slot = d.pos_m.shape[:2]
    slot_s = sc.time.slot_s
    pos = np.concatenate([d.pos_m, np.full((n_uav, n_slot, 1), sc.uav.altitude_m)], axis=2)
    users = np.concatenate([inst.user_pos_m, np.zeros((inst.user_pos_m.shape[0], 1))], axis=1)
    has_task = inst.task_bits > 0
    offload = d.offload.astype(bool) & has_task[:, :, None]  # (N, U, M)
    is_off = offload.any(axis=2)
    serving = np.where(is_off, offload.argmax(axis=2), np.where(has_task, LOCAL_TASK, NO_TASK))
    ev = evaluate(sc, inst, d)
    work = inst.task_bits * inst.cycles_per_bit[None, :]
    flight_j = propulsion_power_w(airspeed_m_s(d.vel_m_s, sc), sc.propulsion).T * slot_s  # (N, M)
    compute_j = np.where(offload, sc.uav.switched_capacitance * d.cpu_hz**2 * work[:, :, None], 0.0).sum(axis=1)
    return PlanSeries(
        t_s=np.arange(n_slot) * slot_s,
        pos_xyz_m=pos,
        user_xyz_m=users,
        serving=serving.astype(np.int64),
        delay_s=ev.delay_s.sum(axis=1),
        uav_energy_j=flight_j + compute_j,
        offloaded_bits=np.where(is_off, inst.task_bits, 0.0).sum(axis=1),
    )


def plan_summary(plan: Plan) -> str:
    sc, m = plan.scenario, plan.metrics
    history = plan.history.get("objective") or []
    rows = [
        ("method", f"{plan.method} ({plan.status.value})"),
        ("seed", str(plan.instance.seed)),
        ("UAVs × users × slots", f"{sc.uav.count} × {sc.users.count} × {sc.time.n_slots} (slot {sc.time.slot_s:g} s)"),
        ("area", f"{sc.area.size_x_m:g} × {sc.area.size_y_m:g} m, altitude {sc.uav.altitude_m:g} m"),
        ("objective", f"{m.objective:.6g}"),
        ("total delay", f"{m.delay_s:.6g} s"),
        ("UAV energy", f"{m.uav_energy_j:.6g} J (flight {m.flight_energy_j:.6g}, compute {m.compute_energy_j:.6g})"),
        ("offloaded", f"{m.offloaded_bits:.6g} bit"),
        ("deadline misses", f"{m.deadline_misses} of {m.tasks} tasks"),
        ("outer iterations", str(len(history))),
    ]
    table = "\n".join(f"| {k} | {v} |" for k, v in rows)
    return f"## {plan.method} plan\n\n| | |\n|---|---|\n{table}\n"
