"""``mecflight trial``: fly every (world, policy, seed) in virtual time and tabulate (docs/flying.md, Trials).

Policies:

* ``open``   — the plan made before take-off on the forecast, flown open loop (``--control open``);
* ``closed`` — the same plan, flown with ``--control closed`` (per-slot step and replans, :mod:`mecflight.control`);
* ``clairvoyant`` — JTORATC planned on the *true* tasks (not the faults), flown open loop in the same world:
  with no faults, the reference no online policy should expect to beat.

Seed ``s`` is the plan's instance seed (user positions and the forecast); an ``online`` world's true tasks are
drawn with ``world.tasks.seed + TRUTH_OFFSET + s``, so a seed's truth is never its own forecast. Every flight is
in virtual time, so each row is a pure function of (scenario, world, policy, seed) apart from the wall-time
columns (``replan_wall_p95_s``, ``slot_step_wall_p95_s``, ``wall_s``). Cells run through
:func:`mecflight.executor.fan_out` (serial, a process pool, or a Dask cluster); each finished row is appended to
``DIR/trial.csv`` and a re-run computes only the rows it lacks.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from planner.errors import InputError
from planner.instance import generate_instance
from planner.methods import run_method
from planner.plan import Plan
from planner.scenario import Scenario, load_scenario

from mecflight.executor import fan_out
from mecflight.sweeps import read_rows, write_rows
from mecflight.world import World, load_world

__all__ = ["COLUMNS", "POLICIES", "TRUTH_OFFSET", "TrialCell", "TrialResult", "parse_seed_range", "run_trial_cell",
           "trial"]

POLICIES = ("open", "closed", "clairvoyant")
TRUTH_OFFSET = 1000
COLUMNS = ("world", "policy", "seed", "realised_objective", "delay_s", "deadline_misses", "uav_energy_j",
           "offloaded_bits", "tasks", "tasks_lost", "landed", "speed_ok", "separation_min_m", "replans",
           "replans_rejected", "replan_wall_p95_s", "slot_step_wall_p95_s", "wall_s")
WALL_COLUMNS = ("replan_wall_p95_s", "slot_step_wall_p95_s", "wall_s")
_TEXT = ("world", "policy")


@dataclass(frozen=True)
class TrialCell:
    scenario: Scenario
    world: World
    world_name: str
    policy: str
    seed: int
    replan_every: int = 10
    replan_budget_s: float = 2.0

    @property
    def method(self) -> str:  # what mecflight.sweeps orders cells by
        return self.policy

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.world_name, self.policy, self.seed)


@dataclass(frozen=True)
class TrialResult:
    rows: list[dict[str, Any]]
    csv_path: Path
    computed: int
    resumed: int
    errors: list[dict[str, Any]]


def parse_seed_range(text: str) -> tuple[int, ...]:
    """``0-4`` or ``0,2,5`` or ``3`` → seeds; InputError otherwise."""
    seeds: list[int] = []
    try:
        for part in str(text).split(","):
            lo, _, hi = part.strip().partition("-")
            a, b = int(lo), int(hi) if hi else int(lo)
            if a < 0 or b < a:
                raise ValueError
            seeds.extend(range(a, b + 1))
    except ValueError:
        raise InputError("seeds", str(text), "expected seeds like 0-4 or 0,2,5") from None
    return tuple(dict.fromkeys(seeds))


def _flight_world(cell: TrialCell) -> World:
    w = cell.world
    if cell.policy == "clairvoyant" or not w.online:
        return dataclasses.replace(w, tasks=dataclasses.replace(w.tasks, knowledge="clairvoyant"))
    return dataclasses.replace(w, tasks=dataclasses.replace(w.tasks, seed=w.tasks.seed + TRUTH_OFFSET + cell.seed))


def _truth(cell: TrialCell):
    """The instance the users really ask in this cell (the forecast's positions, the world's tasks)."""
    s = cell.scenario
    forecast = generate_instance(s, cell.seed)
    if not cell.world.online:
        return forecast
    drawn = generate_instance(s, cell.world.tasks.seed + TRUTH_OFFSET + cell.seed)
    return dataclasses.replace(forecast, task_bits=drawn.task_bits, deadline_s=drawn.deadline_s)


def _plan(cell: TrialCell) -> Plan:
    s = cell.scenario
    instance = _truth(cell) if cell.policy == "clairvoyant" else generate_instance(s, cell.seed)
    result = run_method("jtoratc", s, instance)
    return Plan.from_result(s, instance, result)


def run_trial_cell(cell: TrialCell, out_dir: str | Path | None = None) -> dict[str, Any]:
    """Fly one cell in virtual time; its row (an ``error`` row if it raised)."""
    from mecflight.flying import fly

    t0 = time.perf_counter()
    tmp = None
    try:
        plan = _plan(cell)
        if out_dir is None:
            tmp = out_dir = tempfile.mkdtemp(prefix="mecflight-trial-")
        control = "closed" if cell.policy == "closed" else "open"
        report = fly(plan, speedup="max", out_dir=out_dir, world=_flight_world(cell), control=control,
                     replan_every=cell.replan_every, replan_budget_s=cell.replan_budget_s, say=lambda line: None)
        return _row(cell, report.report, time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 — one broken cell must not lose a trial
        return {"world": cell.world_name, "policy": cell.policy, "seed": cell.seed, "status": "error",
                "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _row(cell: TrialCell, doc, wall_s: float) -> dict[str, Any]:
    """One row; ρ is recomputed with the *true* tasks' weights (objective_weights of the truth), the same for
    every policy of a (world, seed), where each flight's own report weighs by the instance its plan was made on."""
    from planner.model import objective_weights

    r, jobs, control = doc.realized, doc.jobs, doc.control or {}
    w = objective_weights(cell.scenario, _truth(cell))
    rho = math.nan if r is None or r.uav_energy_j is None else float(
        w.delay_per_s * r.delay_s + w.energy_per_j * r.uav_energy_j - w.bits_per_bit * r.offloaded_bits
        + w.miss_per_task * r.deadline_misses)
    lost = {x.uav for x in cell.world.uav_loss}
    replans = control.get("replans", [])
    seps = [x["separation_min_m"] for x in replans if x["accepted"] and x["separation_min_m"] is not None]
    speeds_ok = doc.setpoints is None or doc.setpoints.speed_check.ok
    tol = cell.scenario.flight.speed_tolerance_m_s
    lo, hi = cell.scenario.uav.speed_min_m_s - tol, cell.scenario.uav.speed_max_m_s + tol
    for x in replans:
        if x["accepted"] and not (lo - 1e-9 <= x["speed_min_m_s"] and x["speed_max_m_s"] <= hi + 1e-9):
            speeds_ok = False
    nan = math.nan
    return {"world": cell.world_name, "policy": cell.policy, "seed": cell.seed,
            "realised_objective": rho,
            "delay_s": float(r.delay_s) if r is not None else nan,
            "deadline_misses": int(r.deadline_misses) if r is not None else 0,
            "uav_energy_j": float(r.uav_energy_j) if r is not None else nan,
            "offloaded_bits": float(r.offloaded_bits) if r is not None else nan,
            "tasks": int(jobs.total) if jobs is not None else 0, "tasks_lost": int(jobs.lost) if jobs is not None else 0,
            "landed": all(u.landed for u in doc.uavs if u.id not in lost),
            "speed_ok": bool(speeds_ok), "separation_min_m": float(min(seps)) if seps else nan,
            "replans": sum(1 for x in replans if x["accepted"]),
            "replans_rejected": sum(1 for x in replans if not x["accepted"]),
            "replan_wall_p95_s": _f(control.get("replan_wall_p95_s")),
            "slot_step_wall_p95_s": _f((control.get("slot_step") or {}).get("wall_p95_s")), "wall_s": wall_s}


