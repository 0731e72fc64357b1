"""The CLI end to end, in-process and as a console script."""

import json
import subprocess
import sys

from mecflight.cli import build_parser, main
from mecflight.cli.app import COMMANDS


def _commands(parser) -> set[str]:
    return {name for action in parser._subparsers._group_actions for name in action.choices}  # noqa: SLF001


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


def test_each_command_gets_its_own_groups_parser_and_the_same_options():
    """main builds only the group a command line names; the map must cover every command of the whole parser."""
    whole = build_parser()
    assert _commands(whole) == set(COMMANDS)
    for command, group in COMMANDS.items():
        one = build_parser(command)
        assert command in _commands(one) and _commands(one) == {c for c, g in COMMANDS.items() if g == group}
        assert one.format_help() != whole.format_help()
    for argv in (["fly", "p.json", "--speedup", "max"], ["sweep", "cpu", "--seeds", "2"], ["scenario", "init", "x.toml"]):
        assert vars(build_parser(argv[0]).parse_args(argv)).keys() == vars(whole.parse_args(argv)).keys()


def test_a_misspelt_command_is_refused_by_the_whole_parser(capsys):
    assert main(["plann", "x.toml"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "invalid choice: 'plann'" in err and "'fly'" in err
