"""`mecflight view DIR/pareto.csv`: the front in rerun, one front plan per step of the front_point timeline."""

from __future__ import annotations

import subprocess
import sys

import pytest

from planner.scenario import Scenario

from mecflight.fronts import pareto, read_points
from mecflight.viz.pareto import FRONT_TIMELINE, view_front
from tests.support.rrd import read_rrd


@pytest.fixture(scope="module")
def front_csv(tmp_path_factory):
    out = tmp_path_factory.mktemp("front")
    pareto(Scenario.default().replace(users={"count": 4}), 4, out, objectives="delay,bits", workers=1, figure=False)
    return out / "pareto.csv"


def test_the_front_is_logged_one_plan_per_timeline_step(front_csv, tmp_path):
    rows = read_points(front_csv)
    path = tmp_path / "front.rrd"
    assert view_front(front_csv, f"save:{path}") == len(rows)
    data = read_rrd(path)
    assert data["front/points"].n_rows(FRONT_TIMELINE) == len(rows)
    assert data["world/trajectories/uav0"].n_rows(FRONT_TIMELINE) == len(rows)
    assert data["front/selected"].n_rows(FRONT_TIMELINE) == len(rows)
    delays = [row[0] for row in data["metrics/delay_s"].rows[FRONT_TIMELINE]["Scalars:scalars"]]
    assert delays == pytest.approx(sorted(r["delay_s"] for r in rows))


def test_the_cli_dispatches_a_csv_and_refuses_a_bad_one(front_csv, tmp_path):
    path = tmp_path / "cli.rrd"
    run = lambda *a: subprocess.run([sys.executable, "-m", "mecflight", "view", *a], capture_output=True,  # noqa: E731
                                    text=True, timeout=120)
    ok = run(str(front_csv), "--rerun", f"save:{path}")
    assert ok.returncode == 0 and path.stat().st_size > 0, ok.stderr
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    proc = run(str(bad), "--rerun", f"save:{tmp_path / 'x.rrd'}")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "bad.csv" in proc.stderr
