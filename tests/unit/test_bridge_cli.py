"""`mecflight fly` bad input: one line, exit 2, no traceback, no vehicle touched."""

import json
import subprocess
import sys

import numpy as np
import pytest

from planner.plan import write_plan
from planner.scenario import Scenario

from mecflight.planning import plan as plan_mission
from mecflight.cli import main


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("fly") / "plan.json"
    write_plan(plan_mission(None, "local", 0), path)
    return path


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    return err[-1]


@pytest.mark.parametrize("args, expected", [
    (["--connect", "udpin://127.0.0.1:14540"], "--connect: udpin://127.0.0.1:14540: the plan has 2 UAVs"),
    (["--connect", "serial:/dev/ttyACM0", "udpin://127.0.0.1:14541"], "--connect: serial:/dev/ttyACM0: unsupported URL"),
    (["--speedup", "0"], "--speedup: 0.0: must be a number in (0, 1000]"),
    (["--method", "local"], "--method: local: only applies when flying a scenario"),
])
def test_bad_input_is_one_line_exit_2(plan_file, tmp_path, capsys, args, expected):
    assert main(["fly", str(plan_file), "--out", str(tmp_path / "out"), *args]) == 2
    assert _err_line(capsys).startswith(expected)
    assert not (tmp_path / "out" / "report.json").exists()


def test_missing_plan_file(tmp_path, capsys):
    assert main(["fly", str(tmp_path / "nope.json")]) == 2
    assert _err_line(capsys) == f"{tmp_path / 'nope.json'}: no such file"


def test_unflyable_plan_names_uav_and_slot(plan_file, tmp_path, capsys):
    data = json.loads(plan_file.read_text())
    data["trajectory"]["pos_m"][1][7][0] += 150.0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert main(["fly", str(bad), "--out", str(tmp_path / "out")]) == 2
    line = _err_line(capsys)
    # Pre-flight validation catches the broken dynamics before ruckig is asked (which would name it too).
    assert line.startswith(f"{bad}: dynamics: uav 1, slot 7"), line


def test_too_many_uavs_for_the_builtin_sitl(tmp_path, capsys):
    scenario = tmp_path / "s.toml"
    scenario.write_text(Scenario().replace(uav={"count": 11, "speed_min_m_s": 5.0}).to_toml())
    assert main(["fly", str(scenario), "--method", "local", "--out", str(tmp_path / "o")]) == 2
    assert "instance 10" in _err_line(capsys)


def test_fly_help_lists_the_options():
    proc = subprocess.run([sys.executable, "-m", "mecflight", "fly", "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0
    for flag in ("--connect", "--speedup", "--out", "--backend", "--method", "--seed"):
        assert flag in proc.stdout
    assert np.all([s in proc.stdout for s in ("SCENARIO", "PLAN.json")])


@pytest.mark.parametrize("argv", [
    ["--connect", "udpin://127.0.0.1:14540", "udpin://127.0.0.1:14541"],
    ["--connect", "udpin://127.0.0.1:14540", "--connect", "udpin://127.0.0.1:14541"],
])
def test_connect_takes_urls_in_one_flag_or_repeated(argv):
    from mecflight.cli import build_parser

    args = build_parser().parse_args(["fly", "plan.json", *argv])
    assert args.connect == ["udpin://127.0.0.1:14540", "udpin://127.0.0.1:14541"]


def test_repeated_connect_reaches_the_url_count_check(plan_file, tmp_path, capsys):
    """Three URLs over repeated flags are all counted (before, only the last survived: "has 2 UAVs" for 1)."""
    urls = [f"udpin://127.0.0.1:{14540 + i}" for i in range(3)]
    assert main(["fly", str(plan_file), "--out", str(tmp_path / "o"), "--connect", urls[0], "--connect", urls[1],
                 "--connect", urls[2]]) == 2
    assert _err_line(capsys).startswith("--connect: " + " ".join(urls) + ": the plan has 2 UAVs")
