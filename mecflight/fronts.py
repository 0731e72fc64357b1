"""`mecflight pareto`: explore the trade-off front of one method on one instance, as flyable plans.

The job behind the command (:func:`pareto`). Each *point* is one set of weights
(and, for ε points, one bound), planned with the method on the scenario's
instance ``seed`` and written as a plan file; the non-dominated plans form the
front.

**Method.** The weights are those of ρ (docs/design.md §4.7 E20), on the normalised
terms, so they are comparable across objectives:

1. the *default point*: the scenario's own weights (the paper's 1, 1, 1, and its
   ``weight_miss``), marked in the table and the figure;
2. *anchors*, one per chosen objective: nearly all the weight on it
   (:func:`planner.front.anchor_weights`, each other weight at the 2 % floor).
   Their plans span the range each objective takes on the front;
3. *weight scans*: a deterministic low-discrepancy set on the simplex of the
   chosen objectives (:func:`planner.front.scan_weights`: unscrambled Sobol points
   mapped to the simplex, each weight at least 2 % of the sum), **normalised by
   those ranges** (:func:`planner.front.range_scales`): ρ's normalisers make
   its terms about 1 but not their spreads. On the default scenario the UAV
   energy moves by 2.6 % of E_ref between the anchors and the delay by 12.8 ×
   T_ref, so an unscaled scan spends almost all its points at one energy.
   Scaled, equal weights trade equal shares of each objective's range, and a
   weighted sum reaches the supported (convex) part of the front evenly. With fewer points than anchors need, the scans
   run unscaled;
4. *ε-constraints on misses* (when ``misses`` is an objective, a quarter of the
   points): after the scans, bounds ε spread from the misses of the misses
   anchor (the fewest found, without anchors) up to the default plan's (to the
   most found, if the default has fewer); for each,
   bisection on ``weight_miss`` (the multiplier of the bound,
   the other weights at their defaults) finds the least penalty whose plan
   meets misses ≤ ε. A weighted sum with fixed miss weights jumps over miss
   levels (the count is an integer and the planner's response is a step
   function of the weight); aiming at each level fills the front in between.
   This is the Lagrangian form of the ε-constraint: it finds a plan at each
   reachable bound, which is what a mission planner asks ("at most ε misses:
   what is the best delay and energy?"), though no planner heuristic can
   guarantee the points of a non-convex front that no weight supports.

Every plan is put through the setpoint generator ``mecflight fly`` runs first
(:func:`mecflight.setpoints.generate_setpoints`); one that cannot be flown is
kept in points.csv with status ``unflyable`` and left out of the front, so
every row of pareto.csv is a plan that flies.

Points are independent: they run serially, on a process pool, or on a Dask
cluster (:mod:`mecflight.executor`, one pool or client for every batch). Every finished
point is appended to ``DIR/points.csv`` at once; a re-run skips the points it
holds (``fresh=True`` starts over; a different scenario, method, seed or
objective set is refused). The front is recomputed from all points:
``DIR/pareto.csv`` (the non-dominated ones only), ``DIR/pareto.json`` (counts,
hypervolume with its reference point), ``DIR/pareto.png``/``.svg``.

Hypervolume: on axes normalised to [0, 1] by the least and greatest value of
each objective over this run's points (bits negated: more is better), with the
reference point 1.1 on every axis (:func:`planner.front.hypervolume`, exact).
:func:`compare_fronts` computes it for several fronts on one common set of axes.
"""

from __future__ import annotations

import json
import math
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from planner.errors import InputError
from planner.front import OBJECTIVES, anchor_weights, dominated_mask, hypervolume, normalise_front, \
    objective_matrix, parse_objectives, range_scales, scan_weights
from planner.instance import generate_instance
from planner.methods import METHODS
from planner.model import objective_normalisers
from planner.scenario import Scenario, load_scenario

from mecflight.outputs import check_output_dir
from mecflight.planning import check_seed
from mecflight import atomic
from mecflight.executor import CONNECT_TIMEOUT_S, Executor
from mecflight.setpoints import InfeasibleSegment, generate_setpoints
from mecflight.sweeps import read_rows, write_rows

