"""Setpoint generator: slot timing, continuity, limits, infeasible slots, speed check, speed of generation."""


import numpy as np
import pytest
import ruckig
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.errors import InputError
from planner.scenario import Scenario

from mecflight.planning import plan as plan_mission
from mecflight.setpoints import InfeasibleSegment, Phase, clear_segment_cache, generate_setpoints, sample_segments


@pytest.fixture(scope="module")
def plan():
    return plan_mission(None, "local", 0)


@pytest.fixture(scope="module")
def sp(plan):
    return generate_setpoints(plan)


def _slot_index(sp):
    idx = np.round(sp.slot_times_s() * sp.rate_hz).astype(int)
    assert np.allclose(sp.t_s[idx], sp.slot_times_s(), atol=1e-9), "slot boundaries fall on samples at 20 Hz, dt 2 s"
    return idx


def test_slot_boundaries_are_the_plan_states(plan, sp):
    idx = _slot_index(sp)
    d = plan.decisions
    assert np.abs(sp.pos_m[:, idx, :2] - d.pos_m).max() < 1e-6
    assert np.abs(sp.vel_m_s[:, idx, :2] - d.vel_m_s).max() < 1e-6
    assert np.abs(sp.acc_m_s2[:, idx, :2] - d.acc_m_s2).max() < 1e-6
    assert np.all(sp.pos_m[:, idx, 2] == plan.scenario.uav.altitude_m)
    assert np.all(sp.phase[:, idx[:-1]] == Phase.MISSION)


def test_mission_segments_last_exactly_one_slot(plan, sp):
    for segs in sp.segments:
        mission = [s for s in segs if s.phase is Phase.MISSION]
        assert [s.slot for s in mission] == list(range(plan.scenario.time.n_slots - 1))
        assert all(abs(s.duration_s - plan.scenario.time.slot_s) < 1e-9 for s in mission)
        starts = np.array([s.start_s for s in mission])
        assert np.allclose(np.diff(starts), plan.scenario.time.slot_s)
        assert all(abs(a.end_s - b.start_s) < 1e-9 for a, b in zip(segs, segs[1:])), "segments are chained"


def test_sampled_setpoints_are_continuous_and_within_limits(plan, sp):
    u = plan.scenario.uav
    dt = 1.0 / sp.rate_hz
    # Position is the integral of the sampled velocity (and velocity of acceleration) to O(dt²): no jumps anywhere.
    dpos = np.diff(sp.pos_m, axis=1)
    mid_vel = 0.5 * (sp.vel_m_s[:, 1:] + sp.vel_m_s[:, :-1])
    assert np.abs(dpos - mid_vel * dt).max() < u.jerk_max_m_s3 * dt**3
    dvel = np.diff(sp.vel_m_s, axis=1)
    assert np.abs(dvel - 0.5 * (sp.acc_m_s2[:, 1:] + sp.acc_m_s2[:, :-1]) * dt).max() < u.jerk_max_m_s3 * dt**2
    # Per-axis limits, as ruckig enforces them.
    assert np.abs(sp.acc_m_s2).max() <= u.accel_max_m_s2 + 1e-9
    assert (np.abs(np.diff(sp.acc_m_s2, axis=1)) / dt).max() <= u.jerk_max_m_s3 + 1e-6
    assert np.abs(sp.vel_m_s[..., :2]).max() <= u.speed_max_m_s + plan.scenario.flight.speed_tolerance_m_s + 1e-9
    # Starts at rest at the take-off hover, ends at rest at the mission altitude.
    assert np.allclose(sp.vel_m_s[:, 0], 0) and np.allclose(sp.vel_m_s[:, -1], 0)
    assert np.allclose(sp.pos_m[:, 0, :2], np.array(u.start_pos_m))
    assert np.allclose(sp.pos_m[:, -1, 2], u.altitude_m)


def test_phases_in_order(sp):
    for m in range(sp.n_uav):
        order = [Phase(p) for p in sp.phase[m][np.r_[True, np.diff(sp.phase[m]) != 0]]]
        assert order == [Phase.TAKEOFF, Phase.HOLD, Phase.RUNUP, Phase.MISSION, Phase.STOP, Phase.HOLD]


def test_speed_check_passes_for_the_reference_plan(sp, plan):
    assert sp.speed.ok
    u = plan.scenario.uav
    assert u.speed_min_m_s - 1 <= sp.speed.min_m_s <= sp.speed.max_m_s <= u.speed_max_m_s + 1


