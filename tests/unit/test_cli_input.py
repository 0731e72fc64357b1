"""Bad command-line input, second pass (issue 27): every flag is checked before any work.

Each case asserts what a user sees: exit status 2, exactly one line on stderr naming the flag
(or the file), nothing on stdout, and nothing written — no plan, no output directory, no
recording. The table of issue 27 comes first, then the cases found by trying the CLI.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

import mecflight
from planner.errors import InputError
from planner.plan import write_plan
from planner.scenario import Scenario

from mecflight.cli import build_parser, main
from mecflight.planning import plan as plan_mission

ROOT = os.geteuid() == 0 if hasattr(os, "geteuid") else False


@pytest.fixture(scope="module")
def plan_json(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("plan") / "p.json"
    write_plan(plan_mission(None, "local", 0), path)
    return path


@pytest.fixture
def here(tmp_path, monkeypatch, plan_json) -> Path:
    """A working directory with s.toml, p.json, a directory adir and a regular file afile."""
    (tmp_path / "s.toml").write_text(Scenario().to_toml())
    (tmp_path / "p.json").write_bytes(plan_json.read_bytes())
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("mine\n")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _tree(root: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


def _refused(capsys, root: Path, argv: list[str]) -> str:
    """Run ``mecflight ARGV`` in-process; assert exit 2, one stderr line, empty stdout, nothing written."""
    before = _tree(root)
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == "", captured.out
    lines = captured.err.splitlines()
    assert len(lines) == 1 and captured.err.endswith("\n"), captured.err
    assert "Traceback" not in captured.err
    assert _tree(root) == before, "something was written"
    assert not Path("/nonexistent").exists()
    return lines[0]


# ------------------------------------------------------------------ the table of issue 27

ISSUE_TABLE = [
    ("plan s.toml --seed -1 -o p2.json", "--seed: -1: must be at least 0"),
    ("fly s.toml --seed -1 --speedup max --out f", "--seed: -1: must be at least 0"),
    ("plan s.toml -o /nonexistent/d/p.json", "--output: /nonexistent/d/p.json: directory /nonexistent/d does not exist"),
    ("plan s.toml -o adir", "--output: adir: is a directory"),
    ("scenario init /nonexistent/d/s.toml", "/nonexistent/d/s.toml: directory /nonexistent/d does not exist"),
    ("sweep uavs s.toml --values 1,2 --seeds 1 --out /proc/nope", "--out: /proc/nope: directory /proc is not writable"),
    ("compare s.toml --seed 3 --out x",
     "--seed: unrecognized option of `mecflight compare`; did you mean --seeds?"),
    ("fly p.json --out /proc/nope", "--out: /proc/nope: directory /proc is not writable"),
    ("fly p.json --rerun save:/nonexistent/d/x.rrd",
     "--rerun: save: /nonexistent/d/x.rrd: directory /nonexistent/d does not exist"),
    ("fly p.json --speedup 0 --out f", "--speedup: 0.0: must be a number in (0, 1000] or max"),
]


@pytest.mark.parametrize("command, expected", ISSUE_TABLE, ids=[c for c, _ in ISSUE_TABLE])
def test_issue_table_is_one_line_exit_2_nothing_done(here, capsys, command, expected):
    line = _refused(capsys, here, command.split())
    assert line.startswith(expected), line


# ------------------------------------------------------------------ found by trying the CLI

FOUND = [
    # counts and numbers
    ("compare --workers 0", "--workers: 0: must be at least 1"),
    ("compare --seeds 0-", "--seeds: 0-: expected a whole number"),
    ("compare --seeds 2.5", "--seeds: 2.5: expected a whole number"),
    ("sweep uavs --seeds 0", "--seeds: 0: must be at least 1"),
    ("pareto --points -1", "--points: -1: must be at least 2"),
    ("pareto --seed x", "--seed: x: expected a whole number"),
    ("pareto --workers -3", "--workers: -3: must be at least 1"),
    ("plan --seed 1.5", "--seed: 1.5: expected a whole number"),
    ("compare --connect-timeout inf", "--connect-timeout: inf: must be a number of seconds in (0, 86400]"),
    ("compare --connect-timeout 0", "--connect-timeout: 0: must be a number of seconds in (0, 86400]"),
    ("fly p.json --speedup nan", "--speedup: nan: must be a number in (0, 1000] or max"),
    ("fly p.json --speedup 5000", "--speedup: 5000.0: must be a number in (0, 1000] or max"),
    ("fly p.json --link-loss-s nan", "--link-loss-s: nan: must be a number of mission seconds in (0, 3600]"),
    ("fly p.json --give-up-s 0", "--give-up-s: 0: must be a number of mission seconds in (0, 3600]"),
    ("fly p.json --give-up-s 1 --link-loss-s 5", "--give-up-s: 1: must be at least --link-loss-s (5)"),
    ("fly p.json --sitl-port-offset 99999", "--sitl-port-offset: 99999: must be in -14000..40000"),
    ("sitl --count 0", "--count: 0: must be in 1..64"),
    ("sitl --instance 99", "--instance: 99: must be in 0..63"),
    ("sitl --speedup -1", "--speedup: -1: must be a number above 0"),
    ("sitl --physics-hz inf", "--physics-hz: inf: must be a number of Hz in [50, 2000]"),
    # lists the library parses
    ("sweep uavs --values 1,x", "--values: 1,x: 'x' is not a number"),
    ("sweep uavs --values 1.5", "--values: 1.5: must be a whole number for sweep uavs"),
    ("sweep uavs --values 2,,3", "--values: 2,,3: expected comma-separated numbers"),
    ("compare --methods jtoratc,magic", "--methods: magic: unknown method"),
    ("pareto --objectives delay", "--objectives: delay: a front needs at least two objectives"),
    ("pareto --method nope", "--method: nope: unknown method"),
    # output paths
    ("compare --out afile", "--out: afile: exists and is not a directory"),
    ("fly p.json --out afile", "--out: afile: exists and is not a directory"),
    ("pareto --out /nonexistent/d/front", "--out: /nonexistent/d/front: directory /nonexistent does not exist"),
    ("plan -o /dev/null", "--output: /dev/null: exists and is not a regular file"),
    ("plan --output /proc/p.json", "--output: /proc/p.json: directory /proc is not writable"),
    ("plan -o afile/p.json", "--output: afile/p.json: afile is not a directory"),
    ("scenario init adir --force", "adir: is a directory"),
    ("plan --rerun save:x.txt", "--rerun: save: x.txt: the recording file must end in .rrd"),
    ("view p.json --rerun save:/proc/x.rrd", "--rerun: /proc/x.rrd: directory /proc is not writable"),
    ("view p.json --rerun save:adir.rrd/v.rrd", "--rerun: save: adir.rrd/v.rrd: directory adir.rrd does not exist"),
    ("plan --rerun nope", "--rerun: expected spawn, serve or save:PATH.rrd, got 'nope'"),
    # URLs and addresses
    ("fly p.json --connect udpin://x", "--connect: udpin://x: expected HOST:PORT with a port in 1..65535"),
    ("fly p.json --connect udpin://127.0.0.1:1 tcp://h:2", "--connect: tcp://h:2: unsupported URL"),
    ("fly s.toml --connect udpin://127.0.0.1:1 udpin://127.0.0.1:2 udpin://127.0.0.1:3",
     "--connect: udpin://127.0.0.1:1 udpin://127.0.0.1:2 udpin://127.0.0.1:3: the plan has 2 UAVs"),
    ("fly p.json --edge-executor dask://x", "--edge-executor: dask://x: expected emulated or dask://HOST:PORT"),
    ("fly p.json --edge-executor dask://127.0.0.1:9",
     "--edge-executor: dask://127.0.0.1:9: cannot reach a Dask scheduler"),
    ("fly p.json --link-faults loss=2", "--link-faults: loss"),
    ("compare --cluster junk", "--cluster: junk: expected a Dask scheduler address tcp://HOST:PORT"),
    ("compare --cluster tcp://127.0.0.1:9 --connect-timeout 5 --out c",
     "--cluster: tcp://127.0.0.1:9: cannot reach a Dask scheduler"),
    ("pareto --cluster 127.0.0.1:9 --out c", "--cluster: 127.0.0.1:9: cannot reach a Dask scheduler"),
    # options that are not there, or only abbreviated
    ("plan --se 1", "--se: unrecognized option of `mecflight plan`; did you mean --seed?"),
    ("plan --out p2.json", "--out: unrecognized option of `mecflight plan`; did you mean --output?"),
    ("fly p.json --spee 2", "--spee: unrecognized option of `mecflight fly`; did you mean --speedup?"),
    ("sweep uavs --value 1,2", "--value: unrecognized option of `mecflight sweep`; did you mean --values?"),
    ("scenario init --forc", "--forc: unrecognized option of `mecflight scenario init`; did you mean --force?"),
    ("plan s.toml extra", "mecflight plan: unexpected argument 'extra'"),
    # a plan file is not planned again
    ("fly p.json --method local", "--method: local: only applies when flying a scenario"),
]


@pytest.mark.parametrize("command, expected", FOUND, ids=[c for c, _ in FOUND])
def test_found_cases_are_one_line_exit_2_nothing_done(here, capsys, command, expected):
    line = _refused(capsys, here, command.split())
    assert line.startswith(expected), line


# ------------------------------------------------------------------ found by trying the CLI from a clean clone

PROBED = [
    ("plan s40.toml --offloading exact -o p2.json", "--offloading: exact: covers at most 24 users"),
    ("plan big.toml -o p2.json", "big.toml: time.n_slots: must be <= 10000, got 100000000"),
    ("plan s.toml -o s.toml", "--output: s.toml: is the scenario being planned"),
    ("fly p.json --speedup max --world gale.toml --out f", "gale.toml: wind.speed_m_s: must be <= 30, got 800"),
    ("fly p.json --connect udpin://127.0.0.1:24540 udpin://127.0.0.1:24540 --out f",
     "--connect: udpin://127.0.0.1:24540: given twice"),
    ("fly p.json --connect udpin://999.1.1.1:24540 udpin://127.0.0.1:24541 --out f",
     "--connect: udpin://999.1.1.1:24540: 999.1.1.1 is not an IPv4 address"),
    ("fly p.json --speedup max --link-faults loss=0.5,uav=5 --out f",
     "--link-faults: uav: UAV 5 does not exist: the plan has 2 (0-1)"),
    ("fly p.json --speedup max --link-faults blackout=5000s+3s --out f",
     "--link-faults: blackout: 5000 s + 3 s ends past the mission (horizon_s 100 s)"),
    ("fly p.json --speedup max --link-faults loss=0.1,loss=0.2 --out f", "--link-faults: loss: given twice"),
    ("fly p.json --speedup max --seed 3 --out f", "--seed: 3: only applies when flying a scenario"),
    ("fly p.json --speedup max --replan-every 5 --out f", "--replan-every: 5: applies to --control closed only"),
    ("fly p.json --personality ardupilot --connect udpin://127.0.0.1:24540 udpin://127.0.0.1:24541 --out f",
     "--personality: ardupilot: applies to the built-in SITL"),
    ("fly metrics.json --speedup max --out f", "metrics.json: metrics: the stored values differ"),
    ("export far.json --out e", "far.json: dynamics: uav 0, slot 3: exceeds the scenario's limit"),
    ("trial s.toml --world w5.toml --seeds 0 --policies open --out t",
     "w5.toml: uav_loss[0].uav: UAV 5 does not exist"),
]


@pytest.mark.parametrize("command, expected", PROBED, ids=[c for c, _ in PROBED])
def test_probed_cases_are_one_line_exit_2_nothing_done(here, capsys, command, expected):
    import json

    (here / "s40.toml").write_text(Scenario.paper().replace(users={"count": 40}).to_toml())
    (here / "big.toml").write_text("[time]\nn_slots = 100000000\n")
    (here / "gale.toml").write_text("[wind]\nspeed_m_s = 800.0\n")
    (here / "w5.toml").write_text("[[uav_loss]]\nuav = 5\nat_s = 10.0\n")
    plan = json.loads((here / "p.json").read_text())
    plan["metrics"]["objective"] = 1.0
    (here / "metrics.json").write_text(json.dumps(plan))
    plan = json.loads((here / "p.json").read_text())
    plan["trajectory"]["pos_m"][0][3][0] = 1e7
    (here / "far.json").write_text(json.dumps(plan))
    line = _refused(capsys, here, command.split())
    assert line.startswith(expected), line


@pytest.mark.skipif(ROOT, reason="root writes in a read-only directory; /proc covers the unwritable case")
def test_read_only_directory_and_file(here, capsys):
    ro = here / "ro"
    ro.mkdir()
    (ro / "p.json").write_text("{}")
    (here / "ro.json").write_text("{}")
    (here / "ro.json").chmod(0o444)
    ro.chmod(0o555)
    try:
        assert _refused(capsys, here, ["plan", "-o", "ro/p.json"]).startswith(
            "--output: ro/p.json: directory ro is not writable")
        assert _refused(capsys, here, ["compare", "--out", "ro"]).startswith("--out: ro: directory ro is not writable")
        assert _refused(capsys, here, ["scenario", "init", "--force", "ro.json"]).startswith(
            "ro.json: exists and is read-only")
    finally:
        ro.chmod(0o755)


def test_dangling_symlink_is_refused(here, capsys):
    (here / "link.toml").symlink_to("/nonexistent/d/s.toml")
    assert _refused(capsys, here, ["scenario", "init", "--force", "link.toml"]) == "link.toml: is a dangling symbolic link"


def test_the_checks_write_nothing_when_they_pass(here, capsys):
    """A passing check leaves no probe file behind (the directory listing is unchanged)."""
    from mecflight.outputs import check_output_dir, check_output_file

    before = _tree(here)
    assert check_output_file("new.json") == Path("new.json")
    assert check_output_dir("adir") == Path("adir") and check_output_dir("new_dir") == Path("new_dir")
    assert _tree(here) == before


# ------------------------------------------------------------------ every parser

def _parsers(parser: argparse.ArgumentParser, path: list[str]):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, [*path, name])


def test_every_parser_refuses_abbreviations():
    seen = [" ".join(p) for p, parser in _parsers(build_parser(), []) if not parser.allow_abbrev]
    everything = [" ".join(p) for p, _ in _parsers(build_parser(), [])]
    assert seen == everything
    assert {"plan", "fly", "compare", "sweep", "pareto", "sitl", "view", "evaluate", "scenario init"} <= set(everything)


def test_every_long_option_abbreviated_is_refused(here, capsys):
    """Each subcommand's long options, one letter short: refused by name, never taken for the option."""
    positional = {"sweep": ["uavs"], "view": ["p.json"], "evaluate": ["p.json"]}
    checked = 0
    for path, parser in _parsers(build_parser(), []):
        if any(isinstance(a, argparse._SubParsersAction) for a in parser._actions):
            continue
        longs = {s for a in parser._actions for s in a.option_strings if s.startswith("--")}
        for flag in sorted(longs - {"--help"}):
            short = flag[:-1]
            if short in longs or len(short) < 3:
                continue
            line = _refused(capsys, here, [*path, *positional.get(path[0], []), short, "1"])
            assert line.startswith(f"{short}: unrecognized option of `mecflight {' '.join(path)}`"), line
            checked += 1
    assert checked > 40


