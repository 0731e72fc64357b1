"""`fly` refuses a plan that breaks the scenario's limits, with one line naming the first violation."""

import json
import subprocess
import sys

import pytest

from mecflight.cli import main
from mecflight.planning import check_plan, plan as plan_mission
from planner.plan import write_plan


@pytest.fixture(scope="module")
def plan_json(tmp_path_factory) -> str:
    """The default jtoratc plan as written, made once for the three cases."""
    path = tmp_path_factory.mktemp("plan") / "p.json"
    write_plan(plan_mission(None, "jtoratc", 0), path)
    return path.read_text()


@pytest.mark.parametrize("family, mutate", [
    ("area", lambda d: d["trajectory"]["pos_m"][0][5].__setitem__(0, -400.0)),
    ("speed_max", lambda d: d["trajectory"]["vel_m_s"][1][3].__setitem__(0, 90.0)),
    ("cpu_share", lambda d: [r.__setitem__("cpu_hz", 5e9) for r in d["offload"][:1]]),
])
def test_fly_refuses_a_violating_plan(tmp_path, capsys, plan_json, family, mutate):
    """Through the console script's ``main`` in this process (the schema case below runs it as a command)."""
    plan_path = tmp_path / "p.json"
    data = json.loads(plan_json)
    mutate(data)
    plan_path.write_text(json.dumps(data))
    assert main(["fly", str(plan_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    violated = [v.family for v in check_plan(plan_path).constraints.violations]
    assert family in violated
    assert last.startswith(f"{plan_path}: {violated[0]}:") and "refusing to fly" in last
    assert not (tmp_path / "o" / "report.json").exists()


def test_fly_refuses_a_wrong_schema(tmp_path):
    plan_path = tmp_path / "p.json"
    write_plan(plan_mission(None, "local", 0), plan_path)
    data = json.loads(plan_path.read_text())
    data["schema"] = "mecflight.plan/0"
    plan_path.write_text(json.dumps(data))
    proc = subprocess.run([sys.executable, "-m", "mecflight", "fly", str(plan_path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "schema" in proc.stderr.strip().splitlines()[-1]
