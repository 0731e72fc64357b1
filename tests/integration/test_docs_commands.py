"""Every shell command shown in README.md and docs/*.md runs, as written or scaled down, and does what it says.

The commands are read from the ```sh / ```bash / ```console blocks (``$ `` lines
in console blocks). ``RUNS`` says how each one is run: as written, or scaled
down (fewer seeds, a short scenario) with the change spelled out, and what its
output must show (the exit code, lines it prints, the files it writes and what
they hold). A documented command missing from ``RUNS`` fails
:func:`test_every_documented_command_is_covered`, so new docs cannot go
untested; a ``RUNS`` entry no document shows fails too.

Each command runs in a fresh directory holding ``scenario.toml`` (a 10-slot
scenario of 2 s slots at 20 m, so a flight takes about a minute of mission
time), ``plan.json`` (its JTORATC plan), ``docs/figures/`` and a link to the
repository's ``tools/``, with the installed ``mecflight`` on PATH. A command
that binds loopback ports gets them from the ``port_offset`` allocator:
``$PORT`` in a script is an offset no other test uses.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pytest

# spread: each command is long and the shared template (one plan) is cheap, so the commands run on every xdist
# worker (tests/conftest.py would keep a module with module-scoped fixtures on one)
pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.spread]

REPO = Path(__file__).resolve().parents[2]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
SHORT_SCENARIO = "[time]\nhorizon_s = 20.0\nn_slots = 10\n\n[uav]\naltitude_m = 20.0\nspeed_min_m_s = 5.0\n"
METHODS = ("jtoratc", "rojratc", "nojratc", "mojratc", "erjotc", "joract", "jorapt", "local")

# The README's setup halves: CI (.ci/run) has just run `pip install '.[test]'` in this environment.
_README_INSTALL = re.compile(r"^pip install (\.|'\.\[test\]') && ")


def documented_commands(text: str) -> list[str]:
    """Shell commands of the sh/bash/console blocks of a markdown text; ``for … done`` loops are one command."""
    commands: list[str] = []
    in_block = console = False
    loop: list[str] = []
    for line in text.splitlines():
        fence = re.match(r"^```(\w*)", line)
        if fence:
            if in_block:
                in_block = False
            else:
                in_block = fence.group(1) in ("sh", "bash", "shell", "console")
                console = fence.group(1) == "console"
            continue
        if not in_block:
            continue
        if console:
            if not line.startswith("$ "):
                continue  # output shown in the block
            line = line[2:]
        code = _strip_comment(line).strip()
        if not code:
            continue
        if loop or code.startswith("for "):
            loop.append(code)
            if code == "done":
                commands.append("; ".join(loop).replace("do;", "do"))
                loop = []
            continue
        commands.append(" ".join(code.split()))
    return commands


def _strip_comment(line: str) -> str:
    """The line without a trailing ``# comment`` (no documented command quotes a ``#``)."""
    m = re.search(r"(^|\s)#", line)
    return line[: m.start()] if m else line


Check = Callable[[Path, str], None]  # (the command's directory, its stdout + stderr) -> asserts


@dataclass(frozen=True)
class Run:
    """How a documented command is run (``script``, bash) and what it must do: exit ``code``, print every line of
    ``says`` (substrings of stdout + stderr), write every file of ``writes``, pass each of ``checks``."""

    script: str
    code: int = 0
    says: tuple[str, ...] = ()
    writes: tuple[str, ...] = ()
    checks: tuple[Check, ...] = ()
    timeout_s: float = 240.0
    until_line: str | None = None  # a long-running server: SIGINT once this appears on stdout/stderr


# ---------------------------------------------------------------------------- what the outputs hold

def _flew(out: str, *, speedup: float | str, slots: int = 10, backend: str = "pymavlink", personality: str = "px4",
          method: str = "jtoratc") -> Check:
    """``out/report.json`` is a whole flight of ``slots`` slots: every UAV landed, nothing lost, as asked."""
    def check(work: Path, output: str) -> None:
        report = json.loads((work / out / "report.json").read_text())
        assert report["schema"] == "mecflight.flight/1" and report["error"] is None and not report["interrupted"]
        assert (report["speedup"], report["backend"], report["method"]) == (speedup, backend, method)
        assert report["clock"]["kind"] == ("virtual" if speedup == "max" else "wall")
        for u in report["uavs"]:
            assert u["autopilot"] == personality and u["landed"] and not u["lost"], u
            assert u["slots_tracked"] == slots and (work / out / u["tlog"]).stat().st_size > 0
        assert report["jobs"]["lost"] == 0 and report["jobs"]["total"] > 0
        assert f"wrote {out}/report.json" in output and f"wrote {out}/jobs.csv" in output
        assert re.search(r"│\s+0 │\s+" + personality + r" │", output), "no flight table"
    return check


