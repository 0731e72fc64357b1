"""In virtual time the fleet's setpoint streams step together (Metronome): the flight is the one a task per
vehicle flies, frame for frame."""

from __future__ import annotations

import pytest

from planner.scenario import Scenario

from mecflight.bridge.virtual import VirtualMissionClock
from mecflight.flying import fly
from mecflight.planning import plan as plan_mission

from .test_fly import tlog_records, without_wall_clock

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]


def test_metronome_flies_the_flight_a_task_per_vehicle_flies(tmp_path, monkeypatch):
    plan = plan_mission(Scenario().replace(time={"horizon_s": 20.0, "n_slots": 10},
                                        uav={"count": 3, "altitude_m": 20.0, "speed_min_m_s": 5.0}), "local", 0)
    together = fly(plan, speedup="max", out_dir=tmp_path / "metronome", say=lambda line: None)
    monkeypatch.setattr(VirtualMissionClock, "call_at", None)  # no timer at a mission time: a task per vehicle
    apart = fly(plan, speedup="max", out_dir=tmp_path / "tasks", say=lambda line: None)
    assert together.ok and sum(u["landed"] for u in together.data["uavs"]) == 3
    assert without_wall_clock(together.data) == without_wall_clock(apart.data)
    for u in together.data["uavs"]:
        assert tlog_records(tmp_path / "metronome" / u["tlog"], together.data["clock"]["unix_epoch_us"]) == \
            tlog_records(tmp_path / "tasks" / u["tlog"], apart.data["clock"]["unix_epoch_us"])
