"""The CLI end to end, in-process and as a console script."""

import json
import subprocess
import sys

from mecflight.cli import main


def test_init_plan_evaluate(tmp_path, capsys):
    scenario, plan = tmp_path / "s.toml", tmp_path / "p.json"
    assert main(["scenario", "init", str(scenario)]) == 0
    assert main(["plan", str(scenario), "--method", "local", "-o", str(plan)]) == 0
    assert json.loads(plan.read_text())["schema"] == "mecflight.plan/1"
    assert main(["evaluate", str(plan)]) == 0
    assert "0 violations" in capsys.readouterr().out


def test_init_refuses_to_overwrite(tmp_path, capsys):
    scenario = tmp_path / "s.toml"
    scenario.write_text("# mine\n")
    assert main(["scenario", "init", str(scenario)]) == 2
    assert scenario.read_text() == "# mine\n"
    assert "already exists" in capsys.readouterr().err


def test_evaluate_flags_a_violating_plan(tmp_path, capsys):
    plan = tmp_path / "p.json"
    assert main(["plan", "--method", "local", "-o", str(plan)]) == 0
    data = json.loads(plan.read_text())
    data["trajectory"]["vel_m_s"][0][3] = [200.0, 0.0]
    plan.write_text(json.dumps(data))
    assert main(["evaluate", str(plan)]) == 1
    err = capsys.readouterr().err
    assert "speed_max" in err


def test_bad_input_is_one_line_exit_2_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[uav]\naltitude_m = -3\n")
    proc = subprocess.run([sys.executable, "-m", "mecflight", "plan", str(bad)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"{bad}: uav.altitude_m: must be > 0, got -3"
    assert "Traceback" not in proc.stderr


def test_help_runs():
    proc = subprocess.run([sys.executable, "-m", "mecflight", "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "plan" in proc.stdout


def test_plan_with_rerun_save_writes_a_recording(tmp_path):
    from tests.support.rrd import read_rrd

    rrd = tmp_path / "plan.rrd"
    assert main(["plan", "--method", "local", "-o", str(tmp_path / "p.json"), "--rerun", f"save:{rrd}"]) == 0
    entities = read_rrd(rrd)
    assert any(path.startswith("/world/uav/0/plan") or path.startswith("world/uav/0/plan") for path in entities)