def test_speed_violation_is_reported_with_uav_and_slot(plan):
    strict = plan.scenario.replace(uav={"speed_min_m_s": 21.0}, flight={"speed_tolerance_m_s": 0.0})
    sp = generate_setpoints(scenario=strict, pos_m=plan.decisions.pos_m, vel_m_s=plan.decisions.vel_m_s,
                            acc_m_s2=plan.decisions.acc_m_s2)
    assert not sp.speed.ok
    assert sp.speed.worst_uav in (0, 1) and 0 <= sp.speed.worst_slot < strict.time.n_slots - 1
    assert sp.speed.worst_speed_m_s < 21.0
    assert f"UAV {sp.speed.worst_uav} slot {sp.speed.worst_slot}" in sp.speed.describe()


def test_infeasible_slot_names_uav_and_slot(plan):
    pos = plan.decisions.pos_m.copy()
    pos[1, 7] += np.array([150.0, 0.0])  # 150 m further in the same 2 s: beyond a_max and j_max
    with pytest.raises(InfeasibleSegment) as info:
        generate_setpoints(scenario=plan.scenario, pos_m=pos, vel_m_s=plan.decisions.vel_m_s, acc_m_s2=plan.decisions.acc_m_s2)
    assert info.value.uav == 1 and info.value.slot in (6, 7)
    assert isinstance(info.value, InputError)
    assert f"UAV 1 slot {info.value.slot}" in str(info.value)


def test_displaced_start_begins_where_the_vehicle_is(plan):
    start = np.array([[830.0, 1180.0, 12.0], [1990.0, 1010.0, 10.0]])
    sp = generate_setpoints(plan, start_pos_m=start)
    assert np.allclose(sp.pos_m[:, 0], start)
    idx = np.round(sp.slot_times_s() * sp.rate_hz).astype(int)
    assert np.abs(sp.pos_m[:, idx, :2] - plan.decisions.pos_m).max() < 1e-6


def test_a_second_timeline_from_other_homes_equals_one_made_afresh(plan):
    """The flight's second timeline (from the measured homes) reuses the first one's start-independent segments
    (run-ups, slots, stops): the same arrays as a timeline made with nothing to reuse; other slot states are not
    mistaken for the cached ones."""
    homes = np.asarray(plan.scenario.uav.start_pos_m, dtype=float) + [[0.004, -0.003], [-0.002, 0.001]]
    generate_setpoints(plan)
    reused = generate_setpoints(plan, start_pos_m=homes)
    clear_segment_cache()
    fresh = generate_setpoints(plan, start_pos_m=homes)
    for name in ("t_s", "pos_m", "vel_m_s", "acc_m_s2", "phase"):
        assert np.array_equal(getattr(reused, name), getattr(fresh, name)), name
    assert reused.mission_start_s == fresh.mission_start_s
    moved = plan.decisions.pos_m.copy()
    moved[1, 20:] += 3.0  # UAV 1's second half, 3 m east: its slots change, the cache must not answer
    shifted = generate_setpoints(scenario=plan.scenario, pos_m=moved, vel_m_s=plan.decisions.vel_m_s,
                                 acc_m_s2=plan.decisions.acc_m_s2, start_pos_m=homes)
    slot_30 = round((shifted.mission_start_s + 30 * shifted.slot_s) * shifted.rate_hz)
    assert shifted.pos_m[1, slot_30, 0] == pytest.approx(fresh.pos_m[1, slot_30, 0] + 3.0, abs=1e-6)


def test_rate_below_two_hz_is_refused(plan):
    with pytest.raises(InputError, match="2 Hz"):
        generate_setpoints(plan, rate_hz=1.0)


# ---------------------------------------------------------------------------
# The numpy sampler against ruckig's own Trajectory.at_time (the oracle).

_state = st.floats(-30, 30, allow_nan=False, allow_subnormal=False).map(lambda x: 0.0 if abs(x) < 1e-12 else x)


def _ruckig(cur, tgt, minimum_duration=None, velocity=False):
    n = len(cur[0])
    inp = ruckig.InputParameter(n)
    if velocity:
        inp.control_interface = ruckig.ControlInterface.Velocity
    inp.current_position, inp.current_velocity, inp.current_acceleration = cur
    if tgt[0] is not None:
        inp.target_position = tgt[0]
    inp.target_velocity, inp.target_acceleration = tgt[1], tgt[2]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [61.0] * n, [5.0] * n, [20.0] * n
    if minimum_duration:
        inp.minimum_duration = minimum_duration
    traj = ruckig.Trajectory(n)
    result = ruckig.Ruckig(n).calculate(inp, traj)
    return traj if result in (ruckig.Result.Working, ruckig.Result.Finished) else None


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(p0=st.tuples(_state, _state), v0=st.tuples(_state, _state), a0=st.tuples(*[st.floats(-4.9, 4.9, allow_subnormal=False).map(lambda x: 0.0 if abs(x) < 1e-12 else x)] * 2),
       p1=st.tuples(_state, _state), v1=st.tuples(_state, _state), a1=st.tuples(*[st.floats(-4.9, 4.9, allow_subnormal=False).map(lambda x: 0.0 if abs(x) < 1e-12 else x)] * 2),
       velocity=st.booleans(), reverse=st.booleans(), tmin=st.sampled_from([None, 2.0, 7.0]))
