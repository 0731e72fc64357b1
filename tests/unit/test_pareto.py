"""`mecflight pareto`: the front holds only non-dominated, flyable-by-construction plans; resume; bad input.

The front runs on a small mission (4 users, 16 slots of 3 s) so a test plans in seconds: its 8-point front
still has dominated points to filter, a scan and epsilon points; the flight of a front plan is
tests/integration/test_pareto_fly.py.
"""

from __future__ import annotations

import csv
import itertools
import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import InputError
from planner.front import dominated_mask, hypervolume, objective_matrix, parse_objectives, scan_weights
from planner.plan import read_plan
from planner.scenario import Scenario

from mecflight.cli import main as cli_main
from mecflight.planning import check_plan
from mecflight.fronts import COLUMNS, compare_fronts, epsilon_bounds, pareto, read_points

SMALL = Scenario.default().replace(users={"count": 4, "deadline_min_s": 0.5, "deadline_max_s": 20.0},
                                   time={"horizon_s": 48.0, "n_slots": 16})
ALL = ("delay", "energy", "bits", "misses")


@pytest.fixture(scope="module")
def front_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("front")
    result = pareto(SMALL, 8, out, workers=1)
    return out, result


def _dominates(a, b):
    return all(x <= y for x, y in zip(a, b)) and any(x < y for x, y in zip(a, b))


def _vector(row):
    return (row["delay_s"], row["uav_energy_j"], -row["offloaded_bits"], row["deadline_misses"])


def test_the_csv_holds_only_non_dominated_points(front_dir):
    out, result = front_dir
    front, points = read_points(out / "pareto.csv"), read_points(out / "points.csv")
    planned = [r for r in points if r["plan"]]
    assert len(points) >= 7 and front and len(front) < len(planned)  # something to filter
    for r in front:  # brute force: nothing planned dominates a front row
        assert not any(_dominates(_vector(o), _vector(r)) for o in planned)
    front_ids = {r["point"] for r in front}
    for r in planned:  # and every planned point left out is dominated by, or equal to, a front row
        if r["point"] not in front_ids:
            assert any(_dominates(_vector(f), _vector(r)) or _vector(f) == _vector(r) for f in front)
    summary = json.loads((out / "pareto.json").read_text())
    assert summary["front"] == len(front)
    assert summary["dominated_filtered"] == len(planned) - len(front) == result.dominated
    assert 0 < summary["hypervolume"] <= 1.1 ** 4
    assert (out / "pareto.png").stat().st_size > 0 and (out / "pareto.svg").stat().st_size > 0
    with (out / "pareto.csv").open() as fh:
        assert tuple(next(csv.reader(fh))) == COLUMNS


def test_every_listed_plan_evaluates_to_its_row(front_dir):
    out, _ = front_dir
    for row in read_points(out / "pareto.csv"):
        check = check_plan(row["plan"])
        assert check.metrics_match and check.constraints.ok
        m = check.recomputed
        assert (m.delay_s, m.uav_energy_j, m.offloaded_bits, m.deadline_misses, m.objective) == \
            (row["delay_s"], row["uav_energy_j"], row["offloaded_bits"], row["deadline_misses"], row["objective"])
        o = check.plan.scenario.objective  # the plan carries the weights that made it
        assert (o.weight_delay, o.weight_energy, o.weight_bits, o.weight_miss) == \
            (row["w_delay"], row["w_energy"], row["w_bits"], row["w_miss"])


def test_the_default_point_and_the_epsilon_points_are_there(front_dir):
    out, result = front_dir
    points = read_points(out / "points.csv")
    kinds = [r["kind"] for r in points]
    assert kinds[0] == "default" and "scan" in kinds and "epsilon" in kinds
    default = points[0]
    assert (default["w_delay"], default["w_energy"], default["w_bits"], default["w_miss"]) == (1.0, 1.0, 1.0, 0.0)
    assert result.default["point"] == 0
    for r in points:
        if r["kind"] == "epsilon" and r["deadline_misses"] <= r["miss_bound"]:
            assert r["w_miss"] >= 0


def test_resume_skips_points_already_done_and_recomputes_a_missing_one(tmp_path):
    first = pareto(SMALL, 5, tmp_path, objectives="delay,energy,bits", workers=1, figure=False)
    assert first.computed == 5 and first.resumed == 0
    again = pareto(SMALL, 5, tmp_path, objectives="delay,energy,bits", workers=1, figure=False)
    assert again.computed == 0 and again.resumed == 5
    assert [r["plan"] for r in again.front] == [r["plan"] for r in first.front]
    rows = (tmp_path / "points.csv").read_text().splitlines()
    (tmp_path / "points.csv").write_text("\n".join(rows[:-1]) + "\n")  # lose the last point
    third = pareto(SMALL, 5, tmp_path, objectives="delay,energy,bits", workers=1, figure=False)
    assert third.computed == 1 and third.resumed == 4
    assert [r["objective"] for r in third.points] == [r["objective"] for r in first.points]
    with pytest.raises(InputError, match="different method"):
        pareto(SMALL, 5, tmp_path, objectives="delay,energy,bits", method="local", workers=1, figure=False)