def _rows(path: str, n: int, **equal: str) -> Check:
    """The CSV ``path`` has ``n`` rows, every metric a number, and the columns of ``equal`` hold those values."""
    def check(work: Path, output: str) -> None:
        with (work / path).open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == n, rows
        for r in rows:
            for k, v in equal.items():
                assert float(r[k]) == float(v), (k, r)
            for k in ("objective", "delay_s", "uav_energy_j"):
                assert float(r[k]) > 0, r
    return check


def _methods(path: str) -> Check:
    def check(work: Path, output: str) -> None:
        with (work / path).open(newline="") as fh:
            assert sorted(r["method"] for r in csv.DictReader(fh)) == sorted(METHODS)
    return check


def _images(*paths: str) -> Check:
    """PNG and SVG files that are what they say (a figure, not an empty file)."""
    def check(work: Path, output: str) -> None:
        for rel in paths:
            data = (work / rel).read_bytes()
            if rel.endswith(".png"):
                assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 10_000, rel
            else:
                assert b"<svg" in data[:1000], rel
    return check


def _front(name: str) -> Check:
    """``fronts/NAME``: a front of plans of that method, each a plan file, and the summary agreeing with it."""
    def check(work: Path, output: str) -> None:
        from planner.plan import read_plan

        d = work / "fronts" / name
        with (d / "pareto.csv").open(newline="") as fh:
            front = list(csv.DictReader(fh))
        summary = json.loads((d / "pareto.json").read_text())
        assert front and summary["front"] == len(front)
        for row in front:
            plan = read_plan(work / row["plan"])  # relative to where the command ran
            assert plan.method == name and plan.scenario.time.n_slots == 20
        _images(f"fronts/{name}/pareto.png", f"fronts/{name}/pareto.svg")(work, output)
    return check


def _recording(path: str, *entities: str) -> Check:
    """A rerun recording holding these entities."""
    def check(work: Path, output: str) -> None:
        from tests.support.rrd import read_rrd

        held = read_rrd(work / path)
        for e in entities:
            assert e in held, (e, sorted(held)[:20])
    return check


def _plan(path: str, n_slots: int, method: str = "jtoratc") -> Check:
    def check(work: Path, output: str) -> None:
        from planner.plan import read_plan

        plan = read_plan(work / path)
        assert plan.method == method and plan.scenario.time.n_slots == n_slots
        assert f"wrote {path}" in output
    return check


def _bridge_streams(work: Path, output: str) -> None:
    """bench_bridge's figures: a rate and a p99 for the bridge's 2 streams and MAVSDK's two."""
    data = json.loads((work / "bench.json").read_text())
    assert [r["stream"] for r in data["streams"]] == ["bridge uav0", "bridge uav1", "MAVSDK offboard (our calls)",
                                                      "MAVSDK own 20 Hz resend"]
    for r in data["streams"]:
        assert r["n"] > 0 and r["rate_hz"] > 0 and r["jitter_p99_ms"] is not None, r
    assert data["speedup"] == 4.0 and data["streams"][0]["rate_hz"] > 100  # 50 Hz of mission time at x4: 200 Hz
    assert "bridge worst p99" in output


def _virtual_bench(work: Path, output: str) -> None:
    data = json.loads((work / "bench.json").read_text())
    text = json.dumps(data)
    assert '"ok": true' in text and '"ok": false' not in text, text[:2000]


def _paper(work: Path, output: str) -> None:
    from planner.scenario import Scenario, load_scenario

    assert load_scenario(work / "paper.toml") == Scenario.paper()


def _same_files(a: str, b: str) -> Check:
    def check(work: Path, output: str) -> None:
        assert (work / a).read_bytes() == (work / b).read_bytes(), (a, b)
    return check


# Without a display the native viewer is refused with the documented one-line error (exit 2), before anything
# is logged; a viewer already listening on the default port (one a user started) takes the plan instead.
NO_DISPLAY = ("--rerun: spawn: no display for the native viewer (DISPLAY and WAYLAND_DISPLAY are unset); "
              "use --rerun serve or --rerun save:PATH.rrd")


def _front_recording(work: Path, output: str) -> None:
    """front.rrd holds the front's plans, one per row of pareto.csv, on the front_point timeline."""
    from tests.support.rrd import read_rrd

    held = read_rrd(work / "front.rrd")
    with (work / "fronts" / "jtoratc" / "pareto.csv").open(newline="") as fh:
        n = len(list(csv.DictReader(fh)))
    assert n > 0 and f"logged fronts/jtoratc/pareto.csv: {n} front plans on the front_point timeline" in output
    for entity in ("front/points", "front/selected", "metrics/delay_s"):
        assert list(held[entity].times["front_point"]) == list(range(n)), entity