__all__ = ["ParetoResult", "Point", "PointJob", "compare_fronts", "epsilon_bounds", "first_points", "pareto",
           "plot_front", "read_points", "run_point", "scan_points", "scan_scales"]

SCHEMA = "mecflight.pareto/1"
REFERENCE = 1.1  # hypervolume reference point, per normalised axis
EPS_BISECTIONS = 6  # bisection steps on weight_miss per ε point
EPS_WEIGHT_MAX = 64.0  # the largest weight_miss an ε point tries
COLUMNS = ("point", "kind", "w_delay", "w_energy", "w_bits", "w_miss", "miss_bound", "status",
           "delay_s", "uav_energy_j", "offloaded_bits", "deadline_misses", "objective", "plan")
Row = dict[str, Any]
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class Point:
    """One point to plan: weights (delay, energy, bits, misses); ``bound`` the ε on misses (ε points)."""

    index: int
    kind: str  # "default", "anchor", "scan" or "epsilon"
    weights: tuple[float, float, float, float]
    bound: float | None = None


@dataclass(frozen=True)
class PointJob:
    scenario: Scenario
    method: str
    seed: int
    point: Point
    plan_path: str


@dataclass(frozen=True)
class ParetoResult:
    front: list[Row]  # the non-dominated rows, as in pareto.csv
    points: list[Row]  # every finished point, as in points.csv
    dominated: int  # planned points filtered out (dominated or repeating a front point)
    failed: int  # points whose method gave no plan, or a plan that does not fly (points.csv: "unflyable")
    hypervolume: float
    csv_path: Path
    summary_path: Path
    figures: tuple[Path, ...]
    computed: int
    resumed: int
    errors: list[Row] = field(default_factory=list)  # points that raised (not written; a re-run retries)
    default: Row | None = None


# ---------------------------------------------------------------- one point

def _with_weights(scenario: Scenario, weights: Sequence[float]) -> Scenario:
    w_d, w_e, w_b, w_x = (float(x) for x in weights)
    return scenario.replace(objective={"weight_delay": w_d, "weight_energy": w_e, "weight_bits": w_b,
                                       "weight_miss": w_x})


def _plan_once(job: PointJob, weights: Sequence[float]):
    from mecflight.planning import PlanFailed, plan

    try:
        return plan(_with_weights(job.scenario, weights), job.method, job.seed)
    except PlanFailed:
        return None