def test_two_workers_give_the_same_front_as_serial(tmp_path):
    serial = pareto(SMALL, 4, tmp_path / "a", objectives="delay,bits", workers=1, figure=False)
    pool = pareto(SMALL, 4, tmp_path / "b", objectives="delay,bits", workers=2, figure=False)
    key = ("point", "delay_s", "uav_energy_j", "offloaded_bits", "deadline_misses", "objective")
    assert [tuple(r[k] for k in key) for r in serial.points] == [tuple(r[k] for k in key) for r in pool.points]


# ---------------------------------------------------------------- the front's maths

@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 7), d=st.integers(2, 4), seed=st.integers(0, 10**6))
def test_hypervolume_matches_inclusion_exclusion(n, d, seed):
    p = np.random.default_rng(seed).uniform(0, 1.2, (n, d))
    ref = np.full(d, 1.1)
    union = 0.0
    for k in range(1, n + 1):
        for subset in itertools.combinations(range(n), k):
            union += (-1) ** (k + 1) * np.prod(np.clip(ref - p[list(subset)].max(axis=0), 0, None))
    assert hypervolume(p, ref) == pytest.approx(union, rel=1e-9, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 12), d=st.integers(2, 4), seed=st.integers(0, 10**6))
def test_dominated_mask_matches_brute_force(n, d, seed):
    p = np.random.default_rng(seed).integers(0, 4, (n, d)).astype(float)  # small ints: ties happen
    mask = dominated_mask(p)
    for i in range(n):
        beaten = any(_dominates(p[j], p[i]) for j in range(n))
        twin = any((p[j] == p[i]).all() for j in range(i))
        assert mask[i] == (beaten or twin)


def test_scan_weights_lie_on_the_simplex_of_the_chosen_objectives():
    w = scan_weights(("delay", "bits", "misses"), 9)
    assert w.shape == (9, 4) and np.allclose(w[:, [0, 2, 3]].sum(axis=1), 3.0)
    assert (w[:, 1] == 0.02 * 3).all()  # energy, not chosen, keeps the floor (a term of the paper's ρ)
    assert (scan_weights(("delay", "bits"), 3)[:, 3] == 0).all()  # misses, not chosen: the paper's 0
    assert (w[:, [0, 2, 3]] >= 0.02 * 3 - 1e-12).all()
    assert len({tuple(r) for r in w.round(12)}) == 9
    assert np.array_equal(w, scan_weights(("delay", "bits", "misses"), 9))  # deterministic


def test_objectives_and_bounds_parse():
    assert parse_objectives("misses,delay") == ("delay", "misses")
    with pytest.raises(InputError, match="at least two"):
        parse_objectives("delay")
    with pytest.raises(InputError, match="unknown objective"):
        parse_objectives("delay,cost")
    assert epsilon_bounds(31, 52, 3) == [31, 38, 45]
    assert epsilon_bounds(5, 5, 2) == [5]


def test_compare_fronts_uses_common_axes():
    a = [{"plan": "x", "delay_s": 1.0, "uav_energy_j": 1.0, "offloaded_bits": 2.0, "deadline_misses": 0}]
    b = [{"plan": "y", "delay_s": 2.0, "uav_energy_j": 2.0, "offloaded_bits": 1.0, "deadline_misses": 1}]
    hv, lo, hi = compare_fronts({"a": a, "b": b}, ALL)
    assert hv["a"] == pytest.approx(1.1 ** 4) and hv["b"] == pytest.approx(0.1 ** 4)
    assert list(lo) == [1.0, 1.0, -2.0, 0.0] and list(hi) == [2.0, 2.0, -1.0, 1.0]
    assert objective_matrix(a, ("bits",) * 1 + ("delay",)).tolist() == [[-2.0, 1.0]]


# ---------------------------------------------------------------- CLI

def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mecflight", "pareto", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


