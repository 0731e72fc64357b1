"""V_min/V_max at every setpoint, for any slot length (docs/design.md §6): a plan flies inside
[V_min − tol, V_max + tol] at every sample, or `fly` refuses it before take-off naming UAV and slot."""

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import ruckig
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.model import evaluate
from planner.plan import write_plan
from planner.reference import circle_loop
from planner.scenario import Scenario
from planner.trajectory import interior_speed_floor

from mecflight.flying import fly
from mecflight.planning import PlanFailed, plan as plan_mission
from mecflight.setpoints import InfeasibleSegment, Phase, generate_setpoints, sample_segments

_FOUR_S = {"time": {"horizon_s": 40.0, "n_slots": 10}}  # the case: 10 slots of 4 s, the default otherwise


def _band(scenario):
    tol = scenario.flight.speed_tolerance_m_s
    return scenario.uav.speed_min_m_s - tol, scenario.uav.speed_max_m_s + tol


def _assert_in_band(plan, sp):
    """The streamed in-mission samples and a 1 kHz resampling of the mission segments stay in band, and the
    slot boundaries are the plan's states."""
    low, high = _band(plan.scenario)
    mission = sp.phase == Phase.MISSION
    speed = np.hypot(sp.vel_m_s[..., 0], sp.vel_m_s[..., 1])[mission]
    assert low <= speed.min() and speed.max() <= high, (speed.min(), speed.max())
    for m, segs in enumerate(sp.segments):
        t = np.arange(sp.mission_start_s, sp.mission_end_s, 1e-3)
        vel = sample_segments(segs, t)[1]
        dense = np.hypot(vel[:, 0], vel[:, 1])
        assert low - 1e-3 <= dense.min() and dense.max() <= high + 1e-3, (m, dense.min(), dense.max())
        pos, vel, acc, _ = sample_segments(segs, sp.slot_times_s())
        assert np.abs(pos[:, :2] - plan.decisions.pos_m[m]).max() < 1e-6
        assert np.abs(vel[:, :2] - plan.decisions.vel_m_s[m]).max() < 1e-6
        assert np.abs(acc[:, :2] - plan.decisions.acc_m_s2[m]).max() < 1e-6


@pytest.fixture(scope="module")
def plan4():
    return plan_mission(Scenario().replace(**_FOUR_S), "jtoratc", 0)


def test_the_plan_keeps_its_speed_inside_each_slot(plan4):
    """Constant acceleration between two boundary speeds of V_min dips mid-slot (to 18.8 m/s here before the
    SCA step bounded the interior); the planner now keeps it above V_min − tol/2."""
    d, s = plan4.decisions, np.linspace(0.0, 1.0, 401)
    inside = (1 - s)[:, None] * d.vel_m_s[:, :-1, None] + s[:, None] * d.vel_m_s[:, 1:, None]
    floor, fractions = interior_speed_floor(plan4.scenario)
    assert len(fractions) == 3 and floor == pytest.approx(19.75)  # 4 s slots: the quarter points
    tol = plan4.scenario.flight.speed_tolerance_m_s
    assert np.linalg.norm(inside, axis=-1).min() >= plan4.scenario.uav.speed_min_m_s - tol / 2 - 1e-6


def test_four_second_slots_fly_inside_the_band(plan4):
    sp = generate_setpoints(plan4)
    assert sp.speed.ok, sp.speed.describe()
    _assert_in_band(plan4, sp)


def _single_segment_min_speed(q, v, a, n, slot_s, limits=(61.0, 5.0, 20.0)):
    """The slowest speed of ruckig's one state-to-state segment over slot n (the generator's first try)."""
    otg, inp, traj = ruckig.Ruckig(2), ruckig.InputParameter(2), ruckig.Trajectory(2)
    inp.current_position, inp.current_velocity, inp.current_acceleration = list(q[n]), list(v[n]), list(a[n])
    inp.target_position, inp.target_velocity, inp.target_acceleration = list(q[n + 1]), list(v[n + 1]), list(a[n + 1])
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = ([x] * 2 for x in limits)
    inp.minimum_duration = slot_s
    otg.calculate(inp, traj)
    return min(math.hypot(*traj.at_time(t)[1]) for t in np.linspace(0.0, slot_s, 801))


def test_sub_segments_keep_a_slot_in_band_where_one_segment_leaves_it():
    # A closed circle in 9 slots of 4 s whose own motion dips to 19.4 m/s mid-slot: in band (19), but one
    # ruckig segment per slot wanders below it; the generator chains sub-segments through the circle's states.
    n_slot, slot_s = 10, 4.0
    speed = 19.4 / math.cos(math.pi / (n_slot - 1))
    loop = circle_loop(np.array([[1200.0, 1500.0]]), 0.0, speed, n_slot, slot_s)
    scenario = Scenario().replace(time={"n_slots": n_slot, "horizon_s": n_slot * slot_s},
                                  uav={"count": 1, "start_pos_m": [[1200.0, 1500.0]]})
    q, v, a = loop.pos_m[0], loop.vel_m_s[0], loop.acc_m_s2[0]
    assert min(_single_segment_min_speed(q, v, a, n, slot_s) for n in range(n_slot - 1)) < 19.0
    sp = generate_setpoints(scenario=scenario, pos_m=loop.pos_m, vel_m_s=loop.vel_m_s, acc_m_s2=loop.acc_m_s2)
    assert sp.speed.ok, sp.speed.describe()
    mission = [s for s in sp.segments[0] if s.phase is Phase.MISSION]
    assert [s.slot for s in mission] == list(range(n_slot - 1))
    assert all(abs(s.duration_s - slot_s) < 1e-9 for s in mission)
    bounds = sample_segments(sp.segments[0], sp.slot_times_s())
    for k, want in enumerate((q, v, a)):
        assert np.abs(bounds[k][:, :2] - want).max() < 1e-6