# ------------------------------------------------------------------ the Python API says the same

@pytest.mark.parametrize("seed, problem", [(-1, "must be at least 0"), (1.5, "expected a whole number"),
                                           (True, "expected a whole number"), ("3", "expected a whole number")])
def test_library_seed_is_an_input_error(seed, problem):
    with pytest.raises(InputError) as info:
        mecflight.plan(None, "local", seed)
    assert info.value.source == "seed" and info.value.problem == problem


def test_library_jobs_check_outputs_and_seeds_before_work(tmp_path, plan_json):
    before = _tree(tmp_path)
    with pytest.raises(InputError) as info:
        mecflight.fly(str(plan_json), speedup="max", out_dir="/proc/nope")
    assert (info.value.source, info.value.key) == ("out_dir", "/proc/nope")
    with pytest.raises(InputError) as info:
        mecflight.fly(None, method="local", seed=-1, speedup="max", out_dir=tmp_path / "f")
    assert info.value.source == "seed"
    with pytest.raises(InputError) as info:
        mecflight.fly(str(plan_json), speedup="max", out_dir=tmp_path / "f", rerun="save:/nonexistent/d/x.rrd")
    assert info.value.source == "rerun"
    with pytest.raises(InputError) as info:
        mecflight.compare(None, seeds=1, out="/proc/nope", methods="local", workers=1)
    assert info.value.source == "out_dir"
    with pytest.raises(InputError) as info:
        mecflight.pareto(None, points=2, out=tmp_path / "front", seed=-1, workers=1)
    assert info.value.source == "seed"
    assert _tree(tmp_path) == before


