"""Experiments: grids, cells, aggregation, CSV + resume, figures, and the CLI."""

import csv
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from mecflight import sweeps as experiments
from mecflight.cli import main
from planner.errors import InputError
from planner.experiments import (
    COLUMNS,
    SWEEP_COLUMNS,
    SWEEPS,
    Cell,
    get_sweep,
    mean_interval,
    paired_difference,
    parse_values,
    run_cell,
    sort_rows,
    summarise,
    sweep_cells,
)
from planner.scenario import Scenario

TINY = Scenario().replace(time={"horizon_s": 48.0, "n_slots": 16}, users={"count": 4}, uav={"tasks_per_slot_max": 2})
FAST = "jtoratc,nojratc,erjotc,local"


def _metric_rows(path):
    """The CSV without runtime_s, the only column that is a measurement."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [{k: v for k, v in r.items() if k != "runtime_s"} for r in rows]


# ---------------------------------------------------------------- grids

def test_five_sweeps_with_paper_ranges():
    assert set(SWEEPS) == {"uavs", "cpu", "intensity", "task-size", "users"}
    assert SWEEPS["uavs"].defaults == (2, 4, 6)
    assert min(SWEEPS["cpu"].defaults) < 400 and max(SWEEPS["cpu"].defaults) >= 1200
    assert min(SWEEPS["task-size"].defaults) < 1.5 and max(SWEEPS["task-size"].defaults) > 3


@pytest.mark.parametrize("name, value, check", [
    ("uavs", 4, lambda s: s.uav.count == 4 and len(s.uav.start_pos_m) == 4),
    ("cpu", 600, lambda s: s.uav.cpu_max_hz == 600e6),
    ("intensity", 300, lambda s: s.users.cycles_per_bit == 300),
    ("task-size", 2, lambda s: (s.users.task_bits_min, s.users.task_bits_max) == (8e6, 24e6)),
    ("users", 12, lambda s: s.users.count == 12),
])
def test_each_sweep_sets_its_key(name, value, check):
    assert check(get_sweep(name).apply(Scenario(), value))


def test_uav_sweep_keeps_the_scenarios_own_start_points():
    custom = Scenario().replace(uav={"start_pos_m": [[500, 500], [1500, 2500]]})
    assert get_sweep("uavs").apply(custom, 2).uav.start_pos_m == ((500.0, 500.0), (1500.0, 2500.0))
    assert len(get_sweep("uavs").apply(custom, 3).uav.start_pos_m) == 3


def test_default_task_size_is_the_default_scenario():
    varied = get_sweep("task-size").apply(Scenario(), 1.0)
    assert (varied.users.task_bits_min, varied.users.task_bits_max) == (Scenario().users.task_bits_min,
                                                                         Scenario().users.task_bits_max)


@pytest.mark.parametrize("name, text, problem", [
    ("uavs", "2,x", "not a number"),
    ("uavs", "2.5", "whole number"),
    ("cpu", "0,400", "positive"),
    ("cpu", "400,,800", "comma-separated"),
    ("cpu", "400,400", "repeat"),
    ("users", "nan", "positive"),
])
def test_bad_values_raise_input_error(name, text, problem):
    with pytest.raises(InputError, match=problem) as info:
        parse_values(get_sweep(name), text)
    assert info.value.source == "values"  # the parameter; the CLI names its flag (--values)


def test_values_parse_and_unknown_sweep():
    assert parse_values(get_sweep("cpu"), " 300, 900 ") == (300.0, 900.0)
    assert parse_values(get_sweep("uavs"), None) == (2.0, 4.0, 6.0)
    with pytest.raises(InputError, match="unknown sweep"):
        get_sweep("altitude")


def test_a_value_that_breaks_the_scenario_fails_before_running():
    fixed = TINY.replace(users={"count": 2, "pos_m": [[10, 10], [20, 20]]})
    with pytest.raises(InputError, match="fixed user positions"):
        sweep_cells(fixed, get_sweep("users"), (3,), (0,))


# ---------------------------------------------------------------- statistics

def test_mean_interval_is_student_t():
    x = [1.0, 2.0, 4.0, 7.0]
    mean, half, n = mean_interval(x)
    lo, hi = stats.t.interval(0.95, len(x) - 1, loc=np.mean(x), scale=stats.sem(x))
    assert (mean, n) == (3.5, 4) and half == pytest.approx((hi - lo) / 2, rel=1e-12)
    assert mean_interval([2.0]) == (2.0, 0.0, 1)
    assert mean_interval([math.nan, 1.0, 3.0])[2] == 2


def test_summary_groups_by_value_and_method():
    rows = [{"method": m, "seed": s, "value": v, "objective": float(s + v), "delay_s": 1.0, "uav_energy_j": 2.0,
             "offloaded_bits": 3.0, "deadline_misses": 0, "runtime_s": 0.1}
            for v in (1.0, 2.0) for m in ("local", "jtoratc") for s in (0, 1, 2)]
    summary = summarise(rows)
    assert [(s.value, s.method) for s in summary] == [(1.0, "jtoratc"), (1.0, "local"), (2.0, "jtoratc"), (2.0, "local")]
    assert summary[0].mean["objective"] == 2.0 and summary[0].n == 3
    assert [r["method"] for r in sort_rows(rows)][:6] == ["jtoratc"] * 3 + ["local"] * 3


def test_paired_difference_pairs_by_seed():
    rows = [{"method": "jtoratc", "seed": s, "objective": o} for s, o in enumerate([1.0, 5.0, 9.0])]
    rows += [{"method": "erjotc", "seed": s, "objective": o} for s, o in enumerate([1.5, 4.0, 10.0])]
    rows += [{"method": "erjotc", "seed": 7, "objective": 0.0}]  # no partner: ignored
    mean, half, n, wins = paired_difference(rows)[(None, "erjotc")]
    assert (n, wins) == (3, 1) and mean == pytest.approx(0.5 / 3)
    assert half == pytest.approx(mean_interval([0.5, -1.0, 1.0])[1])


def test_cells_are_deterministic():
    cell = Cell("rojratc", 3, None, TINY)
    a, b = run_cell(cell), run_cell(cell)
    assert {k: v for k, v in a.items() if k != "runtime_s"} == {k: v for k, v in b.items() if k != "runtime_s"}


def test_a_method_without_a_plan_gives_a_nan_row():
    cramped = Scenario().replace(time={"horizon_s": 12.0, "n_slots": 4})
    row = run_cell(Cell("jorapt", 0, None, cramped))
    assert math.isnan(row["objective"]) and row["status"].startswith("infeasible")


# ---------------------------------------------------------------- sweep, CSV, resume, figure

def test_tiny_sweep_writes_csv_and_a_four_panel_figure(tmp_path):
    seen = []
    result = experiments.sweep("users", TINY, "2,3", seeds=2, out=tmp_path, methods=FAST, workers=1,
                               progress=lambda done, total: seen.append((done, total)))
    csv_path = tmp_path / "users.csv"
    with open(csv_path, newline="") as fh:
        reader = csv.reader(fh)
        assert tuple(next(reader)) == SWEEP_COLUMNS
        assert len(list(reader)) == 2 * 2 * 4
    assert result.computed == 16 and result.resumed == 0 and not result.errors
    assert seen[0] == (0, 16) and seen[-1] == (16, 16)
    assert (tmp_path / "users.png").stat().st_size > 10_000
    svg = (tmp_path / "users.svg").read_text()
    assert set(re.findall(r'id="(axes_\d+)"', svg)) == {"axes_1", "axes_2", "axes_3", "axes_4"}
    for label in ("(a) objective", "(b) total task delay", "(c) total UAV energy", "(d) offloaded data"):
        assert label in svg or label.replace(" ", "") in svg.replace(" ", "")


def test_rerun_resumes_from_the_csv(tmp_path):
    first = experiments.compare(TINY, seeds=2, out=tmp_path, methods=FAST, workers=1)
    path = tmp_path / "compare.csv"
    before = _metric_rows(path)
    again = experiments.compare(TINY, seeds=2, out=tmp_path, methods=FAST, workers=1)
    assert (again.computed, again.resumed) == (0, 8)
    assert path.read_text().count("\n") == 9
    # Lose two rows (as an interrupted run would) and one more seed is asked for.
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-2]) + "\n")
    third = experiments.compare(TINY, seeds=3, out=tmp_path, methods=FAST, workers=1)
    assert (third.computed, third.resumed) == (2 + 4, 6)
    after = _metric_rows(path)
    assert len(after) == 12 and all(row in after for row in before)  # recomputed rows are identical
    assert first.rows[0]["method"] == "jtoratc" and len(third.rows) == 12


def test_rerun_with_another_scenario_is_refused(tmp_path):
    experiments.compare(TINY, seeds=1, out=tmp_path, methods="local", workers=1)
    with pytest.raises(InputError, match="different scenario"):
        experiments.compare(TINY.replace(uav={"cpu_max_hz": 1e9}), seeds=1, out=tmp_path, methods="local", workers=1)
    fresh = experiments.compare(TINY.replace(uav={"cpu_max_hz": 1e9}), seeds=1, out=tmp_path, methods="local",
                                workers=1, fresh=True)
    assert fresh.computed == 1


def test_process_pool_gives_the_serial_csv(tmp_path):
    experiments.sweep("cpu", TINY, "600,1200", seeds=2, out=tmp_path / "serial", methods=FAST, workers=1, figure=False)
    experiments.sweep("cpu", TINY, "600,1200", seeds=2, out=tmp_path / "pool", methods=FAST, workers=2, figure=False)
    assert _metric_rows(tmp_path / "serial" / "cpu.csv") == _metric_rows(tmp_path / "pool" / "cpu.csv")


def test_csv_reader_rejects_a_foreign_file(tmp_path):
    path = tmp_path / "compare.csv"
    path.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="expected the columns"):
        experiments.read_rows(path, COLUMNS)


# ---------------------------------------------------------------- CLI

def test_cli_compare_prints_a_table(tmp_path, capsys):
    scenario = tmp_path / "tiny.toml"
    scenario.write_text(TINY.to_toml())
    assert main(["compare", str(scenario), "--seeds", "1", "--methods", FAST, "--workers", "1",
                 "--out", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    assert "jtoratc" in printed and "local" in printed and "compare.csv" in printed
    with open(tmp_path / "out" / "compare.csv", newline="") as fh:
        assert tuple(next(csv.reader(fh))) == COLUMNS


@pytest.mark.parametrize("argv, expected", [
    (["sweep", "altitude"], "sweep: altitude: unknown sweep (known: uavs, cpu, intensity, task-size, users)"),
    (["sweep", "cpu", "--values", "400,fast"], "--values: 400,fast: 'fast' is not a number"),
    (["sweep", "uavs", "--seeds", "0"], "--seeds: 0: must be at least 1"),
    (["compare", "--methods", "jtoratc,magic"], "--methods: magic: unknown method"),
])
def test_cli_bad_input_is_one_line_exit_2(argv, expected, tmp_path, capsys):
    assert main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(expected) and "\n" not in err


def test_cli_sweep_help_lists_the_sweeps():
    proc = subprocess.run([sys.executable, "-m", "mecflight", "sweep", "--help"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and "task-size" in proc.stdout and "--cluster" in proc.stdout