def _view_spawn(work: Path, output: str) -> None:
    assert output.strip() == NO_DISPLAY, output


VIEW_SPAWN = Run("mecflight view plan.json", code=2, checks=(_view_spawn,))
VIEW_SPAWN_TO_A_RUNNING_VIEWER = Run("mecflight view plan.json", says=(
    "rerun: streaming to the viewer already on 127.0.0.1:", "logged plan.json: jtoratc"))


def _resumed(out: str) -> Check:
    """``out``'s controller was SIGKILLed and resumed: both landed, one terminal row per task, a resume block."""
    def check(work: Path, output: str) -> None:
        report = json.loads((work / out / "report.json").read_text())
        run = json.loads((work / out / "run.json").read_text())
        assert run["finished"] and len(run["segments"]) == 2, run
        assert all(u["landed"] and not u["lost"] for u in report["uavs"]), report["uavs"]
        assert report["resume"]["segment"] == 1 and report["resume"]["gap_s"] > 0, report["resume"]
        rows = list(csv.DictReader((work / out / "jobs.csv").read_text().splitlines()))
        assert len(rows) == len({r["task_id"] for r in rows}) == report["jobs"]["total"] > 0
        assert {r["state"] for r in rows} <= {"done_local", "done_uav", "missed_deadline"}
    return check


# docs/reliability.md, Resume: `fly --connect` on a background SITL, SIGKILLed after slot 0, then the documented
# line (the vehicles hold in AUTO.LOITER through the gap and are taken back, and land)
_KILLED_FLY = ("mecflight fly plan.json --speedup 10 --connect udpin://127.0.0.1:$((14540 + PORT)) "
               "udpin://127.0.0.1:$((14541 + PORT)) --out f 2>fly.log >/dev/null & fly=$!; "
               "for i in $(seq 1200); do grep -q 'mission — slot 0' fly.log && break; sleep 0.1; done; "
               "sleep 0.3; kill -KILL $fly; wait $fly; ")


def _with_background_sitl(fly: str) -> str:
    # `mecflight sitl --speedup 10 &` then the fly line, as docs/flying.md shows them (at the allocator's ports);
    # the SITL is stopped after.
    return ("mecflight sitl --speedup 10 --port-offset $PORT & sitl=$!; trap 'kill -INT $sitl; wait $sitl' EXIT; "
            "sleep 1; " + fly)


_SMALL_SWEEPS = ("small() { case $1 in uavs) echo 2;; cpu) echo 1000;; intensity) echo 100;; "
                 "task-size) echo 1;; users) echo 4;; esac; }; ")
_SWEEP_VALUES = {"uavs": "2", "cpu": "1000", "intensity": "100", "task-size": "1", "users": "4"}

# A front on a short scenario: `front NAME` runs `mecflight pareto` for that method into fronts/NAME
# (20 slots: JORAPT's racetrack does not fit in the 10 of scenario.toml).
_SMALL_FRONT = ("printf '[time]\\nhorizon_s = 80.0\\nn_slots = 20\\n' > front.toml; "
                "front() { mecflight pareto front.toml --method $1 --points 3 --objectives delay,bits "
                "--workers 1 --out fronts/$1; }; ")
# Command lines (one per argument) of `mecflight` in one interpreter, for inputs a documented command only reads
# (each interpreter start with its imports is about 2.5 s of CPU); `fronts M…` makes _SMALL_FRONT's fronts so
_IN_ONE_INTERPRETER = ("python -c 'import sys; from mecflight.cli import main; "
                       "sys.exit(max(main(a.split()) for a in sys.argv[1:]))'")
_FRONTS_IN_ONE = ("fronts() { local a=(); for m in \"$@\"; do a+=(\"pareto front.toml --method $m --points 3 "
                  "--objectives delay,bits --workers 1 --out fronts/$m\"); done; "
                  + _IN_ONE_INTERPRETER + " \"${a[@]}\"; }; ")
_FRONT_FILES = ("pareto.csv", "points.csv", "pareto.json", "pareto.png", "pareto.svg")
_FRONTS = ("jtoratc", "joract", "jorapt", "erjotc")

# docs/flying.md's example world, as the page shows it (its times need a 40 s horizon: its run writes one).
_WORLD_TOML = re.search(r"`world\.toml`:\n\n```toml\n(.*?)```", (REPO / "docs" / "flying.md").read_text(encoding="utf-8"),
                        re.S).group(1)

_BREEZE_TOML = re.search(r"`breeze\.toml`:\n\n```toml\n(.*?)```",
                         (REPO / "docs" / "flying.md").read_text(encoding="utf-8"), re.S).group(1)

