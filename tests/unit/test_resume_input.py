"""`fly --resume DIR` refuses what it cannot resume in one line, exit 2, and leaves DIR as it was."""

import json
import socket
from pathlib import Path

import pytest

from mecflight.cli import main
from mecflight.planning import plan as plan_mission
from mecflight.resume import RUN_FILE, RUN_SCHEMA
from planner.plan import write_plan
from planner.scenario import Scenario


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def plan():
    return plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}), "local", 0)


def _run_dir(root: Path, plan, **changes) -> Path:
    out = root / "f"
    out.mkdir()
    write_plan(plan, out / "plan.json")
    run = {"schema": RUN_SCHEMA, "plan": "plan.json", "vehicles": "external", "speedup": 50.0,
           "connect": [f"udpin://127.0.0.1:{_free_port()}" for _ in range(2)], "backend": "pymavlink",
           "mode": "offboard", "control": "open", "replan_every": 10, "replan_budget_s": 2.0, "link_loss_s": None,
           "give_up_s": None, "signed": False, "finished": False,
           "segments": [{"unix_epoch_us": 0, "speedup": 50.0, "t0_s": 30.0, "mission_start_s": 12.0,
                         "boot_minus_clock_s": [5.0, 5.5], "tlogs": ["uav0.tlog", "uav1.tlog"]}]}
    run.update(changes)
    (out / RUN_FILE).write_text(json.dumps(run))
    return out


def _refused(capsys, out: Path, argv: list[str]) -> str:
    before = {p.name: p.read_bytes() for p in out.iterdir()} if out.is_dir() else None
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert captured.out == "" and len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert (({p.name: p.read_bytes() for p in out.iterdir()} if out.is_dir() else None) == before)
    return lines[0]


def test_a_dir_without_the_run_file(tmp_path, capsys):
    (tmp_path / "f").mkdir()
    line = _refused(capsys, tmp_path / "f", ["fly", "--resume", str(tmp_path / "f")])
    assert f"--resume {tmp_path / 'f'}: run.json: missing" in line


@pytest.mark.parametrize("text, why", [("{not json", "corrupt (JSONDecodeError"),
                                       ('{"schema": "x"}', "corrupt (ValueError: schema 'x'"),
                                       (f'{{"schema": "{RUN_SCHEMA}", "connect": 3, "segments": []}}',
                                        "connect is not a list")])
def test_a_corrupt_run_file(tmp_path, capsys, plan, text, why):
    out = _run_dir(tmp_path, plan)
    (out / RUN_FILE).write_text(text)
    assert why in _refused(capsys, out, ["fly", "--resume", str(out)])


@pytest.mark.parametrize("changes, why", [({"vehicles": "built-in"}, "built-in SITL inside the dead `fly`"),
                                          ({"finished": True}, "that flight ended"),
                                          ({"segments": []}, "died before the timeline started")])
def test_runs_that_cannot_be_resumed(tmp_path, capsys, plan, changes, why):
    out = _run_dir(tmp_path, plan, **changes)
    assert why in _refused(capsys, out, ["fly", "--resume", str(out)])


def test_unreachable_vehicles_time_out_in_one_line(tmp_path, capsys, plan):
    out = _run_dir(tmp_path, plan)
    line = _refused(capsys, out, ["fly", "--resume", str(out)])
    assert "no vehicle heard within 1.2 s wall" in line


def test_a_torn_journal_is_read_and_a_bad_one_refused(tmp_path, capsys, plan):
    out = _run_dir(tmp_path, plan)
    (out / "jobs.csv").write_text("not,a,journal\n")
    assert "jobs.csv: header: not a jobs.csv journal" in _refused(capsys, out, ["fly", "--resume", str(out)])


def test_relaunch_needs_resume(tmp_path, capsys):
    assert "--relaunch" in _refused(capsys, tmp_path, ["fly", "--relaunch"])


def test_run_json_records_the_key_file_and_the_edge_executor_never_the_key(tmp_path):
    from mecflight.flying import FlyOptions
    from mecflight.resume import run_options

    key = bytes(range(32))
    signed = run_options(FlyOptions(signing_key=key, signing_key_file=str(tmp_path / "k.hex"),
                                    edge_executor="dask://127.0.0.1:8786"), built_in=False)
    assert signed["signed"] and signed["signing_key_file"] == str(tmp_path / "k.hex")
    assert signed["edge_executor"] == "dask://127.0.0.1:8786" and key.hex() not in json.dumps(signed)
    plain = run_options(FlyOptions(), built_in=False)
    assert (plain["signed"], plain["signing_key_file"], plain["edge_executor"]) == (False, None, "emulated")


def test_the_cli_records_the_key_file_s_absolute_path(tmp_path, monkeypatch):
    import argparse

    from mecflight.cli.fly import signing_kwargs

    (tmp_path / "k.hex").write_text("ab" * 32 + "\n")
    monkeypatch.chdir(tmp_path)
    got = signing_kwargs(argparse.Namespace(signing_key_file="k.hex", backend="pymavlink"))
    assert got == {"signing_key": bytes([0xAB] * 32), "signing_key_file": str(tmp_path / "k.hex")}


def test_a_signed_flight_resumes_with_the_recorded_key_file(tmp_path, capsys, plan):
    key = tmp_path / "k.hex"
    key.write_text("cd" * 32)
    out = _run_dir(tmp_path, plan, signed=True, signing_key_file=str(key))
    # the key file is read (a bad one would be refused first); then the vehicles are looked for
    assert "no vehicle heard within" in _refused(capsys, out, ["fly", "--resume", str(out)])
    key.write_text("not a key")
    assert f"{key}: signing key:" in _refused(capsys, out, ["fly", "--resume", str(out)])


@pytest.mark.parametrize("changes, argv, why", [
    ({"signed": True, "signing_key_file": None}, [], "run.json names no key file; pass its --signing-key-file"),
    ({"signed": True, "signing_key_file": "/nonexistent/k.hex"}, [], "/nonexistent/k.hex, which is gone"),
    ({}, ["--signing-key-file", "KEY"], "the flight was not signed"),
    ({}, ["--edge-executor", "dask://127.0.0.1:1"], "the flight's tasks run on emulated"),
])
def test_signing_and_executor_mismatches_are_refused(tmp_path, capsys, plan, changes, argv, why):
    key = tmp_path / "k.hex"
    key.write_text("ef" * 32)
    out = _run_dir(tmp_path, plan, **changes)
    argv = [str(key) if a == "KEY" else a for a in argv]
    assert why in _refused(capsys, out, ["fly", "--resume", str(out), *argv])