def _dipping_plan():
    """The issue's flight: 10 slots of 4 s at exactly V_min at every boundary, so the plan's own motion dips to
    20·cos 20° = 18.8 m/s mid-slot — what the planner returned before it bounded the slot interiors."""
    plan = plan_mission(Scenario().replace(**_FOUR_S), "local", 0)
    s = plan.scenario
    loop = circle_loop(np.asarray(s.uav.start_pos_m), 0.0, s.uav.speed_min_m_s, s.time.n_slots, s.time.slot_s)
    decisions = dataclasses.replace(plan.decisions, pos_m=loop.pos_m, vel_m_s=loop.vel_m_s, acc_m_s2=loop.acc_m_s2)
    # its metrics are its own (fly refuses a plan whose stored metrics its decisions do not give)
    return dataclasses.replace(plan, decisions=decisions, metrics=evaluate(s, plan.instance, decisions).metrics)


def test_fly_refuses_a_plan_whose_setpoints_leave_the_band(tmp_path):
    plan = _dipping_plan()
    speed = generate_setpoints(plan).speed
    assert not speed.ok and speed.worst_speed_m_s < 19.0
    with pytest.raises(InfeasibleSegment) as info:
        fly(plan, speedup="max", out_dir=tmp_path / "o")
    assert (info.value.uav, info.value.slot) == (speed.worst_uav, speed.worst_slot)
    assert str(info.value).startswith(f"plan: UAV {speed.worst_uav} slot {speed.worst_slot}: ")
    assert "outside [19, 61] m/s; refusing to fly" in str(info.value)
    assert not (tmp_path / "o").exists(), "refused before anything was written or flown"


# ---------------------------------------------------------------------------
# Every plan the planner returns, over slot lengths, horizons and UAV counts.

@settings(database=None, derandomize=True, max_examples=8, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(slot_s=st.sampled_from([0.5, 1.0, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0]), horizon_s=st.sampled_from([30.0, 40.0, 60.0]),
       n_uav=st.integers(1, 3))
def test_every_plan_flies_inside_the_band_or_is_refused(tmp_path, slot_s, horizon_s, n_uav):
    n_slots = max(3, round(horizon_s / slot_s))
    scenario = Scenario().replace(time={"n_slots": n_slots, "horizon_s": n_slots * slot_s},
                                  uav={"count": n_uav, "start_pos_m": [] if n_uav != 2 else [[800.0, 1200.0], [2000.0, 1000.0]]},
                                  users={"count": 4}, solver={"outer_iterations_max": 3})
    try:
        plan = plan_mission(scenario, "jtoratc", 0)
    except PlanFailed:
        return  # no plan returned (e.g. no closed loop at V_min fits the slots' accelerations)
    try:
        sp = generate_setpoints(plan)
    except InfeasibleSegment:
        return  # fly turns this into exit 2 before take-off (tests/unit/test_setpoints.py)
    if sp.speed.ok:
        _assert_in_band(plan, sp)
    else:
        out = tmp_path / f"o{slot_s:g}-{horizon_s:g}-{n_uav}"
        with pytest.raises(InfeasibleSegment, match=f"UAV {sp.speed.worst_uav} slot {sp.speed.worst_slot}: "):
            fly(plan, speedup="max", out_dir=out)
        assert not out.exists()


# ---------------------------------------------------------------------------
# The CLI

def _four_second_scenario(tmp_path):
    path = tmp_path / "s.toml"
    subprocess.run([sys.executable, "-m", "mecflight", "scenario", "init", str(path)], check=True, capture_output=True,
                   timeout=60)
    text = path.read_text()
    assert "horizon_s = 100.0" in text and "n_slots = 50" in text
    path.write_text(text.replace("horizon_s = 100.0", "horizon_s = 40.0").replace("n_slots = 50", "n_slots = 10"))
    return path


def test_cli_flies_the_four_second_slots_inside_the_band(tmp_path):
    scenario = _four_second_scenario(tmp_path)
    out = tmp_path / "f"
    proc = subprocess.run([sys.executable, "-m", "mecflight", "fly", str(scenario), "--speedup", "max", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "warning" not in proc.stderr and "outside" not in proc.stderr
    check = json.loads((out / "report.json").read_text())["setpoints"]["speed_check"]
    assert check["ok"] and check["low_m_s"] <= check["min_m_s"] and check["max_m_s"] <= check["high_m_s"]


def test_cli_refuses_a_plan_whose_setpoints_leave_the_band(tmp_path):
    plan_path = tmp_path / "p.json"
    write_plan(_dipping_plan(), plan_path)
    out = tmp_path / "f"
    proc = subprocess.run([sys.executable, "-m", "mecflight", "fly", str(plan_path), "--speedup", "max", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f"{plan_path}: UAV ") and " slot " in last and last.endswith("refusing to fly")
    assert not out.exists()