_NOFLY_COPY = f"mkdir -p examples && cp '{REPO / 'examples' / 'nofly.toml'}' examples/ && "


def _keeps_out(path: str) -> Check:
    """The plan has the example's two zones and keeps every slot chord their margin away."""
    def check(work: Path, output: str) -> None:
        from planner.keepout import trajectory_clearance
        from planner.plan import read_plan

        plan = read_plan(work / path)
        assert len(plan.scenario.no_fly) == 2
        clear = trajectory_clearance(plan.scenario.no_fly, plan.decisions.pos_m)
        assert clear is not None and clear.shortfall_m <= 1e-3, clear
    return check


def _evaluated_clear(work: Path, output: str) -> None:
    """evaluate's clearance line: the minimum is at least the margin."""
    m = re.search(r"no-fly clearance: min (-?[\d.]+) m \(margin ([\d.]+) m\)", output)
    assert m is not None, output
    assert float(m.group(1)) >= float(m.group(2)), m.group(0)


def _mission_inside_fence(out: str) -> Check:
    """Every vehicle passed its last slot boundary and no fence breach was reported."""
    def check(work: Path, output: str) -> None:
        report = json.loads((work / out / "report.json").read_text())
        assert report["mission"]["lateness_p95_s"] <= 1.0
        for u, m in zip(report["uavs"], report["mission"]["uavs"]):
            events = [e["event"] for e in u["events"]]
            assert m["items"]["fence"] == 9 and not any("eofence" in e for e in events), events
            assert any("slot boundary: 49 passed" in e for e in events), events
    return check


