"""report.json is the typed :class:`mecflight.report.FlightReport`: written from it, read back into it byte for byte.

A short mission in virtual time (deterministic, about a second) with a link blackout to UAV 1, so every block
is there: clock, jobs, realized (with its objective), link, link gaps, events, dispatch events.
"""

from __future__ import annotations

import dataclasses
import json

import pytest

from planner.scenario import Scenario

from mecflight.planning import plan as plan_mission
from mecflight.flying import FlyOptions, fly
from mecflight.report import FlightReport, planned_vs_realized

from .test_fly import without_wall_clock

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def _quiet(line: str) -> None:
    pass


@pytest.fixture(scope="module")
def plan():
    s = Scenario().replace(time={"n_slots": 10, "horizon_s": 20.0}, uav={"altitude_m": 20.0, "speed_min_m_s": 5.0})
    return plan_mission(s, "local", 0)


@pytest.fixture(scope="module")
def flown(plan, tmp_path_factory):
    out = tmp_path_factory.mktemp("flight")
    return fly(plan, FlyOptions(speedup="max", out_dir=out, link_faults="blackout=5s+3.5s,uav=1", say=_quiet))


def test_report_json_round_trips_byte_for_byte(flown):
    text = flown.path.read_text(encoding="utf-8")
    assert text == json.dumps(json.loads(text), indent=1, allow_nan=False) + "\n"  # the file is json.dumps output
    back = FlightReport.from_json(json.loads(text))
    assert back == flown.report
    assert back.dumps() == text
    assert flown.data == json.loads(text)


def test_the_typed_report_has_every_block(flown):
    r = flown.report
    assert r.ok and r.speedup == "max" and r.clock.kind == "virtual" and r.clock.datagrams.sent > 0
    assert list(flown.data) == ["schema", "method", "seed", "backend", "speedup", "end_action", "uavs", "planned",
                                "setpoints", "error", "interrupted", "clock", "jobs", "realized", "link",
                                "dispatch_events"]
    assert r.jobs.total > 0 and r.jobs.lost == 0
    assert r.realized.uav_energy_j == pytest.approx(
        r.realized.compute_energy_j + sum(u.flown_energy_j for u in r.uavs))
    assert r.realized.objective is not None
    [gap] = r.uavs[1].link_gaps
    assert gap.start_s == pytest.approx(5.0, abs=0.3) and gap.resumed and not gap.gave_up
    assert r.uavs[0].link_gaps == () and r.link.proxies[1].dropped["up"] > 0
    assert any(e.event.startswith("link down") for e in r.uavs[1].events)
    rows = {key: (p, q) for key, p, q, _ in planned_vs_realized(r)}
    assert rows["objective"] == (r.planned["objective"], r.realized.objective)
    assert rows["deadline_misses"][1] == r.realized.deadline_misses


def test_keywords_and_options_fly_the_same(plan, flown, tmp_path):
    again = fly(plan, speedup="max", out_dir=tmp_path, link_faults="blackout=5s+3.5s,uav=1", say=_quiet)
    assert without_wall_clock(again.data) == without_wall_clock(flown.data)
    base = FlyOptions(speedup="max", say=_quiet)
    assert dataclasses.replace(base, out_dir=tmp_path).out_dir == tmp_path  # fly(src, base, **kw) replaces fields
    with pytest.raises(TypeError):
        fly(plan, speed_up="max")
