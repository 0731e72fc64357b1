"""`--control closed` and `mecflight trial` at a small size, in virtual time (the targets of issue 21, small).

20-slot missions of 2 s: small enough for a loaded machine, and virtual time makes every number deterministic.
"""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest

from planner.scenario import Scenario

from mecflight.trial import WALL_COLUMNS, trial
from mecflight.world import world_from_dict

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

SMALL = Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20})  # 16 slots: the nominal setpoints dip under V_min - tol


def _by(rows, world):
    return {(r["policy"], r["seed"]): r for r in rows if r["world"] == world}


@pytest.fixture(scope="module")
def trial_rows(tmp_path_factory):
    out = tmp_path_factory.mktemp("trial")
    worlds = [world_from_dict({"tasks": {"knowledge": "online", "seed": 0}}, source="online.toml"),
              world_from_dict({"tasks": {"knowledge": "online", "seed": 0}, "uav_loss": [{"uav": 1, "at_s": 12.0}]},
                              source="lost.toml")]
    result = trial(SMALL, worlds, "open,closed,clairvoyant", "0", out, workers=1, replan_every=5)
    return result, out


def test_closed_beats_open_online_and_after_a_loss_nothing_is_lost_and_the_survivor_lands(trial_rows):
    result, _ = trial_rows
    assert not result.errors and len(result.rows) == 6
    for world in ("online", "lost"):
        rows = _by(result.rows, world)
        for seed in (0,):  # one seed: the targets' five are docs/results.md's, measured by `mecflight trial`
            closed, open_ = rows[("closed", seed)], rows[("open", seed)]
            assert closed["realised_objective"] < open_["realised_objective"]
            assert closed["tasks_lost"] == 0 and closed["landed"] and closed["speed_ok"]
            assert closed["slot_step_wall_p95_s"] > 0
    lost = _by(result.rows, "lost")
    assert lost[("closed", 0)]["replans"] >= 1  # the loss is replanned around


def test_two_trials_give_the_same_csv_apart_from_wall_times_and_a_rerun_resumes(trial_rows, tmp_path):
    result, out = trial_rows
    again = trial(SMALL, [world_from_dict({"tasks": {"knowledge": "online", "seed": 0}}, source="online.toml")],
                  "open,closed", "0", tmp_path, workers=1, replan_every=5)
    first = {(r["world"], r["policy"], r["seed"]): r for r in _rows(out / "trial.csv")}
    for r in _rows(tmp_path / "trial.csv"):
        want = first[(r["world"], r["policy"], r["seed"])]
        assert {k: v for k, v in r.items() if k not in WALL_COLUMNS} == \
            {k: v for k, v in want.items() if k not in WALL_COLUMNS}
    resumed = trial(SMALL, [world_from_dict({"tasks": {"knowledge": "online", "seed": 0}}, source="online.toml")],
                    "open,closed", "0", tmp_path, workers=1, replan_every=5)
    assert resumed.computed == 0 and resumed.resumed == 2 and again.computed == 2


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("args,line", [
    (["--policies", "open,psychic"], "--policies: psychic: unknown policy"),
    (["--seeds", "4-1"], "--seeds: 4-1: expected seeds like 0-4 or 0,2,5"),
])
def test_cli_trial_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, args, line):
    world = tmp_path / "w.toml"
    world.write_text('[tasks]\nknowledge = "online"\n')
    proc = subprocess.run([sys.executable, "-m", "mecflight", "trial", "--world", str(world), "--out",
                           str(tmp_path / "t"), *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and line in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "t" / "trial.csv").exists()
