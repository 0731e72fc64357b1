"""`mecflight fly --world`: online tasks, a UAV lost, a link blacked out — in virtual time, deterministic.

20-slot missions in virtual time (the in-process network: no ports, no load sensitivity); the CLI errors run
``mecflight fly`` as a subprocess and check that nothing is written.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

from planner.plan import write_plan
from planner.scenario import Scenario

from mecflight.flying import fly
from mecflight.planning import plan as plan_mission
from mecflight.world import world_from_dict

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

TERMINAL = {"done_local", "done_uav", "missed_deadline"}


def _quiet(line: str) -> None:
    pass


@pytest.fixture(scope="module")
def plan():
    """JTORATC on 20 slots of 2 s with sparse tasks: it offloads to both UAVs, and online worlds differ from it."""
    return plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}, users={"task_probability": 0.5}),
                        "jtoratc", 0)


def _rows(path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_a_lost_uav_goes_silent_its_tasks_end_elsewhere_and_the_survivor_lands(plan, tmp_path):
    world = world_from_dict({"tasks": {"knowledge": "online", "seed": 7}, "uav_loss": [{"uav": 1, "at_s": 15.0}]},
                            source="lost.toml")
    runs = [fly(plan, speedup="max", out_dir=tmp_path / f"run{k}", world=world, say=_quiet) for k in range(2)]
    data = runs[0].data
    survivor, victim = data["uavs"]
    assert survivor["landed"] and not survivor["lost"] and survivor["slots_tracked"] == 20
    assert victim["lost"] and not victim["landed"] and not runs[0].ok
    [gap] = victim["link_gaps"]
    assert gap["gave_up"] and gap["start_s"] == pytest.approx(15.0, abs=0.2)  # its last message: the silence
    assert data["world"]["uav_loss"] == [{"uav": 1, "at_s": 15.0, "silenced_s": 15.0}]
    assert data["world"]["knowledge"] == "online" and data["world"]["tasks"]["unforeseen"] > 0
    rows = _rows(tmp_path / "run0" / "jobs.csv")
    assert data["jobs"]["lost"] == 0 and data["jobs"]["rerouted"] > 0 and len(rows) == data["jobs"]["total"]
    assert {r["state"] for r in rows} <= TERMINAL
    slot_s = plan.scenario.time.slot_s
    for r in rows:  # nothing came back from UAV 1's server after it went down
        if r["where"] == "uav1":
            assert int(r["slot"]) * slot_s + float(r["realized_delay_s"]) <= 15.0 + 1e-9, r
    assert (tmp_path / "run0" / "jobs.csv").read_bytes() == (tmp_path / "run1" / "jobs.csv").read_bytes()


def test_a_blackout_cuts_both_directions_of_one_link_and_the_vehicle_resumes(plan, tmp_path):
    world = world_from_dict({"blackout": [{"uav": 0, "from_s": 10.0, "duration_s": 4.0}]}, source="dark.toml")
    report = fly(plan, speedup="max", out_dir=tmp_path, world=world, say=_quiet)
    data = report.data
    assert report.ok and data["jobs"]["lost"] == 0
    hit, steady = data["uavs"]
    [gap] = hit["link_gaps"]
    assert gap["start_s"] == pytest.approx(10.0, abs=0.3) and gap["duration_s"] == pytest.approx(4.0, abs=0.4)
    assert gap["resumed"] and not gap["gave_up"] and hit["resumes"] == 1 and steady["link_gaps"] == []
    hit_proxy, steady_proxy = data["link"]["proxies"]
    assert hit_proxy["dropped"]["up"] > 0 and hit_proxy["dropped"]["down"] > 0
    assert steady_proxy["dropped"] == {"up": 0, "down": 0}
    assert data["world"]["blackouts"] == [{"uav": 0, "from_s": 10.0, "duration_s": 4.0}]
    assert data["world"]["tasks"]["unforeseen"] == 0  # clairvoyant: the plan's own tasks


def test_a_vehicle_given_up_in_a_blackout_lands_when_its_link_returns(plan, tmp_path):
    """A blackout a little longer than give-up: the work is re-routed at the give-up, and the end action,
    retried, reaches the vehicle once its link is back, so it lands instead of holding until the battery ends."""
    world = world_from_dict({"blackout": [{"uav": 0, "from_s": 10.0, "duration_s": 8.0}]}, source="dark.toml")
    report = fly(plan, speedup="max", out_dir=tmp_path, world=world, give_up_s=6.0, say=_quiet)
    data = report.data
    hit, steady = data["uavs"]
    [gap] = hit["link_gaps"]
    assert gap["gave_up"] and hit["lost"] and data["jobs"]["lost"] == 0 and data["jobs"]["rerouted"] > 0
    assert hit["landed"] and steady["landed"] and not steady["lost"]
    assert any(e["event"] == "landed: after the give-up" for e in hit["events"]), hit["events"]


def test_online_tasks_are_the_worlds_and_clairvoyant_is_todays_flight(plan, tmp_path):
    online = fly(plan, speedup="max", out_dir=tmp_path / "online", say=_quiet,
                 world=world_from_dict({"tasks": {"knowledge": "online", "seed": 5}}, source="online.toml"))
    clairvoyant = fly(plan, speedup="max", out_dir=tmp_path / "clairvoyant", say=_quiet,
                      world=world_from_dict({"tasks": {"knowledge": "clairvoyant"}}, source="c.toml"))
    plain = fly(plan, speedup="max", out_dir=tmp_path / "plain", say=_quiet)
    assert online.ok and clairvoyant.ok and plain.ok
    assert (tmp_path / "clairvoyant" / "jobs.csv").read_bytes() == (tmp_path / "plain" / "jobs.csv").read_bytes()
    assert "world" not in plain.data and clairvoyant.data["world"]["knowledge"] == "clairvoyant"
    rows = _rows(tmp_path / "online" / "jobs.csv")
    planned = {(int(r["slot"]), int(r["user"])): float(r["bits"]) for r in _rows(tmp_path / "plain" / "jobs.csv")}
    true = {(int(r["slot"]), int(r["user"])): float(r["bits"]) for r in rows}
    assert true != planned and set(true) != set(planned)
    assert online.data["jobs"]["lost"] == 0 and {r["state"] for r in rows} <= TERMINAL
    unforeseen = [r for r in rows if r["planned_where"] == "unforeseen"]
    assert unforeseen and all(r["where"] == "local" and r["planned_delay_s"] == "" for r in unforeseen)
    w = online.data["world"]["tasks"]
    assert w["true"] == len(rows) and w["unforeseen"] == len(unforeseen)
    assert w["foreseen"] + w["forecast_only"] == len(planned)


@pytest.mark.parametrize("world, args, line", [
    ("[tasks]\nknowledge = 'psychic'\n", [], "w.toml: tasks.knowledge: must be one of clairvoyant, online"),
    ("[wind]\nspeed_m_s = 8\n", ["--connect", "udpin://127.0.0.1:14540", "udpin://127.0.0.1:14541"],
     "w.toml: wind: weather and GPS errors are the built-in SITL's"),
    ("[[uav_loss]]\nuav = 2\nat_s = 5\n", [], "w.toml: uav_loss[0].uav: UAV 2 does not exist"),
    ("[[blackout]]\nuav = 0\nfrom_s = 39\nduration_s = 5\n", [], "w.toml: blackout[0]: 39 s + 5 s ends past the mission"),
    ("[[uav_loss]]\nuav = 0\nat_s = 5\n", ["--connect", "udpin://127.0.0.1:14540", "udpin://127.0.0.1:14541"],
     "w.toml: uav_loss: silences vehicles and cuts links of the built-in SITL; drop --connect"),
])
def test_cli_bad_world_is_one_line_exit_2_and_nothing_flown(plan, tmp_path, world, args, line):
    write_plan(plan, tmp_path / "plan.json")
    (tmp_path / "w.toml").write_text(world)
    proc = subprocess.run([sys.executable, "-m", "mecflight", "fly", "plan.json", "--world", "w.toml", "--speedup",
                           "10", "--out", "out", *args], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(line) and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


def test_report_with_a_world_round_trips(plan, tmp_path):
    from mecflight.report import FlightReport

    world = world_from_dict({"tasks": {"knowledge": "online", "seed": 1}, "channel": {"shadowing": False}},
                            source="w.toml")
    report = fly(plan, speedup="max", out_dir=tmp_path, world=world, say=_quiet)
    data = json.loads((tmp_path / "report.json").read_text())
    assert FlightReport.from_json(data).to_json() == data == report.data
    assert data["world"]["channel"] == {"fading": True, "shadowing": False, "seed": 0}