RUNS: dict[str, Run | str] = {
    # README: the main job and the tests (the second is what CI runs: not again from inside the suite).
    "pip install . && mecflight fly --speedup 10 --out out":  # scaled: the short scenario
        Run("mecflight fly scenario.toml --speedup 10 --sitl-port-offset $PORT --out out",
            says=("flying on the built-in SITL (px4) at x10", "landed"),
            writes=("out/report.json", "out/jobs.csv", "out/uav0.tlog"), checks=(_flew("out", speedup=10.0),)),
    "pip install '.[test]' && python -m pytest": "run by .ci/run (test_ci_runs_the_readme_test_command)",
    # docs/flying.md
    "mecflight fly":  # scaled: virtual time instead of real time (the default scenario, 50 slots)
        Run("mecflight fly --speedup max", says=("in virtual time",),
            checks=(_flew("flight", speedup="max", slots=50),)),
    "mecflight fly scenario.toml --method jtoratc":  # scaled: virtual time
        Run("mecflight fly scenario.toml --method jtoratc --speedup max", checks=(_flew("flight", speedup="max"),)),
    "mecflight fly plan.json --speedup 10 --out run1":
        Run("mecflight fly plan.json --speedup 10 --sitl-port-offset $PORT --out run1", says=("at x10",),
            checks=(_flew("run1", speedup=10.0),)),
    "mecflight fly plan.json --backend mavsdk":  # MAVSDK flies on the wall clock only: at x10
        Run("mecflight fly plan.json --backend mavsdk --speedup 10 --sitl-port-offset $PORT",
            checks=(_flew("flight", speedup=10.0, backend="mavsdk"),)),
    "mecflight fly plan.json --personality ardupilot":  # scaled: virtual time
        Run("mecflight fly plan.json --personality ardupilot --speedup max",
            says=("flying on the built-in SITL (ardupilot) in virtual time",),
            checks=(_flew("flight", speedup="max", personality="ardupilot"),)),
    "mecflight fly plan.json --speedup max --out run2":
        Run("mecflight fly plan.json --speedup max --out run2", checks=(_flew("run2", speedup="max"),)),
    # exit 1: the world loses UAV 1, so not every vehicle lands (the survivor does; no task is lost)
    "mecflight fly scenario.toml --world world.toml --speedup max --out worldrun":
        Run(f"cat > world.toml <<'EOF'\n{_WORLD_TOML}EOF\n"
            "printf '[time]\\nhorizon_s = 40.0\\nn_slots = 20\\n' > scenario.toml; "  # the page's times need 40 s
            "mecflight fly scenario.toml --world world.toml --speedup max --out worldrun && exit 9; "
            "python -c \"import json; d = json.load(open('worldrun/report.json')); "
            "assert d['world']['uav_loss'][0]['silenced_s'] == 12.0 and d['jobs']['lost'] == 0 "
            "and d['uavs'][0]['landed'], d['world']; exit(1)\"",
            code=1, writes=("worldrun/report.json", "worldrun/jobs.csv")),
    "mecflight fly scenario.toml --world breeze.toml --speedup max --out breezerun":
        Run(f"cat > breeze.toml <<'EOF'\n{_BREEZE_TOML}EOF\n"
            "mecflight fly scenario.toml --world breeze.toml --speedup max --out breezerun && "
            "python -c \"import json; w = json.load(open('breezerun/report.json'))['weather']['uavs']; "
            "assert w[0]['tracking_true_max_m'] > 15 and w[1]['tracking_true_rms_m'] < 2.5 "
            "and all(r['wind_mean_m_s'] > 5 for r in w), w\"",
            writes=("breezerun/report.json", "breezerun/jobs.csv")),
    "python tools/bench_virtual.py":  # scaled: the default mission at max only, 2 UAVs
        Run("python tools/bench_virtual.py --no-realtime --vehicles 2 --json bench.json",
            says=("--speedup max :", "2 UAVs:"), checks=(_virtual_bench,)),
    "mecflight sitl --speedup 10 &": "run with the --connect line after it",
    "mecflight sitl --speedup 10 --param COM_OBL_RC_ACT=4 &":  # docs/sitl.md, Failsafes
        "run by tests/integration/test_sitl_failsafes.py::test_sigkilled_fly_leaves_vehicles_that_land_by_themselves",
    "mecflight fly plan.json --speedup 10 --connect udpin://127.0.0.1:14540 udpin://127.0.0.1:14541":
        Run(_with_background_sitl("mecflight fly plan.json --speedup 10 --connect udpin://127.0.0.1:$((14540 + PORT)) "
                                  "udpin://127.0.0.1:$((14541 + PORT))"),
            says=("flying on udpin://127.0.0.1:", "at x10"), checks=(_flew("flight", speedup=10.0),)),
    "mecflight fly --resume f":
        Run(_with_background_sitl(_KILLED_FLY + "mecflight fly --resume f"),
            says=("f's vehicles (resuming)", "found — armed, AUTO.LOITER", "resumed — the timeline goes on"),
            writes=("f/report.json", "f/jobs.csv", "f/uav0.resume1.tlog"), checks=(_resumed("f"),)),
    "mecflight fly --resume f --relaunch":
        "run by tests/integration/test_fly_resume_relaunch.py::test_a_vehicle_that_landed_in_the_gap",
    "python tools/bench_bridge.py": "the same program as the --duration line (a 60 s benchmark)",
    # scaled: 2 s, 2 vehicles at 5 m and x4 (the bench waits 10 wall s for the first heartbeat at any speed-up),
    # the allocator's ports (the clients on 4 ports of the offset's 40 the SITL leaves free)
    "python tools/bench_bridge.py --duration 10":
        Run("python tools/bench_bridge.py --duration 2 --vehicles 2 --speedup 4 --altitude 5 --port-offset $PORT "
            "--client-base $((14560 + PORT)) --json bench.json", checks=(_bridge_streams,)),
    # docs/sitl.md, Benchmark (scaled: 3 vehicles, a short window; on a loaded machine a point may fall behind)
    # docs/flying.md, Setpoints (scaled: 2 runs)
    "python tools/bench_setpoints.py":
        Run("python tools/bench_setpoints.py --runs 2", says=("generate_setpoints, default mission: best", "best/target")),
    "python tools/bench_fleetstep.py":
        Run("python tools/bench_fleetstep.py --vehicles 3 --seconds 0.2",
            says=("3 vehicles still air", "3 vehicles weather", "us/vehicle-step", "% of one core")),
    "python tools/bench_sitl.py --vehicles 200 --speedup 1 --weather":
        Run("python tools/bench_sitl.py --vehicles 3 --speedup 1 --quick --weather --port-offset $PORT",
            says=("weather and GPS errors on", "3 vehicles x1")),
    # docs/results.md (scaled: one seed; each sweep at one small value; --workers 1, serial in the command's process:
    # a pool per command adds interpreter starts, and tests/unit/test_experiments.py checks the pool's CSV)
    "mecflight scenario init --paper paper.toml":
        Run("mecflight scenario init --paper paper.toml --force", says=("wrote the paper's exact scenario",),
            writes=("paper.toml",), checks=(_paper,)),
    "mecflight compare paper.toml --seeds 10 --out results":  # scaled: the short scenario, one seed
        Run("mecflight compare scenario.toml --seeds 1 --out results", says=("8 cells run", "wrote results/compare.csv"),
            checks=(_rows("results/compare.csv", 8, seed="0"), _methods("results/compare.csv"))),
    "for s in uavs cpu intensity task-size users; do mecflight sweep $s paper.toml --seeds 10 --out results; done":
        Run(_SMALL_SWEEPS + "for s in uavs cpu intensity task-size users; do "
            "mecflight sweep $s scenario.toml --seeds 1 --values $(small $s) --workers 1 --out results || exit 1; done",
            says=tuple(f"wrote results/{s}.csv, results/{s}.png, results/{s}.svg" for s in _SWEEP_VALUES),
            checks=tuple(_rows(f"results/{s}.csv", 8, value=v) for s, v in _SWEEP_VALUES.items())
            + (_images(*(f"results/{s}.{e}" for s in _SWEEP_VALUES for e in ("png", "svg"))),), timeout_s=400.0),
    "cp results/*.png docs/figures/":
        Run("mkdir -p results && " + _IN_ONE_INTERPRETER + " 'compare scenario.toml --seeds 1 --workers 1 --out "
            "results' 'sweep users scenario.toml --seeds 1 --values 4 --workers 1 --out results' >/dev/null && "
            "cp results/*.png docs/figures/", checks=(_images("docs/figures/users.png"),
                                                      _same_files("results/users.png", "docs/figures/users.png"))),
    # docs/results.md, "Pareto fronts" (scaled: a 20-slot scenario, 3 points over two objectives)
    "mecflight pareto --points 16 --out fronts/jtoratc":
        Run(_SMALL_FRONT + "front jtoratc", says=("dominated filtered", "hypervolume"),
            writes=tuple(f"fronts/jtoratc/{f}" for f in _FRONT_FILES), checks=(_front("jtoratc"),)),
    "for m in joract jorapt erjotc; do mecflight pareto --method $m --points 16 --out fronts/$m; done":
        Run("for m in joract jorapt erjotc; do " + _SMALL_FRONT + "front $m || exit 1; done",
            writes=tuple(f"fronts/{m}/{f}" for m in _FRONTS[1:] for f in _FRONT_FILES),
            checks=tuple(_front(m) for m in _FRONTS[1:])),
    "python tools/compare_fronts.py fronts/jtoratc fronts/joract fronts/jorapt fronts/erjotc "
    "--figure docs/figures/pareto.png":
        Run(_SMALL_FRONT + _FRONTS_IN_ONE + "fronts jtoratc joract jorapt erjotc >/dev/null || exit 1; "
            "python tools/compare_fronts.py fronts/jtoratc fronts/joract fronts/jorapt fronts/erjotc "
            "--figure docs/figures/pareto.png",
            says=("| method | points | front | hypervolume |", *(f"| {m} | 3 |" for m in _FRONTS),
                  "wrote docs/figures/pareto.png and docs/figures/pareto.svg"),
            checks=(_images("docs/figures/pareto.png", "docs/figures/pareto.svg"),)),
    "mecflight view fronts/jtoratc/pareto.csv --rerun save:front.rrd":
        Run(_SMALL_FRONT + "front jtoratc >/dev/null && mecflight view fronts/jtoratc/pareto.csv --rerun save:front.rrd",
            says=("rerun: recording to front.rrd",), checks=(_front_recording,)),
    "python tools/bench_pareto.py":  # scaled: 2 points
        Run("python tools/bench_pareto.py --points 2", says=("workers 1:", "workers 2:", "same points: yes")),
    # docs/visualisation.md
    "mecflight plan -o plan.json":  # the default scenario (50 slots), over the directory's short plan
        Run("mecflight plan -o plan.json", says=("jtoratc plan, seed 0",), checks=(_plan("plan.json", 50),)),
    "mecflight view plan.json": VIEW_SPAWN,
    "mecflight view plan.json --rerun serve": Run("mecflight view plan.json --rerun serve", until_line="serving",
                                                  says=("serving",)),
    "mecflight view plan.json --rerun save:plan.rrd":
        Run("mecflight view plan.json --rerun save:plan.rrd",
            says=("rerun: recording to plan.rrd", "logged plan.json: jtoratc, 2 UAVs, 8 users, 10 slots -> save:plan.rrd"),
            checks=(_recording("plan.rrd", "world/uav/0/plan", "world/uav/1/plan"),)),
    # docs/flying.md, Missions
    "mecflight export plan.json --format qgc-plan --out missions":
        Run("mecflight export plan.json --format qgc-plan --out missions",
            writes=("missions/uav1.plan", "missions/uav2.plan")),
    "mecflight export plan.json --format wpl --out missions":
        Run("mecflight export plan.json --format wpl --out missions",
            writes=("missions/uav1.waypoints", "missions/uav1.fence.waypoints", "missions/uav2.rally.waypoints")),
    "mecflight fly plan.json --mode mission --speedup max --out mission":
        Run("mecflight fly plan.json --mode mission --speedup max --out mission && "
            "python -c \"import json; m = json.load(open('mission/report.json'))['mission']; "
            "assert m['lateness_p95_s'] <= 1.0 and len(m['uavs'][0]['lateness_s']) == 10, m\"",
            writes=("mission/report.json", "mission/jobs.csv")),
    "mecflight fly plan.json --mode mission --speedup 10 --compare run2/report.json --out mission10":  # scaled: virtual
        Run("mecflight fly plan.json --speedup max --out run2 >/dev/null && "
            "mecflight fly plan.json --mode mission --speedup max --compare run2/report.json --out mission10 && "
            "python -c \"import json; c = json.load(open('mission10/report.json'))['mission']['comparison']; "
            "assert abs(c['objective_vs_offboard']) <= 0.02, c\"",
            writes=("mission10/report.json",)),
    # docs/flying.md, Missions, "No-fly zones" (the repository's examples/nofly.toml, copied in)
    "mecflight plan examples/nofly.toml -o nofly.json":
        Run(_NOFLY_COPY + "mecflight plan examples/nofly.toml -o nofly.json", says=("jtoratc plan, seed 0 (converged)",),
            checks=(_plan("nofly.json", 50), _keeps_out("nofly.json"))),
    "mecflight evaluate nofly.json":
        Run(_NOFLY_COPY + "mecflight plan examples/nofly.toml -o nofly.json >/dev/null && mecflight evaluate nofly.json",
            says=("0 violations", "no-fly clearance: min"), checks=(_evaluated_clear,)),
    "mecflight fly nofly.json --mode mission --speedup max --out nofly-mission":
        Run(_NOFLY_COPY + "mecflight plan examples/nofly.toml -o nofly.json >/dev/null && "
            "mecflight fly nofly.json --mode mission --speedup max --out nofly-mission",
            says=("mission: lateness at slot boundaries",),
            checks=(_flew("nofly-mission", speedup="max", slots=50), _mission_inside_fence("nofly-mission"))),
}


