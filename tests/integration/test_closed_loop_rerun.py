"""A closed-loop flight shows its replans in rerun: a virtual-time flight recorded to .rrd and read back."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planner.scenario import Scenario

from mecflight.flying import fly
from mecflight.planning import plan as plan_mission
from mecflight.world import world_from_dict
from tests.support.rrd import read_rrd

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]


def test_a_closed_loop_flight_records_each_accepted_replan(tmp_path):
    plan = plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}), "jtoratc", 0)
    world = world_from_dict({"tasks": {"knowledge": "online", "seed": 7}, "uav_loss": [{"uav": 1, "at_s": 12.0}]},
                            source="lost.toml")
    rrd = tmp_path / "flight.rrd"
    fly(plan, speedup="max", out_dir=tmp_path / "run", world=world, control="closed", replan_every=5,
        rerun=f"save:{rrd}", say=lambda line: None)
    replans = json.loads((tmp_path / "run" / "report.json").read_text())["control"]["replans"]
    accepted = [r for r in replans if r["accepted"]]
    assert accepted  # the loss is replanned around
    data = read_rrd(rrd)
    text = data["events/replans"].rows["mission_time"]["TextLog:text"]
    assert len(text) == len(accepted)
    assert np.allclose(data["events/replans"].times["mission_time"], [r["effect_s"] for r in accepted])
    assert "world/uav/0/replanned" in data and "world/uav/0/superseded" in data