def test_numpy_sampler_matches_ruckig_at_time(p0, v0, a0, p1, v1, a1, velocity, reverse, tmin):
    from mecflight.setpoints import _segment

    traj = _ruckig((list(p0), list(v0), list(a0)), (None if velocity else list(p1), list(v1), list(a1)),
                   None if velocity else tmin, velocity)
    if traj is None:
        return
    seg = _segment(Phase.MISSION, 0, 3.0, traj, reverse=reverse)
    ts = np.linspace(0.0, traj.duration, 37)
    pos, vel, acc, _ = sample_segments([seg], 3.0 + ts)
    for k, t in enumerate(ts):
        p, v, a = traj.at_time(traj.duration - t if reverse else t)
        v = [-x for x in v] if reverse else v
        assert np.allclose(pos[k], p, atol=1e-7), (t, pos[k], p)
        assert np.allclose(vel[k], v, atol=1e-7)
        assert np.allclose(acc[k], a, atol=1e-7)


# ---------------------------------------------------------------------------
# Random flyable slot chains (constant acceleration per slot, jumps ≤ 0.5·j_max·dt).

@st.composite
def _chains(draw):
    n_slot = draw(st.integers(3, 8))
    dt = draw(st.sampled_from([2.0, 2.5, 4.0]))
    j_max = 20.0
    jump = 0.5 * j_max * dt
    a = [np.array(draw(st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))))]
    for _ in range(n_slot - 1):
        step = np.array(draw(st.tuples(st.floats(-1, 1), st.floats(-1, 1)))) * jump * 0.7
        a.append(np.clip(a[-1] + step, -3.0, 3.0))
    v = [np.array(draw(st.tuples(st.floats(-25, 25), st.floats(-25, 25))))]
    q = [np.array([1200.0, 1500.0])]
    for n in range(n_slot - 1):
        q.append(q[-1] + v[-1] * dt + 0.5 * a[n] * dt**2)
        v.append(v[-1] + a[n] * dt)
    return dt, np.array(q)[None], np.array(v)[None], np.array(a)[None]


@settings(max_examples=40, deadline=None)
@given(chain=_chains())
def test_random_flyable_chains(chain):
    dt, q, v, a = chain
    n_slot = q.shape[1]
    scenario = Scenario().replace(time={"n_slots": n_slot, "horizon_s": n_slot * dt},
                                  uav={"count": 1, "start_pos_m": [[1200.0, 1500.0]], "speed_min_m_s": 0.0})
    if np.abs(v).max() > scenario.uav.speed_max_m_s:
        return
    sp = generate_setpoints(scenario=scenario, pos_m=q, vel_m_s=v, acc_m_s2=a)
    # Slot timing exact: every boundary state is hit at mission_start + n·dt.
    segs = sp.segments[0]
    bounds = sp.slot_times_s()
    p, vv, aa, _ = sample_segments(segs, bounds)
    assert np.abs(p[:, :2] - q[0]).max() < 1e-6
    assert np.abs(vv[:, :2] - v[0]).max() < 1e-6
    assert np.abs(aa[:, :2] - a[0]).max() < 1e-6
    # Limits along the whole timeline, densely sampled.
    t = np.linspace(0, sp.duration_s, 4001)
    _, vel, acc, _ = sample_segments(segs, t)
    assert np.abs(acc).max() <= scenario.uav.accel_max_m_s2 + 1e-9
    assert np.abs(vel[:, :2]).max() <= scenario.uav.speed_max_m_s + scenario.flight.speed_tolerance_m_s + 1e-6
    # Continuity at every segment junction.
    for s0, s1 in zip(segs, segs[1:]):
        left = sample_segments([s0], [s1.start_s - 1e-9])
        right = sample_segments([s1], [s1.start_s])
        for k in range(3):
            assert np.allclose(left[k], right[k], atol=1e-6)