def _all_documented() -> list[str]:
    seen: list[str] = []
    for path in DOCS:
        for command in documented_commands(path.read_text(encoding="utf-8")):
            if command not in seen:
                seen.append(command)
    return seen


def test_extraction_reads_blocks_comments_and_loops():
    text = ("```sh\nmecflight fly   --out x   # a comment\n\n# only a comment\nfor s in a b; do\n"
            "    mecflight sweep $s --out r   # each\ndone\n```\n```python\nnot_shell()\n```\n"
            "```console\n$ mecflight plan -o p.json\nsome output\n```\n")
    assert documented_commands(text) == ["mecflight fly --out x", "for s in a b; do mecflight sweep $s --out r; done",
                                         "mecflight plan -o p.json"]


def test_every_documented_command_is_covered():
    documented = _all_documented()
    assert documented, "no commands found in the docs"
    missing = [c for c in documented if c not in RUNS]
    stale = [c for c in RUNS if c not in documented]
    assert not missing, f"documented but not run by this test: {missing}"
    assert not stale, f"run by this test but no longer documented: {stale}"


def test_ci_runs_the_readme_test_command():
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8")
    assert "\npip install '.[test]' && python -m pytest\n" in ci


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    """What every command's directory starts with: scenario.toml, plan.json (its JTORATC plan), docs/figures/."""
    from planner.plan import write_plan
    from planner.scenario import load_scenario

    from mecflight.planning import plan as plan_mission

    work = tmp_path_factory.mktemp("docs")
    (work / "scenario.toml").write_text(SHORT_SCENARIO)
    write_plan(plan_mission(load_scenario(work / "scenario.toml"), "jtoratc", 0), work / "plan.json")
    (work / "docs" / "figures").mkdir(parents=True)
    return work


