"""The paper's evaluation (§V-B) as data: sweeps, cells, and their aggregation.

Numerics only — no files, no processes, no Dask (those are in
``mecflight.sweeps``). A *cell* is one (method, seed, swept value) on one
scenario; :func:`run_cell` is a pure function of it (deterministic: the
instance is drawn from the seed, ROJRATC's randomness is derived from it, the
solvers are deterministic), so cells can run in any order, on any machine, and
give the same row. Only ``runtime_s`` is a measurement and differs between runs.

Sweeps (``value`` is in the unit below; the default grids cover the ranges the
paper discusses — its figures give no numbers, its text mentions UAV CPU
below 400 and 600 MHz and task sizes below 1.5 MB and above 3 MB):

==========  =====================================  ==================================
name        swept key                              default values
==========  =====================================  ==================================
uavs        ``uav.count`` (start points: default)  2, 4, 6
cpu         ``uav.cpu_max_hz``, value in MHz       200, 400, 600, 800, 1000, 1200
intensity   ``users.cycles_per_bit``               100, 200, 300, 400, 500
task-size   mean task size in MB (1 MB = 8e6 bit)  0.5, 1, 1.5, 2, 3, 4
            — ``users.task_bits_min/max`` keep the scenario's spread (default ±50 %)
users       ``users.count``                        4, 8, 12, 16, 20
==========  =====================================  ==================================
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from planner.errors import InputError
from planner.instance import generate_instance
from planner.methods import METHODS, run_method
from planner.scenario import Scenario

__all__ = [
    "COLUMNS",
    "METRICS",
    "SWEEPS",
    "SWEEP_COLUMNS",
    "Cell",
    "Summary",
    "Sweep",
    "compare_cells",
    "get_sweep",
    "mean_interval",
    "paired_difference",
    "parse_methods",
    "parse_seeds",
    "parse_values",
    "row_key",
    "run_cell",
    "sort_rows",
    "summarise",
    "sweep_cells",
]

METRICS = ("objective", "delay_s", "uav_energy_j", "offloaded_bits", "deadline_misses", "runtime_s")
COLUMNS = ("method", "seed") + METRICS
SWEEP_COLUMNS = COLUMNS + ("value",)
BITS_PER_MB = 8e6

Row = dict[str, Any]


@dataclass(frozen=True)
class Sweep:
    """One experiment: which key it varies, in what unit, over which default values."""

    name: str
    label: str  # axis label, with the unit
    defaults: tuple[float, ...]
    integer: bool
    apply: Callable[[Scenario, float], Scenario]
    paper: str  # the paper's figure it reproduces


def _users(scenario: Scenario, value: float) -> Scenario:
    if scenario.users.pos_m and len(scenario.users.pos_m) != int(value):
        raise InputError("sweep users", "users.pos_m", "fixed user positions cannot be swept; remove users.pos_m")
    return scenario.replace(users={"count": int(value)})


def _uavs(scenario: Scenario, value: float) -> Scenario:
    if int(value) == scenario.uav.count:
        return scenario  # keep the scenario's own start points; other counts take the default spread
    return scenario.replace(uav={"count": int(value)})


def _task_size(scenario: Scenario, value: float) -> Scenario:
    users = scenario.users
    mean = 0.5 * (users.task_bits_min + users.task_bits_max)
    scale = value * BITS_PER_MB / mean
    return scenario.replace(users={"task_bits_min": users.task_bits_min * scale, "task_bits_max": users.task_bits_max * scale})


SWEEPS: dict[str, Sweep] = {
    "uavs": Sweep("uavs", "number of UAVs M", (2, 4, 6), True, _uavs,
                  "Fig. 2 (system performance vs number of UAVs)"),
    "cpu": Sweep("cpu", "UAV CPU f_max (MHz)", (200, 400, 600, 800, 1000, 1200), False,
                 lambda s, v: s.replace(uav={"cpu_max_hz": v * 1e6}), "Fig. 3 (UAV computation capacity)"),
    "intensity": Sweep("intensity", "computation intensity C (cycles/bit)", (100, 200, 300, 400, 500), False,
                       lambda s, v: s.replace(users={"cycles_per_bit": v}), "Fig. 4 (task computation intensity)"),
    "task-size": Sweep("task-size", "mean task size D (MB)", (0.5, 1, 1.5, 2, 3, 4), False, _task_size,
                       "Fig. 5 (task size)"),
    "users": Sweep("users", "number of users U", (4, 8, 12, 16, 20), True, _users, "Fig. 6 (number of users)"),
}


def get_sweep(name: str) -> Sweep:
    try:
        return SWEEPS[name]
    except KeyError:
        raise InputError("sweep", name, f"unknown sweep (known: {', '.join(SWEEPS)})") from None


def parse_values(sweep: Sweep, text: str | None) -> tuple[float, ...]:
    """``"2,4,6"`` → (2.0, 4.0, 6.0); None gives the sweep's defaults. Bad text raises InputError."""
    if text is None:
        return tuple(float(v) for v in sweep.defaults)
    parts = [p.strip() for p in text.split(",")]
    if not parts or any(not p for p in parts):
        raise InputError("values", text, "expected comma-separated numbers, e.g. 2,4,6")
    values = []
    for part in parts:
        try:
            value = float(part)
        except ValueError:
            raise InputError("values", text, f"{part!r} is not a number") from None
        if not math.isfinite(value) or value <= 0:
            raise InputError("values", part, "must be a positive number")
        if sweep.integer and not value.is_integer():
            raise InputError("values", part, f"must be a whole number for sweep {sweep.name}")
        values.append(value)
    if len(set(values)) != len(values):
        raise InputError("values", text, "values repeat")
    return tuple(values)