def _f(x) -> float:
    return math.nan if x is None else float(x)


def _parse(column: str, text: str) -> Any:
    if column in _TEXT:
        return text
    if column in ("seed", "deadline_misses", "tasks", "tasks_lost", "replans", "replans_rejected"):
        return int(text)
    if column in ("landed", "speed_ok"):
        return text == "True"
    return float(text)


def _sorted(rows) -> list[dict[str, Any]]:
    order = {p: i for i, p in enumerate(POLICIES)}
    return sorted(rows, key=lambda r: (r["world"], order.get(r["policy"], 9), r["seed"]))


def trial(scenario: Scenario | str | Path | None = None, worlds: Sequence[str | Path | World] = (),
          policies: Sequence[str] | str = POLICIES, seeds: Sequence[int] | str = "0-4",
          out: str | Path = "trial", *, speedup: str = "max", workers: int | None = 1, cluster: Any = None,
          fresh: bool = False, replan_every: int = 10, replan_budget_s: float = 2.0,
          progress: Callable[[int, int], None] | None = None) -> TrialResult:
    """Fly every (world, policy, seed) in virtual time; write and return ``out/trial.csv``'s rows."""
    if speedup != "max":
        raise InputError("speedup", str(speedup), "a trial flies in virtual time only: pass max")
    s = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if isinstance(policies, str):
        policies = tuple(p.strip() for p in policies.split(",") if p.strip())
    for p in policies:
        if p not in POLICIES:
            raise InputError("policies", p, f"unknown policy (known: {', '.join(POLICIES)})")
    seeds = parse_seed_range(seeds) if isinstance(seeds, str) else tuple(seeds)
    if not worlds:
        raise InputError("world", "", "give at least one --world")
    loaded = [(w if isinstance(w, World) else load_world(w)) for w in worlds]
    names = [Path(w.source).stem for w in loaded]
    if len(set(names)) != len(names):
        raise InputError("world", ", ".join(names), "two worlds have the same file name; rename one")
    for w in loaded:  # every plan is made on s: a world that does not fit it is refused before any flight
        w.check_scenario(s)
    cells = [TrialCell(s, w, name, p, seed, replan_every, replan_budget_s)
             for w, name in zip(loaded, names) for p in policies for seed in seeds]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "trial.csv"
    existing = [] if fresh or not csv_path.exists() else read_rows(csv_path, COLUMNS, _parse)
    known = {(r["world"], r["policy"], r["seed"]): r for r in existing}
    todo = [c for c in cells if c.key not in known]
    errors: list[dict[str, Any]] = []
    done = len(cells) - len(todo)
    for row in fan_out(run_trial_cell, todo, workers=workers, cluster=cluster):
        if row.get("status") == "error":
            errors.append(row)
        else:
            known[(row["world"], row["policy"], row["seed"])] = row
            write_rows(csv_path, _sorted(known.values()), COLUMNS, sort=False)  # each row kept at once: resumable
        done += 1
        if progress is not None:
            progress(done, len(cells))
    write_rows(csv_path, _sorted(known.values()), COLUMNS, sort=False)
    wanted = {c.key for c in cells}
    rows = _sorted(r for k, r in known.items() if k in wanted)
    return TrialResult(rows, csv_path, len(todo) - len(errors), len(cells) - len(todo), errors)


def summary(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (world, policy): mean realised ρ and the counts a reader checks against the targets."""
    out = []
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["world"], r["policy"]), []).append(r)
    for (world, policy), rs in groups.items():
        out.append({"world": world, "policy": policy, "seeds": len(rs),
                    "rho_mean": float(np.mean([r["realised_objective"] for r in rs])),
                    "misses": sum(r["deadline_misses"] for r in rs), "lost": sum(r["tasks_lost"] for r in rs),
                    "replans": sum(r["replans"] for r in rs),
                    "rejected": sum(r["replans_rejected"] for r in rs), "landed": all(r["landed"] for r in rs),
                    "speed_ok": all(r["speed_ok"] for r in rs)})
    return out