def _bin_dir() -> str:
    return str(Path(sys.executable).parent)


def _param(command: str, run: Run):
    # A viewer served on rerun's default port would change what `view` does: those commands share one xdist worker
    # with the other tests that serve or look there. A flight on the wall clock (a speed-up, not max) waits most
    # of its time: it runs with the other wall-clock tests (tests/conftest.py).
    viewer = command.startswith("mecflight view plan.json") and "save:" not in command
    if viewer:
        return pytest.param(command, marks=[pytest.mark.xdist_group("rerun_default_port")])
    on_the_wall_clock = re.search(r"mecflight fly .*--speedup \d", run.script) is not None
    return pytest.param(command, marks=[pytest.mark.wallclock] if on_the_wall_clock else [])


@pytest.mark.timeout(900)
@pytest.mark.parametrize("command", [_param(c, r) for c, r in RUNS.items() if isinstance(r, Run)])
def test_documented_command_runs(template, tmp_path, command, port_offset):
    run = RUNS[command]
    assert isinstance(run, Run)
    work = tmp_path / "work"
    shutil.copytree(template, work)
    (work / "tools").symlink_to(REPO / "tools")
    env = {**os.environ, "PATH": _bin_dir() + os.pathsep + os.environ.get("PATH", ""), "MPLBACKEND": "Agg",
           "COLUMNS": "120", "PORT": str(port_offset)}
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    if run is VIEW_SPAWN and _viewer_listening():
        run = VIEW_SPAWN_TO_A_RUNNING_VIEWER
    if run.until_line is not None:
        rc, output = _run_until(run, work, env)
    else:
        proc = subprocess.run(["bash", "-c", run.script], cwd=work, env=env, capture_output=True, text=True,
                              timeout=run.timeout_s, stdin=subprocess.DEVNULL)
        rc, output = proc.returncode, proc.stdout + proc.stderr
    assert rc == run.code, f"{run.script!r} exited {rc}:\n{output[-3000:]}"
    assert "Traceback" not in output, output[-3000:]
    for line in run.says:
        assert line in output, f"{run.script!r} did not say {line!r}:\n{output[-3000:]}"
    for rel in run.writes:
        assert (work / rel).exists(), f"{run.script!r} did not write {rel}"
    for check in run.checks:
        check(work, output)


