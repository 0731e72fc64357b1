"""Jerk-limited setpoints from a plan (docs/design.md §6), on ruckig.

Per UAV the timeline is a chain of ruckig state-to-state segments, each
continuous in position, velocity and acceleration with the next:

``takeoff``  from the take-off hover (the vehicle's start point at the
             autopilot's take-off altitude, at rest) to the run-up point at
             the mission altitude, at rest (3 DoF: climb and transit);
``hold``     at rest, so every UAV starts its mission at the same instant;
``runup``    from rest to the plan's first state (q[0], v[0], a[0]);
``mission``  one segment per slot, (q[n], v[n], a[n]) → (q[n+1], v[n+1],
             a[n+1]) with ``minimum_duration = dt``; a slot ruckig cannot
             finish in dt raises :class:`InfeasibleSegment` naming UAV and slot;
             a slot whose speed that one segment takes out of the band is
             re-made of sub-segments (below);
``stop``     from the plan's last state to rest (velocity interface), then
             ``hold`` until the common end.

Ruckig offline has no intermediate waypoints, hence the chain. The run-up is
computed backwards: braking from (q[0], −v[0], a[0]) to rest with ruckig's
velocity interface gives, reversed in time, a run-up from rest that arrives
exactly on the plan's first state; the point where that braking ends is the
run-up point.

Each segment is calculated once; sampling evaluates the segments' constant-jerk
pieces in numpy (the same cubic ruckig's ``Trajectory.at_time`` evaluates),
vectorised over all samples — a Python call per sample would dominate.
Segments with a ruckig brake pre-trajectory are included exactly; the tests
hold the numpy sampler against ``at_time``.

Frame: the area frame, x east, y north, z up = height above the scenario's
geodetic origin (the area datum). Time: mission seconds from the first
streamed setpoint of the timeline (t = 0 at the take-off hover).

Limits: ruckig's limits are per axis. Horizontally we give each axis the
scenario's V_max + speed tolerance, a_max and j_max; vertically
``climb_speed_max_m_s`` (default :data:`CLIMB_SPEED_MAX_M_S`, assumed — the
scenario has no vertical limits), a_max and j_max. Per-axis limits bound the
speed only loosely (up to √2·V_max diagonally), so the sampled in-mission
speed is checked against [V_min − tol, V_max + tol] and the result reports
the worst sample (:class:`SpeedCheck`); ``fly`` refuses a plan that fails it.

The speed band at every sample, for any slot length. Ruckig has no speed
lower bound, and a state-to-state segment is pinned only at the slot's ends:
in between, each axis's time-synchronised profile wanders from the plan's own
motion (constant acceleration per slot) — by about 0.9 m/s at 4 s slots.
Two measures keep the band, measured on 0.5 … 6 s slots:

* the planner keeps the plan's motion above V_min − tol/2 inside every slot
  (:func:`planner.trajectory.interior_speed_floor`), where before only the
  slot boundaries were bounded and 10 slots of 4 s dipped to 18.8 m/s
  mid-slot; that leaves tol/2 for the setpoints;
* a slot whose one segment leaves the band (sampled at 4× the setpoint rate)
  is chained as 2, 4 or 8 equal sub-segments through states on the plan's
  motion (:func:`_keep_in_band`), the first count that stays in band; the
  slot is still one :class:`Segment` of exactly dt with the plan's states at
  both ends, so the flight matches the plan at the slot boundaries. The jump
  to the next slot's acceleration stays in the last sub-segment.

Rejected: a speed bound inside ruckig (it has none), choosing other boundary
velocities or accelerations for ruckig (the flight would leave the plan's
states at the boundaries, which tracking and the dispatcher rely on), and
sub-segments alone (they cannot lift a plan whose own motion dips below the
band).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import threading
from dataclasses import dataclass

import numpy as np
import ruckig

from planner.errors import InputError
from planner.plan import Plan
from planner.scenario import Scenario

__all__ = [
    "KEEPOUT_TOLERANCE_M",
    "keepout_shortfall",
    "CLIMB_SPEED_MAX_M_S",
    "TAKEOFF_ALT_M",
    "InfeasibleSegment",
    "Phase",
    "Segment",
    "Setpoints",
    "SpeedCheck",
    "clear_segment_cache",
    "generate_setpoints",
    "sample_segments",
]

CLIMB_SPEED_MAX_M_S = 5.0  # assumed vertical speed limit for the climb segment
TAKEOFF_ALT_M = 10.0  # the autopilot's own take-off goes this high (capped at the mission altitude)
_HOLD_BEFORE_S = 1.0  # hover between the take-off segment and the earliest run-up
_HOLD_AFTER_S = 1.0  # hover after the slowest stop, before the end action
_EPS_S = 1e-9


class Phase(enum.IntEnum):
    TAKEOFF = 0
    HOLD = 1
    RUNUP = 2
    MISSION = 3
    STOP = 4


class InfeasibleSegment(InputError):
    """A segment ruckig cannot finish in its slot with the vehicle limits."""

    def __init__(self, source: str, uav: int, slot: int | None, what: str) -> None:
        self.uav = uav
        self.slot = slot
        key = f"UAV {uav}" + (f" slot {slot}" if slot is not None else "")
        super().__init__(source, key, what)


@dataclass(frozen=True, eq=False)
class Segment:
    """One ruckig segment as constant-jerk pieces, per axis.

    start_s: absolute mission time the segment starts; duration_s: its length.
    piece_start_s, jerk, pos, vel, acc: (n_piece, n_axis) — each piece's start
    (absolute), jerk and start state. Pieces of length zero are allowed.
    """

    phase: Phase
    slot: int | None
    start_s: float
    duration_s: float
    piece_start_s: np.ndarray
    jerk: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


@dataclass(frozen=True)
class SpeedCheck:
    """Sampled horizontal speed during the mission against [V_min − tol, V_max + tol]."""

    ok: bool
    low_m_s: float  # allowed band
    high_m_s: float
    min_m_s: float  # sampled extremes
    max_m_s: float
    worst_uav: int | None = None  # the worst violating sample, if any
    worst_slot: int | None = None
    worst_speed_m_s: float | None = None

    def describe(self) -> str:
        if self.ok:
            return f"in-mission speed {self.min_m_s:.2f}..{self.max_m_s:.2f} m/s within [{self.low_m_s:g}, {self.high_m_s:g}]"
        return (f"UAV {self.worst_uav} slot {self.worst_slot}: sampled speed {self.worst_speed_m_s:.2f} m/s "
                f"outside [{self.low_m_s:g}, {self.high_m_s:g}] m/s")


@dataclass(frozen=True, eq=False)
class Setpoints:
    """A whole fleet's setpoint timeline on one sample grid.

    t_s: (n_sample,) mission seconds, k / rate_hz.
    pos_m, vel_m_s, acc_m_s2: (n_uav, n_sample, 3), area frame (x east, y north, z up).
    phase: (n_uav, n_sample) :class:`Phase` values.
    segments: per UAV, the ruckig segments in time order.
    mission_start_s: time of slot boundary 0 (identical for every UAV);
    slot boundary n is at mission_start_s + n * slot_s, n = 0 … n_slot − 1.
    """

    rate_hz: float
    t_s: np.ndarray
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    phase: np.ndarray
    segments: tuple[tuple[Segment, ...], ...]
    mission_start_s: float
    slot_s: float
    n_slot: int
    takeoff_alt_m: float
    altitude_m: float
    start_pos_m: np.ndarray  # (n_uav, 3) where each UAV's take-off segment starts
    speed: SpeedCheck

    @property
    def n_uav(self) -> int:
        return self.pos_m.shape[0]

    @property
    def mission_end_s(self) -> float:
        return self.mission_start_s + (self.n_slot - 1) * self.slot_s

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1]) if len(self.t_s) else 0.0

    def slot_times_s(self) -> np.ndarray:
        """(n_slot,) mission times of the slot boundaries."""
        return self.mission_start_s + np.arange(self.n_slot) * self.slot_s

    def slot_at(self, t_s: float) -> int:
        """The slot whose boundary is the last at or before mission time ``t_s`` (0 before the mission)."""
        return max(0, int((t_s - self.mission_start_s) // self.slot_s))


# ---------------------------------------------------------------------------
# ruckig segments


def _pieces_from_trajectory(traj: ruckig.Trajectory, start_s: float, reverse: bool = False) -> tuple[np.ndarray, ...]:
    """Constant-jerk pieces of a calculated trajectory: (piece_start_s, jerk, pos, vel, acc), each (n_piece, n_axis).

    With ``reverse`` the pieces describe x(T − t): order reversed, velocity and
    jerk negated, and each piece starts from the end state of the original one.
    """
    profiles = traj.profiles[0]
    duration = traj.duration
    rows: list[list[tuple[float, float, float, float, float]]] = []
    for prof in profiles:
        if prof.accel.duration > 0:  # ruckig's post-trajectory; at_time ignores it, and so do we
            raise RuntimeError("ruckig accel post-trajectory is not supported")
        pieces: list[tuple[float, float, float, float, float]] = []  # (rel start, j, p, v, a)
        t = 0.0
        brake = prof.brake
        if brake.duration > 0:
            for i in range(2):
                if brake.t[i] > 0:
                    pieces.append((t, brake.j[i], brake.p[i], brake.v[i], brake.a[i]))
                    t += brake.t[i]
        jerk, pos, vel, acc, dur = prof.j, prof.p, prof.v, prof.a, prof.t  # each access copies ruckig's array
        for k in range(7):
            pieces.append((t, jerk[k], pos[k], vel[k], acc[k]))
            t += dur[k]
        # A DoF that finishes early (no synchronisation needed) keeps its final acceleration.
        pieces.append((t, 0.0, pos[7], vel[7], acc[7]))
        if reverse:
            # Piece i covers [s_i, s_{i+1}); reversed it covers [T - s_{i+1}, T - s_i) and starts from its end state.
            ends = [p[0] for p in pieces[1:]] + [max(duration, t)]
            rev = []
            for (s0, j, p, v, a), s1 in zip(pieces, ends):
                tau = s1 - s0
                p1 = p + tau * (v + tau * (a / 2 + tau * j / 6))
                v1 = v + tau * (a + tau * j / 2)
                a1 = a + tau * j
                rev.append((duration - s1, -j, p1, -v1, a1))
            rev.reverse()
            pieces = [(max(s, 0.0), j, p, v, a) for (s, j, p, v, a) in rev]
        rows.append(pieces)
    n_piece = max(len(r) for r in rows)
    # Pad shorter axes (fewer brake pieces) at the front with zero-length copies of their first piece.
    padded = [[pieces[0]] * (n_piece - len(pieces)) + pieces for pieces in rows]
    arr = np.ascontiguousarray(np.array(padded, dtype=float).transpose(2, 1, 0))  # (n_axis, n_piece, 5) -> (5, ...)
    arr[0] += start_s
    return arr[0], arr[1], arr[2], arr[3], arr[4]



def _flush(values) -> list[float]:
    """Floats for ruckig with tiny magnitudes set to 0: subnormal inputs make its profile search fail."""
    return [float(x) if abs(x) >= 1e-12 else 0.0 for x in values]


class _Solver:
    """Reusable ruckig instances by (dofs, interface)."""

    def __init__(self) -> None:
        self._otg: dict[int, ruckig.Ruckig] = {}

    def solve(self, current: tuple[np.ndarray, np.ndarray, np.ndarray], target: tuple[np.ndarray | None, np.ndarray, np.ndarray],
              vmax: np.ndarray, amax: np.ndarray, jmax: np.ndarray, minimum_duration: float | None = None,
              velocity_interface: bool = False) -> ruckig.Trajectory | None:
        n = len(current[0])
        otg = self._otg.get(n)
        if otg is None:
            otg = self._otg[n] = ruckig.Ruckig(n)
        inp = ruckig.InputParameter(n)
        if velocity_interface:
            inp.control_interface = ruckig.ControlInterface.Velocity
        inp.current_position = _flush(current[0])
        inp.current_velocity = _flush(current[1])
        inp.current_acceleration = _flush(current[2])
        if target[0] is not None:
            inp.target_position = _flush(target[0])
        inp.target_velocity = _flush(target[1])
        inp.target_acceleration = _flush(target[2])
        inp.max_velocity = [float(x) for x in vmax]
        inp.max_acceleration = [float(x) for x in amax]
        inp.max_jerk = [float(x) for x in jmax]
        if minimum_duration is not None:
            inp.minimum_duration = float(minimum_duration)
        traj = ruckig.Trajectory(n)
        try:
            result = otg.calculate(inp, traj)
        except RuntimeError:
            return None
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            return None
        return traj


def _segment(phase: Phase, slot: int | None, start_s: float, traj: ruckig.Trajectory, reverse: bool = False,
             pad_z: float | None = None) -> Segment:
    ps, j, p, v, a = _pieces_from_trajectory(traj, start_s, reverse)
    if pad_z is not None:  # a 2-DoF horizontal segment at constant height
        z = np.zeros((ps.shape[0], 1))
        ps, j, v, a = (np.hstack([x, z]) for x in (ps, j, v, a))
        ps[:, 2] = ps[:, 0]
        p = np.hstack([p, z + pad_z])
    return Segment(phase, slot, start_s, float(traj.duration), ps, j, p, v, a)


def _hold(phase: Phase, start_s: float, duration_s: float, pos: np.ndarray) -> Segment:
    zeros = np.zeros((1, 3))
    return Segment(phase, None, start_s, duration_s, np.full((1, 3), start_s), zeros, pos.reshape(1, 3).astype(float),
                   zeros.copy(), zeros.copy())


def sample_segments(segments: tuple[Segment, ...] | list[Segment], t_s: np.ndarray) -> tuple[np.ndarray, ...]:
    """Evaluate chained segments at sorted times ``t_s`` (n_sample,).

    Returns pos, vel, acc: (n_sample, n_axis) and the index of the segment each
    sample falls in (n_sample,). Times past the last segment continue it with
    constant acceleration, like ``Trajectory.at_time``.
    """
    t_s = np.asarray(t_s, dtype=float)
    n_axis = segments[0].pos.shape[1]
    starts = np.concatenate([s.piece_start_s for s in segments])  # (n_piece, n_axis)
    jerk = np.concatenate([s.jerk for s in segments])
    pos0 = np.concatenate([s.pos for s in segments])
    vel0 = np.concatenate([s.vel for s in segments])
    acc0 = np.concatenate([s.acc for s in segments])
    out = np.empty((3, len(t_s), n_axis))
    for d in range(n_axis):
        idx = np.searchsorted(starts[:, d], t_s + _EPS_S, side="right") - 1
        idx = np.clip(idx, 0, len(starts) - 1)
        tau = t_s - starts[idx, d]
        j, a, v, p = jerk[idx, d], acc0[idx, d], vel0[idx, d], pos0[idx, d]
        out[0, :, d] = p + tau * (v + tau * (a / 2 + tau * j / 6))
        out[1, :, d] = v + tau * (a + tau * j / 2)
        out[2, :, d] = a + tau * j
    seg_start = np.array([s.start_s for s in segments])
    seg_idx = np.clip(np.searchsorted(seg_start, t_s + _EPS_S, side="right") - 1, 0, len(segments) - 1)
    return out[0], out[1], out[2], seg_idx


# ---------------------------------------------------------------------------
# the generator


def generate_setpoints(
    plan: Plan | None = None,
    *,
    scenario: Scenario | None = None,
    pos_m: np.ndarray | None = None,
    vel_m_s: np.ndarray | None = None,
    acc_m_s2: np.ndarray | None = None,
    start_pos_m: np.ndarray | None = None,
    rate_hz: float | None = None,
    takeoff_alt_m: float | None = None,
    climb_speed_max_m_s: float = CLIMB_SPEED_MAX_M_S,
    source: str = "plan",
) -> Setpoints:
    """The fleet's setpoint timeline for a plan (or explicit slot states).

    pos_m, vel_m_s, acc_m_s2: (n_uav, n_slot, 2) slot-boundary states (default:
    the plan's trajectory). start_pos_m: (n_uav, 2) or (n_uav, 3), where each
    UAV is when its take-off segment starts (default: the scenario's start
    points at ``takeoff_alt_m``; the bridge passes the measured homes, with
    the height of the take-off hover in the area frame as the third column). rate_hz: sample rate (default the
    scenario's ``flight.setpoint_rate_hz``). Raises :class:`InfeasibleSegment`.
    """
    if plan is not None:
        scenario = plan.scenario
        pos_m = plan.decisions.pos_m if pos_m is None else pos_m
        vel_m_s = plan.decisions.vel_m_s if vel_m_s is None else vel_m_s
        acc_m_s2 = plan.decisions.acc_m_s2 if acc_m_s2 is None else acc_m_s2
    if scenario is None or pos_m is None or vel_m_s is None or acc_m_s2 is None:
        raise TypeError("generate_setpoints needs a plan, or a scenario and pos/vel/acc")
    pos_m, vel_m_s, acc_m_s2 = (np.asarray(x, dtype=float) for x in (pos_m, vel_m_s, acc_m_s2))
    n_uav, n_slot, _ = pos_m.shape
    uav = scenario.uav
    tol = scenario.flight.speed_tolerance_m_s
    rate = float(rate_hz if rate_hz is not None else scenario.flight.setpoint_rate_hz)
    if not rate >= 2.0:
        raise InputError(source, "setpoint rate", f"must be >= 2 Hz, got {rate:g}")
    dt_sample = 1.0 / rate
    slot_s = scenario.time.slot_s
    height = uav.altitude_m
    h_to = min(TAKEOFF_ALT_M if takeoff_alt_m is None else float(takeoff_alt_m), height)
    start = np.asarray(uav.start_pos_m if start_pos_m is None else start_pos_m, dtype=float).reshape(n_uav, -1)
    if start.shape[1] == 2:
        start = np.column_stack([start, np.full(n_uav, h_to)])

    vmax_3 = np.array([uav.speed_max_m_s + tol, uav.speed_max_m_s + tol, climb_speed_max_m_s])
    amax_3 = np.full(3, uav.accel_max_m_s2)
    jmax_3 = np.full(3, uav.jerk_max_m_s3)
    zero3 = np.zeros(3)
    solver = _Solver()
    runups, missions, stops = _flight_parts(scenario, pos_m, vel_m_s, acc_m_s2, dt_sample, source)
    takeoffs = []
    for m in range(n_uav):
        runup_point = np.array(runups[m].at_time(runups[m].duration)[0])
        climb = solver.solve((start[m], zero3, zero3), (np.array([*runup_point, height]), zero3, zero3),
                             vmax_3, amax_3, jmax_3)
        if climb is None:
            raise InfeasibleSegment(source, m, None, "ruckig found no take-off segment to the run-up point")
        takeoffs.append(climb)

    # Common mission start on the sample grid, so slot boundaries coincide for all UAVs.
    pre = max(t.duration + r.duration for t, r in zip(takeoffs, runups)) + _HOLD_BEFORE_S
    mission_start = math.ceil(pre / dt_sample - 1e-9) * dt_sample
    mission_end = mission_start + (n_slot - 1) * slot_s
    end = mission_end + max(s.duration for s in stops) + _HOLD_AFTER_S
    n_sample = int(math.floor(end / dt_sample + 1e-9)) + 1
    t_s = np.arange(n_sample) * dt_sample

    all_segments, pos, vel, acc, phase = [], np.empty((n_uav, n_sample, 3)), np.empty((n_uav, n_sample, 3)), \
        np.empty((n_uav, n_sample, 3)), np.empty((n_uav, n_sample), dtype=np.int8)
    for m in range(n_uav):
        segs: list[Segment] = [_segment(Phase.TAKEOFF, None, 0.0, takeoffs[m])]
        runup_start = mission_start - runups[m].duration
        hold_pos = segs[0].pos[-1]
        segs.append(_hold(Phase.HOLD, takeoffs[m].duration, runup_start - takeoffs[m].duration, hold_pos))
        segs.append(_segment(Phase.RUNUP, None, runup_start, runups[m], reverse=True, pad_z=height))
        for n, seg in enumerate(missions[m]):
            segs.append(dataclasses.replace(seg, start_s=mission_start + n * slot_s,
                                            piece_start_s=seg.piece_start_s + (mission_start + n * slot_s)))
        stop_seg = _segment(Phase.STOP, n_slot - 1, mission_end, stops[m], pad_z=height)
        segs.append(stop_seg)
        final = sample_segments([stop_seg], np.array([stop_seg.end_s]))[0][0]
        segs.append(_hold(Phase.HOLD, stop_seg.end_s, max(end - stop_seg.end_s, 0.0), final))
        p, v, a, idx = sample_segments(segs, t_s)
        pos[m], vel[m], acc[m] = p, v, a
        phase[m] = np.array([s.phase for s in segs], dtype=np.int8)[idx]
        all_segments.append(tuple(segs))

    speed = _check_speed(t_s, vel, phase, mission_start, slot_s, n_slot, uav.speed_min_m_s - tol, uav.speed_max_m_s + tol)
    return Setpoints(rate, t_s, pos, vel, acc, phase, tuple(all_segments), mission_start, slot_s, n_slot, h_to, height,
                     start, speed)


# The parts of a timeline that do not depend on where the UAVs start, by their inputs: a flight generates its
# setpoints twice, from the plan's start points before take-off (the speed check) and from the measured homes once
# the vehicles report them, and these parts are most of the work (their ruckig segments; the take-off is one per UAV).
_PARTS_CACHE: dict[tuple, tuple[list, list, list]] = {}
_PARTS_CACHE_SIZE = 2
_PARTS_LOCK = threading.Lock()  # sweeps and fronts may plan (and check setpoints) in threads


def clear_segment_cache() -> None:
    """Forget the cached start-independent segments (a benchmark timing a timeline made afresh, a test)."""
    with _PARTS_LOCK:
        _PARTS_CACHE.clear()


def _flight_parts(scenario: Scenario, pos_m: np.ndarray, vel_m_s: np.ndarray, acc_m_s2: np.ndarray, dt_sample: float,
                  source: str) -> tuple[list, list, list]:
    """Per UAV: the run-up (braking backwards from the first slot state), the mission slots' segments and the stop
    after the last slot, times relative. Raises :class:`InfeasibleSegment` (naming ``source``)."""
    uav, slot_s = scenario.uav, scenario.time.slot_s
    tol = scenario.flight.speed_tolerance_m_s
    key = (pos_m.shape, pos_m.tobytes(), vel_m_s.tobytes(), acc_m_s2.tobytes(), uav.speed_max_m_s, uav.speed_min_m_s,
           uav.accel_max_m_s2, uav.jerk_max_m_s3, uav.altitude_m, tol, slot_s, dt_sample)
    with _PARTS_LOCK:
        cached = _PARTS_CACHE.get(key)
    if cached is not None:
        return cached
    n_uav, n_slot, _ = pos_m.shape
    height = uav.altitude_m
    vmax_h = np.full(2, uav.speed_max_m_s + tol)
    amax_h = np.full(2, uav.accel_max_m_s2)
    jmax_h = np.full(2, uav.jerk_max_m_s3)
    zero2 = np.zeros(2)
    band = (uav.speed_min_m_s - tol, uav.speed_max_m_s + tol)
    solver = _Solver()
    runups, missions, stops = [], [], []
    for m in range(n_uav):
        brake = solver.solve((pos_m[m, 0], -vel_m_s[m, 0], acc_m_s2[m, 0]), (None, zero2, zero2), vmax_h, amax_h, jmax_h,
                             velocity_interface=True)
        if brake is None:
            raise InfeasibleSegment(source, m, None, "ruckig found no run-up to the first slot state")
        runups.append(brake)
        slots = []
        for n in range(n_slot - 1):
            traj = solver.solve((pos_m[m, n], vel_m_s[m, n], acc_m_s2[m, n]),
                                (pos_m[m, n + 1], vel_m_s[m, n + 1], acc_m_s2[m, n + 1]),
                                vmax_h, amax_h, jmax_h, minimum_duration=slot_s)
            if traj is None:
                raise InfeasibleSegment(source, m, n, "ruckig cannot reach the next slot state within the vehicle's "
                                        f"v/a/j limits ({uav.speed_max_m_s:g} m/s, {uav.accel_max_m_s2:g} m/s², "
                                        f"{uav.jerk_max_m_s3:g} m/s³)")
            if traj.duration > slot_s + 1e-6:
                raise InfeasibleSegment(source, m, n, f"needs {traj.duration:.3f} s but the slot is {slot_s:g} s with "
                                        f"a_max {uav.accel_max_m_s2:g} m/s², j_max {uav.jerk_max_m_s3:g} m/s³")
            slots.append(_slot_segment(n, 0.0, slot_s, ((0.0, traj),), height))
        missions.append(_keep_in_band(solver, slots, pos_m[m], vel_m_s[m], acc_m_s2[m], slot_s, band,
                                      (vmax_h, amax_h, jmax_h), dt_sample / 4, height))
        stop = solver.solve((pos_m[m, -1], vel_m_s[m, -1], acc_m_s2[m, -1]), (None, zero2, zero2), vmax_h, amax_h, jmax_h,
                            velocity_interface=True)
        if stop is None:
            raise InfeasibleSegment(source, m, n_slot - 1, "ruckig found no stop after the last slot")
        stops.append(stop)
    parts = (runups, missions, stops)
    with _PARTS_LOCK:
        while len(_PARTS_CACHE) >= _PARTS_CACHE_SIZE:
            _PARTS_CACHE.pop(next(iter(_PARTS_CACHE)))
        _PARTS_CACHE[key] = parts
    return parts


# ---------------------------------------------------------------------------
# keeping a slot's speed in band (docs/design.md §6)

_SUBDIVISIONS = (2, 4, 8)  # sub-segments per slot tried, in order, when one segment leaves the band


def _slot_segment(n: int, start_s: float, slot_s: float, parts, height: float) -> Segment:
    """One MISSION segment for slot n from its ruckig parts ((offset_s, trajectory), …), pieces concatenated."""
    pieces = [_segment(Phase.MISSION, n, start_s + off, traj, pad_z=height) for off, traj in parts]
    if len(pieces) == 1:
        return pieces[0]
    cat = [np.concatenate([getattr(p, f) for p in pieces]) for f in ("piece_start_s", "jerk", "pos", "vel", "acc")]
    return Segment(Phase.MISSION, n, start_s, slot_s, *cat)


def _model_states(q0, v0, a0, q1, v1, slot_s: float, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States at fractions s (k,) of a slot on the plan's own motion: constant acceleration a0 from (q0, v0).

    For slot states that do not follow that motion exactly (explicit states), a cubic Hermite term carries
    the end mismatch in position and velocity; a plan's slots have none. The acceleration stays a0: the jump
    to the next slot's is left to the last sub-segment, as one segment leaves it to the slot's end. Returns pos, vel, acc (k, 2).
    """
    t = (s * slot_s)[:, None]
    e_p = q1 - (q0 + v0 * slot_s + 0.5 * a0 * slot_s**2)
    e_v = v1 - (v0 + a0 * slot_s)
    sc = s[:, None]
    pos = q0 + v0 * t + 0.5 * a0 * t**2 + e_p * (3 * sc**2 - 2 * sc**3) + e_v * slot_s * (sc**3 - sc**2)
    vel = v0 + a0 * t + e_p * (6 * sc - 6 * sc**2) / slot_s + e_v * (3 * sc**2 - 2 * sc)
    acc = a0 + e_p * (6 - 12 * sc) / slot_s**2 + e_v * (6 * sc - 2) / slot_s
    return pos, vel, acc


def _band_excess(slots: list[Segment], slot_s: float, band: tuple[float, float], step_s: float) -> np.ndarray:
    """(n,) how far (m/s) each slot's sampled horizontal speed leaves band = (low, high); ≤ 0 inside.

    slots: per slot its segment, starting at 0; each is sampled every step_s and at its end, all in one call.
    """
    rel = np.append(np.arange(0.0, slot_s, step_s), slot_s)
    starts = np.concatenate([s.piece_start_s[:, :2] for s in slots])  # slot-relative; offset each slot by 2·slot_s
    offset = np.repeat(np.arange(len(slots)) * 2 * slot_s, [len(s.piece_start_s) for s in slots])[:, None]
    stacked = Segment(Phase.MISSION, None, 0.0, 2 * slot_s * len(slots), starts + offset,
                      *(np.concatenate([getattr(s, f)[:, :2] for s in slots]) for f in ("jerk", "pos", "vel", "acc")))
    t = (np.arange(len(slots))[:, None] * 2 * slot_s + rel[None]).reshape(-1)
    vel = sample_segments([stacked], t)[1]
    speed = np.hypot(vel[:, 0], vel[:, 1]).reshape(len(slots), -1)
    return np.maximum(band[0] - speed, speed - band[1]).max(axis=1)


def _keep_in_band(solver: "_Solver", slots: list[Segment], pos: np.ndarray, vel: np.ndarray, acc: np.ndarray,
                  slot_s: float, band: tuple[float, float], limits, step_s: float, height: float) -> list[Segment]:
    """Per slot, the parts to fly: the one ruckig segment if its speed stays in band, else sub-segments.

    One state-to-state segment is only pinned at the slot's ends; in between, ruckig's per-axis
    time-synchronised profile may wander from the plan's motion (constant acceleration, whose speed the
    planner keeps above V_min − tol/2 inside the slot) by up to ~1 m/s at 4 s slots. Chaining 2, 4 or 8
    sub-segments through states on the plan's motion pins it more tightly; the first count whose samples
    stay in band is used, else the slot keeps the variant that leaves it least and the speed check reports it.
    pos, vel, acc: (n_slot, 2) one UAV's slot states; slots: per slot its one-segment :class:`Segment`, starting
    at 0 (the result likewise). Samples every step_s.
    """
    out = list(slots)
    if not slots:
        return out
    excess = _band_excess(slots, slot_s, band, step_s)
    for n in np.flatnonzero(excess > 0):
        best_excess = excess[n]
        for k in _SUBDIVISIONS:
            s = np.arange(k + 1) / k
            qs, vs, as_ = _model_states(pos[n], vel[n], acc[n], pos[n + 1], vel[n + 1], slot_s, s[1:-1])
            states = [(pos[n], vel[n], acc[n]), *zip(qs, vs, as_), (pos[n + 1], vel[n + 1], acc[n + 1])]
            h = slot_s / k
            trajs = [solver.solve(a, b, *limits, minimum_duration=h) for a, b in zip(states, states[1:])]
            if any(tr is None or tr.duration > h + 1e-6 for tr in trajs):
                continue
            cand = _slot_segment(int(n), 0.0, slot_s, tuple((i * h, tr) for i, tr in enumerate(trajs)), height)
            cand_excess = float(_band_excess([cand], slot_s, band, step_s)[0])
            if cand_excess < best_excess:
                out[n], best_excess = cand, cand_excess
            if cand_excess <= 0:
                break
    return out


def _check_speed(t_s: np.ndarray, vel: np.ndarray, phase: np.ndarray, mission_start: float, slot_s: float, n_slot: int,
                 low: float, high: float) -> SpeedCheck:
    in_mission = phase == Phase.MISSION  # (n_uav, n_sample)
    speed = np.hypot(vel[..., 0], vel[..., 1])
    if not in_mission.any():
        return SpeedCheck(True, low, high, math.nan, math.nan)
    s = np.where(in_mission, speed, np.nan)
    smin, smax = float(np.nanmin(s)), float(np.nanmax(s))
    excess = np.where(in_mission, np.maximum(low - speed, speed - high), -np.inf)
    worst = np.unravel_index(int(np.argmax(excess)), excess.shape)
    if excess[worst] <= 0:
        return SpeedCheck(True, low, high, smin, smax)
    slot = int(min(max((t_s[worst[1]] - mission_start) // slot_s, 0), n_slot - 2))
    return SpeedCheck(False, low, high, smin, smax, int(worst[0]), slot, float(speed[worst]))


# The plan keeps each slot's constant-acceleration curve margin_m from a zone (planner.keepout); the jerk-limited
# segments that join its slot states leave that curve by well under this (docs/design.md §6).
KEEPOUT_TOLERANCE_M = 1.0


def keepout_shortfall(sp: Setpoints, zones) -> tuple[int, int, float, float] | None:
    """The sampled setpoint (every phase: take-off, run-up, mission, stop) that comes deepest into a zone's margin
    beyond :data:`KEEPOUT_TOLERANCE_M`, as (zone from 0, uav, its mission time in s, clearance m); None if all keep out."""
    from planner.keepout import point_clearance_m

    worst = None
    for k, zone in enumerate(zones):
        for m in range(sp.n_uav):
            clear = point_clearance_m(zone, sp.pos_m[m][:, :2])
            i = int(np.argmin(clear))
            short = zone.margin_m - KEEPOUT_TOLERANCE_M - clear[i]
            if short > 0 and (worst is None or short > worst[0]):
                worst = (short, (k, m, float(sp.t_s[i]), float(clear[i])))
    return None if worst is None else worst[1]