# ------------------------------------------------------------------ as a user runs it

@pytest.mark.parametrize("argv, expected", [
    (["plan", "s.toml", "--seed", "-1", "-o", "p2.json"], "--seed: -1: must be at least 0"),
    (["fly", "p.json", "--speedup", "0", "--out", "f"], "--speedup: 0.0: must be a number in (0, 1000] or max"),
])
def test_console_run_is_one_line_exit_2(here, argv, expected):
    before = _tree(here)
    proc = subprocess.run([sys.executable, "-m", "mecflight", *argv], capture_output=True, text=True, timeout=120,
                          cwd=here)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [proc.stderr.strip()] and proc.stderr.startswith(expected), proc.stderr
    assert _tree(here) == before


def test_a_connect_host_that_does_not_resolve_is_refused_before_out(here, capsys, monkeypatch):
    import socket

    def no_such_name(host, *args, **kwargs):  # no lookup leaves the machine: the resolver's answer, stubbed
        if host == "uav0.example":
            raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")
        return real(host, *args, **kwargs)

    real = socket.getaddrinfo
    monkeypatch.setattr(socket, "getaddrinfo", no_such_name)
    argv = "fly p.json --connect udpin://uav0.example:24540 udpin://127.0.0.1:24541 --out f".split()
    line = _refused(capsys, here, argv)
    assert line == "--connect: udpin://uav0.example:24540: cannot resolve uav0.example: Name or service not known"