def _viewer_listening() -> bool:
    from mecflight.viz.sinks import DEFAULT_GRPC_PORT

    try:
        with socket.create_connection(("127.0.0.1", DEFAULT_GRPC_PORT), timeout=0.2):
            return True
    except OSError:
        return False


def _run_until(run: Run, cwd: Path, env: dict) -> tuple[int, str]:
    proc = subprocess.Popen(["bash", "-c", "exec " + run.script], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL)
    seen = ""
    try:
        deadline = time.monotonic() + run.timeout_s
        while run.until_line not in seen:
            assert time.monotonic() < deadline, seen[-2000:]
            line = proc.stdout.readline()
            assert line, f"exited before {run.until_line!r}: {seen[-2000:]}"
            seen += line
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=30)
        return proc.returncode, seen + rest
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def test_every_subcommand_help_shows_its_own_options(capsys, monkeypatch):
    """`mecflight <cmd> --help` exits 0 and lists that subcommand's flags (not the top-level help): through
    ``mecflight.cli.main``, the console script's function, in this process (an interpreter start per subcommand
    would add nothing), and once as a command."""
    from mecflight.cli import build_parser, main

    monkeypatch.setenv("COLUMNS", "200")
    checked = []
    for path, sub in _subparsers(build_parser(), []):
        flags = [s for a in sub._actions for s in a.option_strings if s.startswith("--") and s != "--help"]
        assert main([*path, "--help"]) == 0, path
        out = capsys.readouterr().out
        assert out.startswith(f"usage: mecflight {' '.join(path)}"), (path, out[:200])
        for flag in flags:
            assert flag in out, (path, flag)
        checked.append(" ".join(path))
    assert {"sitl", "fly", "plan", "evaluate", "view", "compare", "sweep", "scenario init"} <= set(checked)
    proc = subprocess.run([sys.executable, "-m", "mecflight", "fly", "--help"], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "COLUMNS": "200"})
    assert proc.returncode == 0 and proc.stdout.startswith("usage: mecflight fly"), proc.stdout[:200] + proc.stderr


def _subparsers(parser, prefix):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                path = [*prefix, name]
                nested = [a for a in sub._actions if isinstance(a, argparse._SubParsersAction)]
                if nested:
                    yield from _subparsers(sub, path)
                else:
                    yield path, sub


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


@pytest.mark.timeout(300)
def test_readme_python_example_runs(tmp_path):
    """The README's "From Python" block, as written, in a fresh interpreter."""
    blocks = _python_blocks((REPO / "README.md").read_text(encoding="utf-8"))
    assert blocks, "README.md shows no Python"
    for code in blocks:
        proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=240,
                              env={**os.environ, "MPLBACKEND": "Agg"})
        assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "plan.json").exists() and (tmp_path / "flight" / "report.json").exists()


def test_the_python_api_is_held():
    import mecflight

    assert set(mecflight.__all__) == {"__version__", "Scenario", "Plan", "InputError", "PlanFailed", "plan", "check_plan",
                                      "load_plan", "compare", "sweep", "pareto", "fly", "FlyOptions", "FlyReport",
                                      "FlightReport", "export_mission", "trial"}
    for name in mecflight.__all__:
        assert getattr(mecflight, name) is not None
    assert callable(mecflight.fly) and callable(mecflight.plan)  # functions, not the submodules of those names
    assert callable(mecflight.pareto)
    with pytest.warns(DeprecationWarning, match="check_plan"):
        assert mecflight.evaluate is mecflight.check_plan  # the old name, one release
