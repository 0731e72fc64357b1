"""Plan files (docs/design.md §11): JSON ``"schema": "mecflight.plan/1"``.

A plan holds the scenario it was made from, the drawn instance, the method,
the decisions (trajectory and the offload list), the metrics and the history
(ρ per outer iteration, timings, iteration counts, ``sca_status``: the status of
every SCA convex solve, absent in older plans), so it can be re-evaluated and
flown with nothing else. Floats are written with
Python's shortest round-trip repr, so read → write reproduces the file exactly.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import InputError
from planner.instance import Instance
from planner.model import Decisions, Metrics, load_factor
from planner.result import PlanResult, Status
from planner.scenario import Scenario, read_text, scenario_from_dict

__all__ = ["SCHEMA", "Plan", "plan_from_dict", "read_plan", "write_plan"]

SCHEMA = "mecflight.plan/1"
_SCA_STATUSES = ("solved", "almost_solved", "failed")  # planner.trajectory.StepStatus values
_METRIC_KEYS = ("objective", "delay_s", "uav_energy_j", "offloaded_bits", "deadline_misses",
                "flight_energy_j", "compute_energy_j", "tasks", "load_factor")


@dataclass(frozen=True, eq=False)
class Plan:
    scenario: Scenario
    instance: Instance
    method: str
    status: Status
    decisions: Decisions
    metrics: Metrics
    history: dict[str, Any]  # objective per outer iteration, timings, iteration counts, details

    @classmethod
    def from_result(cls, scenario: Scenario, instance: Instance, result: PlanResult) -> "Plan":
        if not result.status.has_plan or result.decisions is None or result.metrics is None:
            raise ValueError(f"{result.method} produced no plan: {result.status.value}: {result.reason}")
        history = {
            "objective": [float(x) for x in result.objective_history],
            "timings": {"wall_s": float(result.timings.wall_s), "solver_s": float(result.timings.solver_s)},
            "outer_iterations": int(result.outer_iterations),
            "sca_iterations": int(result.sca_iterations),
            "sca_status": list(result.sca_status),
            "details": result.details,
        }
        return cls(scenario, instance, result.method, result.status, result.decisions, result.metrics, history)

    def save(self, path: str | Path) -> None:
        """Write the plan as JSON (:func:`write_plan`, atomic)."""
        write_plan(self, path)

    @classmethod
    def load(cls, path: str | Path) -> "Plan":
        """A validated plan from a JSON file (:func:`read_plan`)."""
        return read_plan(path)

    def offload_records(self) -> list[dict[str, Any]]:
        slot, user, uav = np.nonzero(self.decisions.offload)
        return [
            {"slot": int(n), "user": int(u), "uav": int(m), "cpu_hz": float(self.decisions.cpu_hz[n, u, m])}
            for n, u, m in zip(slot, user, uav)
        ]

    def to_dict(self) -> dict[str, Any]:
        inst, d = self.instance, self.decisions
        n_slot = self.scenario.time.n_slots
        return {
            "schema": SCHEMA,
            "method": self.method,
            "status": self.status.value,
            "scenario": self.scenario.to_dict(),
            "instance": {
                "seed": inst.seed,
                "user_pos_m": inst.user_pos_m.tolist(),
                "task_bits": inst.task_bits.tolist(),
                "cycles_per_bit": inst.cycles_per_bit.tolist(),
                "deadline_s": inst.deadline_s.tolist(),
            },
            "trajectory": {
                "t_s": (np.arange(n_slot) * self.scenario.time.slot_s).tolist(),
                "pos_m": d.pos_m.tolist(),
                "vel_m_s": d.vel_m_s.tolist(),
                "acc_m_s2": d.acc_m_s2.tolist(),
            },
            "offload": self.offload_records(),
            "metrics": self.metrics.to_dict(),
            "history": self.history,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, allow_nan=False) + "\n"


def _get(data: Any, key: str, source: str, prefix: str = "") -> Any:
    if not isinstance(data, dict):
        raise InputError(source, prefix or "(top)", "expected an object")
    if key not in data:
        raise InputError(source, f"{prefix}.{key}" if prefix else key, "missing")
    return data[key]


def _array(value: Any, shape: tuple[int, ...], source: str, key: str, *, nonneg: bool = False) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(source, key, f"expected numbers of shape {list(shape)}") from None
    if arr.shape != shape:
        raise InputError(source, key, f"has shape {list(arr.shape)}, expected {list(shape)}")
    if not np.isfinite(arr).all():
        raise InputError(source, key, "contains a non-finite number")
    if nonneg and (arr < 0).any():
        raise InputError(source, key, "contains a negative number")
    return arr


def plan_from_dict(data: Any, source: str = "<plan>") -> Plan:
    """Validate a decoded plan document and build a :class:`Plan`."""
    schema = _get(data, "schema", source)
    if schema != SCHEMA:
        raise InputError(source, "schema", f"expected {SCHEMA!r}, got {schema!r}")
    raw_scenario = _get(data, "scenario", source)
    if isinstance(raw_scenario, dict) and "compute" not in raw_scenario:
        # Plans written before the compute model was a key were made under the paper's per-slot model.
        raw_scenario = {**raw_scenario, "compute": {"occupancy": "per-slot"}}
    scenario = scenario_from_dict(raw_scenario, source=f"{source}: scenario")
    n_uav, n_slot, n_user = scenario.uav.count, scenario.time.n_slots, scenario.users.count
    method = _get(data, "method", source)
    if not isinstance(method, str) or not method:
        raise InputError(source, "method", "expected a method name")
    status_raw = _get(data, "status", source)
    try:
        status = Status(status_raw)
    except ValueError:
        raise InputError(source, "status", f"unknown status {status_raw!r}") from None
    if not status.has_plan:
        raise InputError(source, "status", f"{status.value} plans hold no decisions")

    raw = _get(data, "instance", source)
    seed = _get(raw, "seed", source, "instance")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise InputError(source, "instance.seed", f"expected an integer, got {seed!r}")
    instance = Instance(
        seed=seed,
        user_pos_m=_array(_get(raw, "user_pos_m", source, "instance"), (n_user, 2), source, "instance.user_pos_m"),
        task_bits=_array(_get(raw, "task_bits", source, "instance"), (n_slot, n_user), source, "instance.task_bits", nonneg=True),
        cycles_per_bit=_array(_get(raw, "cycles_per_bit", source, "instance"), (n_user,), source, "instance.cycles_per_bit", nonneg=True),
        deadline_s=_array(_get(raw, "deadline_s", source, "instance"), (n_user,), source, "instance.deadline_s", nonneg=True),
    )

    traj = _get(data, "trajectory", source)
    shape = (n_uav, n_slot, 2)
    pos = _array(_get(traj, "pos_m", source, "trajectory"), shape, source, "trajectory.pos_m")
    vel = _array(_get(traj, "vel_m_s", source, "trajectory"), shape, source, "trajectory.vel_m_s")
    acc = _array(_get(traj, "acc_m_s2", source, "trajectory"), shape, source, "trajectory.acc_m_s2")
    t_s = _array(_get(traj, "t_s", source, "trajectory"), (n_slot,), source, "trajectory.t_s")
    if not np.allclose(t_s, np.arange(n_slot) * scenario.time.slot_s, rtol=0, atol=1e-9):
        raise InputError(source, "trajectory.t_s", "does not match the scenario's slots")

    offload = np.zeros((n_slot, n_user, n_uav), dtype=bool)
    cpu_hz = np.zeros((n_slot, n_user, n_uav))
    records = _get(data, "offload", source)
    if not isinstance(records, list):
        raise InputError(source, "offload", "expected a list")
    limits = {"slot": n_slot, "user": n_user, "uav": n_uav}
    for i, rec in enumerate(records):
        key = f"offload[{i}]"
        if not isinstance(rec, dict) or set(rec) != {"slot", "user", "uav", "cpu_hz"}:
            raise InputError(source, key, "expected {slot, user, uav, cpu_hz}")
        idx = []
        for name, limit in limits.items():
            v = rec[name]
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < limit:
                raise InputError(source, f"{key}.{name}", f"must be an integer in [0, {limit}), got {v!r}")
            idx.append(v)
        cpu = rec["cpu_hz"]
        if isinstance(cpu, bool) or not isinstance(cpu, (int, float)) or not math.isfinite(cpu) or cpu <= 0:
            raise InputError(source, f"{key}.cpu_hz", f"must be a positive number, got {cpu!r}")
        n, u, m = idx
        if offload[n, u, m]:
            raise InputError(source, key, f"duplicates slot {n}, user {u}, uav {m}")
        offload[n, u, m] = True
        cpu_hz[n, u, m] = float(cpu)

    raw_metrics = _get(data, "metrics", source)
    values = {}
    if isinstance(raw_metrics, dict) and "load_factor" not in raw_metrics:
        # Plans written before the load factor was stored: it is a function of scenario and instance.
        raw_metrics = {**raw_metrics, "load_factor": load_factor(scenario, instance)}
    for k in _METRIC_KEYS:
        v = _get(raw_metrics, k, source, "metrics")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(source, f"metrics.{k}", f"expected a finite number, got {v!r}")
        values[k] = v
    metrics = Metrics(**{k: (int(values[k]) if k in ("deadline_misses", "tasks") else float(values[k])) for k in _METRIC_KEYS})
    history = _get(data, "history", source)
    if not isinstance(history, dict):
        raise InputError(source, "history", "expected an object")
    # Optional (plans written before it have none): each SCA convex solve's status.
    sca_status = history.get("sca_status", [])
    if not isinstance(sca_status, list) or not all(v in _SCA_STATUSES for v in sca_status):
        raise InputError(source, "history.sca_status", f"expected a list of {', '.join(_SCA_STATUSES)}")
    return Plan(scenario, instance, method, status, Decisions(pos, vel, acc, offload, cpu_hz), metrics, history)


def read_plan(path: str | Path) -> Plan:
    source = str(path)
    text = read_text(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(source, "", f"invalid JSON: {exc}") from None
    return plan_from_dict(data, source)


def write_plan(plan: Plan, path: str | Path) -> None:
    """Write atomically: a crash mid-write never leaves half a plan."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(plan.to_json(), encoding="utf-8")
    tmp.replace(path)