def parse_seeds(count: int) -> tuple[int, ...]:
    if count < 1:
        raise InputError("seeds", str(count), "must be at least 1")
    return tuple(range(count))


def parse_methods(text: str | None) -> tuple[str, ...]:
    if text is None:
        return tuple(METHODS)
    names = tuple(p.strip() for p in text.split(","))
    for name in names:
        if name not in METHODS:
            raise InputError("methods", name, f"unknown method (known: {', '.join(METHODS)})")
    return names


@dataclass(frozen=True, eq=False)
class Cell:
    """One run: ``method`` on the instance ``seed`` of ``scenario`` (already set to ``value``)."""

    method: str
    seed: int
    value: float | None
    scenario: Scenario

    @property
    def key(self) -> tuple:
        return row_key({"method": self.method, "seed": self.seed, "value": self.value})


def row_key(row: Row) -> tuple:
    value = row.get("value")
    return (row["method"], int(row["seed"]), None if value is None else float(value))


def compare_cells(scenario: Scenario, seeds: Iterable[int], methods: Sequence[str] = tuple(METHODS)) -> list[Cell]:
    return [Cell(m, s, None, scenario) for s in seeds for m in methods]


def sweep_cells(scenario: Scenario, sweep: Sweep, values: Iterable[float], seeds: Iterable[int],
                methods: Sequence[str] = tuple(METHODS)) -> list[Cell]:
    """Cells of a sweep; each value's scenario is validated here, so bad values fail before any run."""
    cells = []
    seeds = tuple(seeds)
    for value in values:
        try:
            varied = sweep.apply(scenario, value)
        except InputError as exc:
            raise InputError("values", f"{value:g}", f"gives an invalid scenario: {exc.key}: {exc.problem}") from None
        cells += [Cell(m, s, float(value), varied) for s in seeds for m in methods]
    return cells


def run_cell(cell: Cell) -> Row:
    """Plan one cell. A method without a plan gives NaN metrics (and ``status`` says why)."""
    instance = generate_instance(cell.scenario, cell.seed)
    start = time.perf_counter()
    result = run_method(cell.method, cell.scenario, instance)
    runtime = time.perf_counter() - start
    row: Row = {"method": cell.method, "seed": int(cell.seed)}
    if result.status.has_plan and result.metrics is not None:
        m = result.metrics
        row.update(objective=m.objective, delay_s=m.delay_s, uav_energy_j=m.uav_energy_j,
                   offloaded_bits=m.offloaded_bits, deadline_misses=int(m.deadline_misses))
    else:
        row.update(objective=math.nan, delay_s=math.nan, uav_energy_j=math.nan, offloaded_bits=math.nan,
                   deadline_misses=math.nan)
    row["runtime_s"] = runtime
    if cell.value is not None:
        row["value"] = float(cell.value)
    row["status"] = result.status.value if result.status.has_plan else f"{result.status.value}: {result.reason}"
    return row


def sort_rows(rows: Iterable[Row]) -> list[Row]:
    """By value, then method in registry order, then seed — the order of every CSV."""
    order = {name: i for i, name in enumerate(METHODS)}

    def key(row: Row):
        value = row.get("value")
        return (-math.inf if value is None else float(value), order.get(row["method"], len(order)), row["method"],
                int(row["seed"]))

    return sorted(rows, key=key)


def mean_interval(values: Sequence[float], level: float = 0.95) -> tuple[float, float, int]:
    """(mean, half-width of the Student-t interval, n) over the finite values; half-width 0 for n = 1."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(float(v))], dtype=float)
    n = x.size
    if n == 0:
        return math.nan, math.nan, 0
    mean = float(x.mean())
    if n == 1:
        return mean, 0.0, 1
    from scipy.stats import t

    half = float(t.ppf(0.5 + level / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return mean, half, n


@dataclass(frozen=True)
class Summary:
    """Per (value, method): mean[metric], half[metric] (95 % interval half-width), n (seeds with a plan)."""

    value: float | None
    method: str
    mean: dict[str, float]
    half: dict[str, float]
    n: int
    failed: int


def summarise(rows: Iterable[Row], metrics: Sequence[str] = METRICS) -> list[Summary]:
    groups: dict[tuple, list[Row]] = {}
    for row in sort_rows(rows):
        groups.setdefault((row.get("value"), row["method"]), []).append(row)
    out = []
    for (value, method), group in groups.items():
        stats = {k: mean_interval([float(r[k]) for r in group]) for k in metrics}
        n = stats["objective"][2] if "objective" in stats else len(group)
        out.append(Summary(value, method, {k: s[0] for k, s in stats.items()}, {k: s[1] for k, s in stats.items()},
                           n, len(group) - n))
    return out


def paired_difference(rows: Iterable[Row], reference: str = "jtoratc", metric: str = "objective"
                      ) -> dict[tuple[float | None, str], tuple[float, float, int, int]]:
    """Per (value, method): the mean of ``metric − reference's metric`` over the seeds both solved.

    Returns (mean, 95 % half-width, n, wins) where ``wins`` counts the seeds on which the
    method is strictly lower than the reference — the paired view the seed-to-seed
    spread of the instances hides in the unpaired intervals.
    """
    table: dict[tuple, dict[int, float]] = {}
    for row in rows:
        value = float(row[metric])
        if math.isfinite(value):
            table.setdefault((row.get("value"), row["method"]), {})[int(row["seed"])] = value
    out = {}
    for (value, method), by_seed in table.items():
        ref = table.get((value, reference), {})
        diffs = [by_seed[s] - ref[s] for s in by_seed if s in ref]
        mean, half, n = mean_interval(diffs)
        out[(value, method)] = (mean, half, n, sum(d < 0 for d in diffs))
    return out