@pytest.mark.parametrize("args, needle", [
    (["--points", "x"], "--points"),
    (["--points", "1"], "--points"),
    (["--objectives", "delay"], "--objectives"),
    (["--objectives", "delay,cost"], "cost"),
    (["--method", "nope"], "--method"),
    (["--seed", "-1"], "--seed"),
    (["--workers", "0"], "--workers"),
    (["missing.toml"], "missing.toml"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch, args, needle):
    monkeypatch.chdir(tmp_path)  # missing.toml is relative
    assert cli_main(["pareto", *args, "--out", str(tmp_path / "o")]) == 2
    printed = capsys.readouterr()
    lines = printed.err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and printed.out == ""
    assert not (tmp_path / "o").exists()


def test_a_broken_points_csv_is_one_line(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text(SMALL.to_toml())
    out = tmp_path / "o"
    out.mkdir()
    (out / "points.csv").write_text("point,nonsense\n1,2\n")
    proc = _cli(str(scenario), "--points", "2", "--out", str(out))
    assert proc.returncode == 2 and "points.csv" in proc.stderr and "Traceback" not in proc.stderr


def test_the_cli_writes_the_front_and_says_what_it_filtered(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text(SMALL.to_toml())
    proc = _cli(str(scenario), "--points", "3", "--objectives", "delay,bits", "--workers", "1",
                "--out", str(tmp_path / "o"))
    assert proc.returncode == 0, proc.stderr
    assert "dominated filtered" in proc.stdout and "hypervolume" in proc.stdout
    front = read_points(tmp_path / "o" / "pareto.csv")
    assert front and all(read_plan(r["plan"]).method == "jtoratc" for r in front)


def test_a_plan_that_cannot_be_flown_stays_off_the_front(tmp_path, monkeypatch):
    """The setpoint generator refuses the default point's plan (injected): listed, not on the front."""
    import mecflight.fronts as job
    from mecflight.setpoints import InfeasibleSegment

    real = job.generate_setpoints

    def refuse_default(plan):
        if plan.scenario.objective.weight_energy == 1.0:  # only the default point has it
            raise InfeasibleSegment("plan", 0, 3, "injected")
        return real(plan)

    monkeypatch.setattr(job, "generate_setpoints", refuse_default)
    result = pareto(SMALL, 3, tmp_path, objectives="delay,bits", workers=1, figure=False)
    points = read_points(tmp_path / "points.csv")
    assert points[0]["status"] == "unflyable" and points[0]["plan"]
    assert all(r["status"] != "unflyable" for r in points[1:])
    assert 0 not in {r["point"] for r in result.front} and result.front
    assert json.loads((tmp_path / "pareto.json").read_text())["unflyable"] == 1


def test_anchors_come_first_and_the_scans_are_scaled_by_their_ranges(front_dir):
    from planner.front import anchor_weights, range_scales
    from planner.instance import generate_instance
    from planner.model import objective_weights

    out, _ = front_dir
    points = read_points(out / "points.csv")
    weights = lambda r: np.array([r["w_delay"], r["w_energy"], r["w_bits"], r["w_miss"]])  # noqa: E731
    anchors = [r for r in points if r["kind"] == "anchor"]
    assert [r["point"] for r in anchors] == [1, 2, 3, 4]
    assert np.allclose([weights(r) for r in anchors], anchor_weights(ALL))
    assert all(np.argmax(weights(r)) == i for i, r in enumerate(anchors))  # one objective each
    # the scales: ref_i / range_i over the default and anchor plans, geometric mean 1
    unit = SMALL.replace(objective={"weight_miss": 1.0})
    w = objective_weights(unit, generate_instance(unit, 0))
    refs = 1.0 / np.array([w.delay_per_s, w.energy_per_j, w.bits_per_bit, w.miss_per_task])
    scales = range_scales(objective_matrix([points[0], *anchors], ALL), refs)
    summary = json.loads((out / "pareto.json").read_text())
    assert np.allclose([summary["scan_scales"][o] for o in ALL], scales)
    scans = [r for r in points if r["kind"] == "scan"]
    assert scans and np.allclose([weights(r) for r in scans], scan_weights(ALL, len(scans)) * scales)


def test_range_scales_give_every_range_the_same_pull():
    from planner.front import range_scales

    values = np.array([[10.0, 100.0, 5.0], [30.0, 101.0, 5.0]])  # ranges 20, 1 and flat
    refs = np.array([10.0, 50.0, 7.0])
    s = range_scales(values, refs)
    assert s[2] == 1.0  # a flat range keeps its weight
    assert np.isclose(s[0] * 20 / refs[0], s[1] * 1 / refs[1])  # a unit of weight buys the same share of each range
    assert np.isclose(np.sqrt(s[0] * s[1]), 1.0)
    assert np.array_equal(range_scales(np.zeros((0, 3)), refs), np.ones(3))