def run_point(job: PointJob) -> Row:
    """Plan one point and write its plan file; an exception becomes an ``error`` row."""
    p = job.point
    row: Row = {"point": p.index, "kind": p.kind, "miss_bound": math.nan if p.bound is None else float(p.bound)}
    try:
        weights = list(p.weights)
        plan = _plan_once(job, weights)
        if p.bound is not None:
            plan, weights = _epsilon(job, plan, weights, p.bound)
        row.update(zip(("w_delay", "w_energy", "w_bits", "w_miss"), (float(x) for x in weights)))
        if plan is None:
            row.update(status="no_plan", plan="", objective=math.nan,
                       **{OBJECTIVES[o][0]: math.nan for o in OBJECTIVES})
            return row
        Path(job.plan_path).parent.mkdir(parents=True, exist_ok=True)
        plan.save(job.plan_path)
        m = plan.metrics
        status = plan.status.value
        try:
            generate_setpoints(plan)  # what `mecflight fly` runs first: a front plan must fly
        except InfeasibleSegment:
            status = "unflyable"
        row.update(status=status, delay_s=m.delay_s, uav_energy_j=m.uav_energy_j,
                   offloaded_bits=m.offloaded_bits, deadline_misses=m.deadline_misses, objective=m.objective,
                   plan=job.plan_path)
        return row
    except Exception as exc:  # noqa: BLE001 — one broken point must not lose the front
        row.update(status="error", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
        return row


def _epsilon(job: PointJob, plan, weights: list[float], bound: float):
    """Bisection on weight_miss for the least penalty whose plan has at most ``bound`` misses.

    Returns (plan, weights) of the best plan found that meets the bound — the one with the least
    weight_miss — or of the heaviest try if none does.
    """
    def meets(candidate) -> bool:
        return candidate is not None and candidate.metrics.deadline_misses <= bound

    lo, best, best_w = weights[3], (plan if meets(plan) else None), weights[3]
    if best is not None:
        return best, weights
    hi, last = max(2.0 * lo, 1.0), plan
    while True:  # grow the penalty until the bound is met or the cap is reached
        last = _plan_once(job, [*weights[:3], hi])
        if meets(last) or hi >= EPS_WEIGHT_MAX:
            break
        lo, hi = hi, min(2.0 * hi, EPS_WEIGHT_MAX)
    if not meets(last):
        return last, [*weights[:3], hi]
    best, best_w = last, hi
    for _ in range(EPS_BISECTIONS):
        mid = 0.5 * (lo + hi)
        candidate = _plan_once(job, [*weights[:3], mid])
        if meets(candidate):
            best, best_w, hi = candidate, mid, mid
        else:
            lo = mid
    return best, [*weights[:3], best_w]


# ---------------------------------------------------------------- points

def _default_weights(scenario: Scenario) -> tuple[float, float, float, float]:
    o = scenario.objective
    return (o.weight_delay, o.weight_energy, o.weight_bits, o.weight_miss)


def first_points(scenario: Scenario, objectives: Sequence[str], count: int) -> list[Point]:
    """The default point and the anchors: the points the scans take their scales from."""
    anchors = anchor_weights(objectives) if _anchor_count(objectives, count) else np.zeros((0, 4))
    return [Point(0, "default", _default_weights(scenario))] + [
        Point(i + 1, "anchor", tuple(float(x) for x in w)) for i, w in enumerate(anchors)]  # type: ignore[misc]


def scan_points(objectives: Sequence[str], count: int, start: int, scales: Sequence[float]) -> list[Point]:
    """The weight scans, each chosen objective's weight times its range scale (module docstring)."""
    n_scan = count - 1 - epsilon_count(objectives, count) - _anchor_count(objectives, count)
    weights = scan_weights(objectives, n_scan)
    for name, scale in zip(objectives, scales):
        weights[:, list(OBJECTIVES).index(name)] *= scale
    return [Point(start + i, "scan", tuple(float(x) for x in w)) for i, w in enumerate(weights)]  # type: ignore[misc]


def scan_scales(scenario: Scenario, seed: int, objectives: Sequence[str], rows: Sequence[Row]) -> np.ndarray:
    """(k,) range scales of the chosen objectives from the planned default and anchor rows (all 1
    without anchors): :func:`planner.front.range_scales` against ρ's normalisers on this instance."""
    planned = [r for r in rows if r["plan"]]
    if not any(r["kind"] == "anchor" for r in planned):
        return np.ones(len(objectives))
    refs = dict(zip(OBJECTIVES, objective_normalisers(scenario, generate_instance(scenario, seed))))
    return range_scales(objective_matrix(planned, objectives), np.array([refs[o] for o in objectives]))


def _anchor_count(objectives: Sequence[str], count: int) -> int:
    """One anchor per objective, if a scan point is left after them."""
    k = len(objectives)
    return k if count - 1 - epsilon_count(objectives, count) - k >= 1 else 0


def epsilon_count(objectives: Sequence[str], count: int) -> int:
    return count // 4 if "misses" in objectives and count >= 4 else 0


def epsilon_bounds(lo: float, hi: float, count: int) -> list[float]:
    """``count`` integer bounds spread from ``lo`` up to (not including) ``hi``; repeats dropped."""
    if count <= 0 or not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    return sorted({math.floor(x) for x in np.linspace(lo, hi, count + 1)[:-1]})


def _epsilon_range(done: dict[int, Row], points: Sequence[Point]) -> tuple[float, float]:
    """Where the ε bounds go: from the misses of the misses anchor (what the miss penalty reaches; the
    fewest seen without anchors) up to the default plan's (a bound at or above them gives back the
    default plan), or up to the most seen if the default has the fewest."""
    seen = {p.index: done[p.index]["deadline_misses"] for p in points
            if p.index in done and math.isfinite(done[p.index]["deadline_misses"])}
    if not seen:
        return math.nan, math.nan
    anchors = [p for p in points if p.kind == "anchor" and p.index in seen]
    lo = seen[max(anchors, key=lambda p: p.weights[3]).index] if anchors else min(seen.values())
    default = next((seen[p.index] for p in points if p.kind == "default" and p.index in seen), math.nan)
    hi = default if default > lo else max(seen.values())
    return lo, hi


def _epsilon_points(scenario: Scenario, start: int, bounds: Sequence[float]) -> list[Point]:
    return [Point(start + i, "epsilon", _default_weights(scenario), float(b)) for i, b in enumerate(bounds)]


# ---------------------------------------------------------------- CSV

def _parse(column: str, text: str) -> Any:
    if column in ("kind", "status", "plan"):
        return text
    if column == "point":
        return int(text)
    return float(text)


def read_points(path: Path) -> list[Row]:
    """Rows of a points.csv or pareto.csv; a missing file, a different header or a bad line raises InputError."""
    return read_rows(path, COLUMNS, _parse)


def _write(path: Path, rows: Sequence[Row]) -> None:
    write_rows(path, rows, COLUMNS, sort=False)  # the caller's order: by point index


# ---------------------------------------------------------------- running

def _jobs(points: Sequence[Point], scenario: Scenario, method: str, seed: int, out: Path) -> list[PointJob]:
    return [PointJob(scenario, method, seed, p, str(out / "plans" / f"p{p.index:03d}.json")) for p in points]


def _same_point(row: Row, point: Point) -> bool:
    if row["point"] != point.index or row["kind"] != point.kind:
        return False
    if point.kind == "epsilon":  # its weight_miss is the bisection's answer; the bound names it
        return row["miss_bound"] == point.bound
    return all(math.isclose(row[c], w, rel_tol=1e-12, abs_tol=1e-15)
               for c, w in zip(("w_delay", "w_energy", "w_bits", "w_miss"), point.weights))


def pareto(scenario: Scenario | str | Path | None = None, points: int = 16, out: str | Path = "pareto", *,
           objectives: str | Sequence[str] | None = None, method: str = "jtoratc", seed: int = 0,
           workers: int | None = None, cluster: Any = None, fresh: bool = False, progress: Progress | None = None,
           connect_timeout_s: float = CONNECT_TIMEOUT_S, figure: bool = True) -> ParetoResult:
    """Explore the front (module docstring); writes DIR/points.csv, pareto.csv, pareto.json, pareto.png/.svg."""
    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    chosen = parse_objectives(objectives)
    if method not in METHODS:
        raise InputError("method", method, f"unknown method (known: {', '.join(METHODS)})")
    if points < 2:
        raise InputError("points", str(points), "must be at least 2")
    seed = check_seed(seed)
    out = check_output_dir(out, "out_dir")  # before any point is planned
    out.mkdir(parents=True, exist_ok=True)
    points_path, meta_path = out / "points.csv", out / "pareto.meta.json"
    meta = {"schema": SCHEMA, "scenario": base.to_dict(), "method": method, "seed": seed,
            "objectives": list(chosen)}
    if not fresh and points_path.exists() and meta_path.exists():
        try:
            stored = json.loads(meta_path.read_text(encoding="utf-8"))
        except ValueError:
            raise InputError(str(meta_path), "", "unreadable; pass --fresh to start over") from None
        for key in ("scenario", "method", "seed", "objectives"):
            if stored.get(key) != meta[key]:
                raise InputError(str(points_path), key, "was computed for a different " + key +
                                 "; pass --fresh to recompute or use another --out")
    existing = [] if fresh or not points_path.exists() else read_points(points_path)
    atomic.write_text(meta_path, json.dumps(meta, indent=1, sort_keys=True) + "\n")
    done: dict[int, Row] = {r["point"]: r for r in existing}
    n_eps = epsilon_count(chosen, points)
    state = {"computed": 0, "resumed": 0, "finished": 0}
    errors: list[Row] = []

    def run(batch: list[Point]) -> None:
        todo = [p for p in batch if not (p.index in done and _same_point(done[p.index], p))]
        state["resumed"] += len(batch) - len(todo)
        state["finished"] += len(batch) - len(todo)
        if progress is not None:
            progress(state["finished"], points)
        for row in runner.map(run_point, _jobs(todo, base, method, seed, out)):
            state["finished"] += 1
            if row["status"] == "error":
                errors.append(row)
            else:
                done[row["point"]] = row
                state["computed"] += 1
                _write(points_path, sorted(done.values(), key=lambda r: r["point"]))
            if progress is not None:
                progress(state["finished"], points)

    first = first_points(base, chosen, points)
    eps: list[Point] = []
    with Executor(workers, cluster, connect_timeout_s) as runner:  # one pool for the scans and the ε points
        run(first)  # the default and the anchors, then the scans scaled by the anchors' ranges
        scales = scan_scales(base, seed, chosen, [done[p.index] for p in first if p.index in done])
        scans = scan_points(chosen, points, len(first), scales)
        run(scans)
        if n_eps:
            eps = _epsilon_points(base, len(first) + len(scans),
                                  epsilon_bounds(*_epsilon_range(done, first + scans), n_eps))
            run(eps)
    if progress is not None:
        progress(points, points)  # ε bounds that coincide are planned once
    wanted = [p for p in first + scans + eps if p.index in done and _same_point(done[p.index], p)]
    rows = [done[p.index] for p in wanted]
    _write(points_path, rows)
    return _summarise(rows, chosen, out, method, base, state, errors, figure, scales)


def _summarise(rows: list[Row], chosen: Sequence[str], out: Path, method: str, base: Scenario,
               state: dict, errors: list[Row], figure: bool, scales: np.ndarray) -> ParetoResult:
    planned = [r for r in rows if r["plan"] and r["status"] != "unflyable"]
    values = objective_matrix(planned, chosen)
    mask = dominated_mask(values) if planned else np.zeros(0, bool)
    front = sorted((r for r, d in zip(planned, mask) if not d), key=lambda r: tuple(objective_matrix([r], chosen)[0]))
    csv_path = out / "pareto.csv"
    _write(csv_path, front)
    lo, hi = (values.min(axis=0), values.max(axis=0)) if planned else (np.zeros(len(chosen)), np.ones(len(chosen)))
    front_values = objective_matrix(front, chosen)
    hv = hypervolume(normalise_front(front_values, lo, hi), [REFERENCE] * len(chosen)) if front else 0.0
    default = next((r for r in planned if r["kind"] == "default"), None)
    dominated_by: list[int] = []
    if default is not None:
        d = objective_matrix([default], chosen)[0]
        dominated_by = [r["point"] for r, v in zip(planned, values) if (v <= d).all() and (v < d).any()]
    summary = {
        "schema": SCHEMA, "method": method, "objectives": list(chosen), "points": len(rows),
        "planned": len(planned), "front": len(front), "dominated_filtered": int(mask.sum()),
        "failed": sum(1 for r in rows if not r["plan"]),
        "unflyable": sum(1 for r in rows if r["status"] == "unflyable"), "errors": len(errors),
        "hypervolume": hv, "reference": [REFERENCE] * len(chosen),
        "scan_scales": dict(zip(chosen, (float(x) for x in scales))),
        "normalisation": {"lo": lo.tolist(), "hi": hi.tolist(),
                          "axes": [("−" if OBJECTIVES[o][1] < 0 else "") + OBJECTIVES[o][0] for o in chosen]},
        "default_point": None if default is None else {
            "point": default["point"], "on_front": any(r["point"] == default["point"] for r in front),
            "dominated_by": dominated_by},
    }
    summary_path = out / "pareto.json"
    atomic.write_text(summary_path, json.dumps(summary, indent=1) + "\n")
    figures: tuple[Path, ...] = ()
    if figure and planned:
        figures = (out / "pareto.png", out / "pareto.svg")
        plot_front(planned, front, chosen, figures, title=f"{method}: {len(front)} non-dominated of {len(planned)} plans")
    return ParetoResult(front, rows, int(mask.sum()), len(rows) - len(planned), hv, csv_path, summary_path,
                        figures, state["computed"], state["resumed"], errors, default)


def compare_fronts(fronts: dict[str, Sequence[Row]], objectives: Sequence[str]) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    """Hypervolume of each named front on common axes: lo/hi over the union of all fronts, reference 1.1.

    Returns ({name: hypervolume}, lo (d,), hi (d,)).
    """
    chosen = parse_objectives(list(objectives))
    mats = {name: objective_matrix([r for r in rows if r["plan"] and r.get("status") != "unflyable"], chosen)
            for name, rows in fronts.items()}
    union = np.vstack([m for m in mats.values() if len(m)]) if any(len(m) for m in mats.values()) else np.zeros((0, len(chosen)))
    if len(union) == 0:
        return {name: 0.0 for name in fronts}, np.zeros(len(chosen)), np.ones(len(chosen))
    lo, hi = union.min(axis=0), union.max(axis=0)
    return ({name: hypervolume(normalise_front(m, lo, hi), [REFERENCE] * len(chosen)) if len(m) else 0.0
             for name, m in mats.items()}, lo, hi)


# ---------------------------------------------------------------- figure

_AXIS = {"delay": ("total delay (s)", 1.0), "energy": ("UAV energy (kJ)", 1e-3),
         "bits": ("offloaded data (Gbit)", 1e-9), "misses": ("deadline misses", 1.0)}


def plot_front(planned: Sequence[Row], front: Sequence[Row], objectives: Sequence[str], paths: Sequence[Path],
               title: str = ""):
    """Pairwise projections: every plan in grey, the front in colour, the default-weight plan starred."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    pairs = [(a, b) for i, a in enumerate(objectives) for b in objectives[i + 1:]]
    cols = min(3, len(pairs))
    nrows = math.ceil(len(pairs) / cols)
    fig = Figure(figsize=(4.6 * cols, 4.0 * nrows + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(nrows, cols)).ravel()

    def col(rows, name):
        metric, _ = OBJECTIVES[name]
        return [r[metric] * _AXIS[name][1] for r in rows]

    default = [r for r in planned if r["kind"] == "default"]
    on_front = {r["point"] for r in front}
    for ax, (a, b) in zip(axes, pairs):
        ax.scatter(col(planned, a), col(planned, b), s=18, color="#bbbbbb", label="dominated / all plans", zorder=2)
        ordered = sorted(front, key=lambda r: r[OBJECTIVES[a][0]])
        ax.scatter(col(ordered, a), col(ordered, b), s=34, color="#d62728", label="non-dominated", zorder=3)
        if default:
            face = "#ffd92f" if default[0]["point"] in on_front else "none"
            ax.scatter(col(default, a), col(default, b), s=220, marker="*", facecolor=face, edgecolor="black",
                       linewidth=1.2, label="default weights", zorder=4)
        ax.set_xlabel(_AXIS[a][0] + ("  → more is better" if OBJECTIVES[a][1] < 0 else ""))
        ax.set_ylabel(_AXIS[b][0] + ("  → more is better" if OBJECTIVES[b][1] < 0 else ""))
        ax.grid(True, alpha=0.3)
    for ax in axes[len(pairs):]:
        ax.set_visible(False)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, frameon=False)
    if title:
        fig.suptitle(title, fontsize=12)
    for path in paths:
        fig.savefig(path, dpi=110)
    return fig
