"""System model of docs/design.md §4, vectorised over slots × users × UAVs.

Array conventions (0-based everywhere):
  pos_m, vel_m_s, acc_m_s2: (n_uav, n_slot, 2), area frame, x east, y north;
  user_pos_m: (n_user, 2); task_bits: (n_slot, n_user);
  offload: (n_slot, n_user, n_uav) bool; cpu_hz: (n_slot, n_user, n_uav).
Gains, rates and delays are (n_slot, n_user, n_uav).

Planning uses the *average* channel (|h|² = 1, no shadowing); the dispatcher
samples it (Nakagami-w power and log-normal shadowing) — see :func:`channel_gain`.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from planner.instance import Instance
from planner.queueing import CAPACITY_RTOL, QueueState, admit
from planner.scenario import Channel, Propulsion, Scenario

__all__ = [
    "SPEED_OF_LIGHT_M_S",
    "airspeed_m_s",
    "Decisions",
    "Evaluation",
    "ListQueue",
    "Metrics",
    "Weights",
    "channel_gain",
    "dbm_to_w",
    "evaluate",
    "HARD_MISS_FACTOR",
    "infeasible_tasks",
    "load_factor",
    "los_probability",
    "objective_normalisers",
    "objective_weights",
    "overload_warning",
    "pathloss_linear",
    "queued_finish_reference",
    "queued_finish_s",
    "propulsion_power_w",
    "rate_bps",
    "uav_user_distance_m",
]

SPEED_OF_LIGHT_M_S = 299_792_458.0


def dbm_to_w(power_dbm: float | np.ndarray) -> float | np.ndarray:
    return 10.0 ** ((np.asarray(power_dbm, dtype=float) - 30.0) / 10.0)


def propulsion_power_w(speed_m_s: np.ndarray | float, prop: Propulsion) -> np.ndarray:
    """Rotary-wing propulsion power P(V) (Zeng 2019; paper eq. 11 without its stray ``|``)."""
    v = np.asarray(speed_m_s, dtype=float)
    v2 = v * v
    v0 = prop.induced_velocity_m_s
    blade = prop.blade_profile_power_w * (1.0 + 3.0 * v2 / prop.tip_speed_m_s**2)
    induced = prop.induced_power_w * np.sqrt(np.sqrt(1.0 + v2 * v2 / (4.0 * v0**4)) - v2 / (2.0 * v0**2))
    parasite = 0.5 * prop.fuselage_drag_ratio * prop.air_density_kg_m3 * prop.rotor_solidity * prop.rotor_disc_area_m2 * v2 * v
    return blade + induced + parasite


def airspeed_m_s(vel_m_s: np.ndarray, scenario: Scenario) -> np.ndarray:
    """‖v − w‖ for ground velocities (..., 2) in the scenario's forecast wind w (the ground speed in calm air)."""
    vel = np.asarray(vel_m_s, dtype=float)
    if scenario.wind.speed_m_s == 0:
        return np.linalg.norm(vel, axis=-1)
    return np.linalg.norm(vel - np.asarray(scenario.wind.vector_m_s), axis=-1)


def uav_user_distance_m(pos_m: np.ndarray, user_pos_m: np.ndarray, altitude_m: float) -> np.ndarray:
    """3-D distance, (n_slot, n_user, n_uav), from (n_uav, n_slot, 2) and (n_user, 2)."""
    diff = pos_m.transpose(1, 0, 2)[:, None, :, :] - user_pos_m[None, :, None, :]
    return np.sqrt(np.einsum("...k,...k->...", diff, diff) + altitude_m**2)


def los_probability(distance_m: np.ndarray, altitude_m: float, ch: Channel) -> np.ndarray:
    """Al-Hourani LoS probability with the elevation angle in degrees."""
    elevation_deg = np.degrees(np.arcsin(np.clip(altitude_m / distance_m, -1.0, 1.0)))
    return 1.0 / (1.0 + ch.los_a * np.exp(-ch.los_b * (elevation_deg - ch.los_a)))


def pathloss_linear(distance_m: np.ndarray, exponent: float, ch: Channel) -> np.ndarray:
    """(4π d0 f_c / c)² (d/d0)^β as a linear power ratio (≥ 1 beyond d0)."""
    free_space_ref = (4.0 * np.pi * ch.reference_distance_m * ch.carrier_hz / SPEED_OF_LIGHT_M_S) ** 2
    return free_space_ref * (distance_m / ch.reference_distance_m) ** exponent


def channel_gain(
    distance_m: np.ndarray,
    altitude_m: float,
    ch: Channel,
    rng: np.random.Generator | None = None,
    *,
    fading: bool = True,
    shadowing: bool = True,
) -> np.ndarray:
    """Channel power gain g (eq. 2–6), any shape.

    With ``rng=None`` the average channel (|h|² = 1, J = 0); otherwise |h|² is
    drawn from Gamma(w, 1/w) and J from N(0, σ²) in dB, per element and link
    type, unless ``fading``/``shadowing`` are switched off.
    """
    p_los = los_probability(distance_m, altitude_m, ch)
    g_los = 1.0 / pathloss_linear(distance_m, ch.pathloss_exp_los, ch)
    g_nlos = 1.0 / pathloss_linear(distance_m, ch.pathloss_exp_nlos, ch)
    if rng is not None:
        shape = np.shape(distance_m)
        if fading:
            g_los = g_los * rng.gamma(ch.nakagami_los, 1.0 / ch.nakagami_los, size=shape)
            g_nlos = g_nlos * rng.gamma(ch.nakagami_nlos, 1.0 / ch.nakagami_nlos, size=shape)
        if shadowing:
            g_los = g_los * 10.0 ** (-rng.normal(0.0, ch.shadowing_los_db, size=shape) / 10.0)
            g_nlos = g_nlos * 10.0 ** (-rng.normal(0.0, ch.shadowing_nlos_db, size=shape) / 10.0)
    return p_los * g_los + (1.0 - p_los) * g_nlos


def rate_bps(gain: np.ndarray, scenario: Scenario) -> np.ndarray:
    """Shannon rate B log2(1 + p g / σ²), no interference (as in the paper)."""
    snr = dbm_to_w(scenario.users.transmit_power_dbm) * gain / dbm_to_w(scenario.channel.noise_power_dbm)
    return scenario.channel.bandwidth_hz * np.log2(1.0 + snr)


# Under objective.deadlines = "hard" a miss costs HARD_MISS_FACTOR·(1 + w_T + w_E + w_K): more than
# the normalised terms of a whole plan can move, so no gain elsewhere buys a miss (docs/model.md).
HARD_MISS_FACTOR = 1e4


@dataclass(frozen=True)
class Weights:
    """Objective weights in SI units: ρ = delay_per_s·T + energy_per_j·E − bits_per_bit·K + miss_per_task·X.

    X is the number of missed deadlines; miss_per_task = 0 is the paper's ρ.
    """

    delay_per_s: float
    energy_per_j: float
    bits_per_bit: float
    miss_per_task: float = 0.0


def objective_normalisers(scenario: Scenario, instance: Instance) -> tuple[float, float, float, float]:
    """(T_ref s, E_ref J, K_ref bit, X_ref tasks): all-local delay, hover energy, all bits, the number of
    tasks; each 1 where it would be 0, and all 1 with ``objective.normalise = false``."""
    if not scenario.objective.normalise:
        return 1.0, 1.0, 1.0, 1.0
    work = instance.task_bits * instance.cycles_per_bit[None, :]
    t_ref = float(work.sum() / scenario.users.cpu_hz) or 1.0
    e_ref = float(scenario.uav.count * scenario.time.horizon_s * propulsion_power_w(0.0, scenario.propulsion)) or 1.0
    k_ref = float(instance.task_bits.sum()) or 1.0
    x_ref = float(np.count_nonzero(instance.task_bits > 0)) or 1.0
    return t_ref, e_ref, k_ref, x_ref


def objective_weights(scenario: Scenario, instance: Instance) -> Weights:
    """Weights scaled by the normalisers of :func:`objective_normalisers`; under ``deadlines = "hard"``
    the miss weight is at least the hard penalty."""
    obj = scenario.objective
    t_ref, e_ref, k_ref, x_ref = objective_normalisers(scenario, instance)
    w = Weights(obj.weight_delay / t_ref, obj.weight_energy / e_ref, obj.weight_bits / k_ref,
                obj.weight_miss / x_ref)
    if obj.deadlines == "hard":
        hard = HARD_MISS_FACTOR * (1.0 + obj.weight_delay + obj.weight_energy + obj.weight_bits)
        w = Weights(w.delay_per_s, w.energy_per_j, w.bits_per_bit, max(w.miss_per_task, hard))
    return w


def infeasible_tasks(scenario: Scenario, instance: Instance, pos_m: np.ndarray) -> list[list[int]]:
    """[slot, user] of every task that meets its deadline nowhere on this trajectory (n_uav, n_slot, 2):
    not on its device (W/f_u > τ) and not on any UAV at the whole f_max (D/R + W/f_max > τ)."""
    bits = instance.task_bits
    work = bits * instance.cycles_per_bit[None, :]
    dist = uav_user_distance_m(pos_m, instance.user_pos_m, scenario.uav.altitude_m)
    rate = rate_bps(channel_gain(dist, scenario.uav.altitude_m, scenario.channel), scenario)
    tau = instance.deadline_s[None, :] * (1 + 1e-9)
    with np.errstate(divide="ignore"):
        best_uav_s = (bits[:, :, None] / rate).min(axis=2) + work / scenario.uav.cpu_max_hz
    nowhere = (bits > 0) & (work / scenario.users.cpu_hz > tau) & (best_uav_s > tau)
    return [[int(n), int(u)] for n, u in zip(*np.nonzero(nowhere))]


@dataclass(frozen=True, eq=False)
class Decisions:
    """A complete plan's decision variables.

    pos_m, vel_m_s, acc_m_s2: (n_uav, n_slot, 2) trajectory Q and its dynamics.
    offload: (n_slot, n_user, n_uav) bool, the offloading A.
    cpu_hz: (n_slot, n_user, n_uav) CPU share F (0 where not offloaded).
    """

    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    offload: np.ndarray
    cpu_hz: np.ndarray


@dataclass(frozen=True)
class Metrics:
    objective: float
    delay_s: float
    uav_energy_j: float
    offloaded_bits: float
    deadline_misses: int
    flight_energy_j: float
    compute_energy_j: float
    tasks: int
    load_factor: float  # offered task cycles / the fleet's compute over the horizon; > 1: overloaded

    def to_dict(self) -> dict[str, float | int]:
        return dict(self.__dict__)


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Metrics plus the per-task arrays they came from.

    rate_bps: (n_slot, n_user, n_uav) average-channel rate.
    delay_s: (n_slot, n_user) delay of each task as decided (0 where no task).
    local_delay_s: (n_slot, n_user); offload_delay_s: (n_slot, n_user, n_uav) at the given cpu.
    missed: (n_slot, n_user) bool.
    """

    metrics: Metrics
    rate_bps: np.ndarray
    delay_s: np.ndarray
    local_delay_s: np.ndarray
    offload_delay_s: np.ndarray
    missed: np.ndarray


def load_factor(scenario: Scenario, instance: Instance) -> float:
    """Offered work over the fleet's compute: Σ D·C / (T · (U·f_u + M·f_max)); above 1 no plan keeps up."""
    work = float(np.sum(instance.task_bits * instance.cycles_per_bit[None, :]))
    capacity = scenario.users.count * scenario.users.cpu_hz + scenario.uav.count * scenario.uav.cpu_max_hz
    return work / (scenario.time.horizon_s * capacity)


def overload_warning(metrics: "Metrics") -> str | None:
    """One line for a mission whose offered work exceeds the fleet's compute, else None."""
    if metrics.load_factor <= 1.0:
        return None
    return (f"offered load {100 * metrics.load_factor:.0f} % of the fleet's compute: "
            "queues grow through the mission")


def queued_finish_s(scenario: Scenario, work_cycles: np.ndarray, offload: np.ndarray, cpu_hz: np.ndarray,
                    trans_s: np.ndarray, backlog: tuple | None = None) -> np.ndarray:
    """Finish time of every task under the queued model, (n_slot, n_user); NaN where there is no task.

    work_cycles: (n_slot, n_user), 0 where no task; offload, cpu_hz, trans_s: (n_slot, n_user, n_uav).
    Tasks are booked in release order (slot, then user) through :func:`planner.queueing.admit` — the
    dispatcher's emulated executor books flown tasks through the same function. backlog: the bookings at
    slot 0 (``Instance.backlog``, a replan's measured queues); None: idle processors.

    A processor on which no two consecutive tasks fit side by side (every device, and every server at
    the default weights, where each task holds f_max) is serial: admit then starts a task at the later
    of its ready time and the previous finish. Such processors are booked with that one ``max`` on
    floats instead of admit's state tuples — the same floats (tested against :func:`queued_finish_reference`),
    ten times faster; the others through :class:`ListQueue` (admit's floats on mutable lists). With a
    backlog every booking goes through admit.
    """
    if backlog is not None:
        return queued_finish_reference(scenario, work_cycles, offload, cpu_hz, trans_s, backlog)
    n_slot, n_user = work_cycles.shape
    dt = scenario.time.slot_s
    f_user, f_max = scenario.users.cpu_hz, scenario.uav.cpu_max_hz
    n_uav = offload.shape[2]
    finish = np.full((n_slot, n_user), np.nan)
    n_idx, u_idx = np.nonzero(work_cycles > 0)  # release order
    uav_of = np.where(offload.any(axis=2), offload.argmax(axis=2), -1)[n_idx, u_idx]
    on = uav_of >= 0
    m_safe = np.maximum(uav_of, 0)
    share = np.where(on, np.minimum(cpu_hz[n_idx, u_idx, m_safe], f_max), f_user)  # admit clips to capacity
    serial = _serial_servers(uav_of, share, n_uav, f_max)
    ready = n_idx * dt + np.where(on, trans_s[n_idx, u_idx, m_safe], 0.0)
    # A Python loop: each booking depends on the ones before it on the same processor.
    busy_dev = [-np.inf] * n_user
    busy_srv = [-np.inf] * n_uav
    servers = [ListQueue(f_max) for _ in range(n_uav)]
    out = []
    work = work_cycles[n_idx, u_idx]
    for u, m, r, w_c, s in zip(u_idx.tolist(), uav_of.tolist(), ready.tolist(), work.tolist(), share.tolist()):
        if m < 0:
            t = busy_dev[u]
            busy_dev[u] = f = (t if t > r else r) + w_c / s
        elif serial[m]:
            t = busy_srv[m]
            busy_srv[m] = f = (t if t > r else r) + w_c / s
        else:
            f = servers[m].admit(r, s, w_c)  # s: the share clipped as admit clips it
        out.append(f)
    finish[n_idx, u_idx] = out
    return finish


def _serial_servers(uav_of: np.ndarray, share_hz: np.ndarray, n_uav: int, capacity_hz: float) -> list[bool]:
    """(n_uav,) whether every task booked on the server (uav_of, share_hz: (n_task,) in booking order,
    shares clipped to the capacity) has a positive share and does not fit beside the one before it:
    admit then keeps one running job and starts each task at max(ready, the previous finish)."""
    on = uav_of >= 0
    m, s = uav_of[on], share_hz[on]
    order = np.argsort(m, kind="stable")
    m, s = m[order], s[order]
    fits_beside = (m[1:] == m[:-1]) & ~(s[1:] + s[:-1] > capacity_hz * (1.0 + CAPACITY_RTOL))
    bad = np.zeros(n_uav, dtype=bool)
    bad[m[1:][fits_beside]] = True
    bad[m[~(s > 0)]] = True  # admit raises for these: leave them to it
    return (~bad).tolist()


def queued_finish_reference(scenario: Scenario, work_cycles: np.ndarray, offload: np.ndarray, cpu_hz: np.ndarray,
                            trans_s: np.ndarray, backlog: tuple | None = None) -> np.ndarray:
    """:func:`queued_finish_s` by one admit call per task, the readable definition the fast path is tested against."""
    n_slot, n_user = work_cycles.shape
    dt = scenario.time.slot_s
    f_user, f_max = scenario.users.cpu_hz, scenario.uav.cpu_max_hz
    if backlog is None:
        servers, devices = [QueueState()] * offload.shape[2], [QueueState()] * n_user
    else:
        servers, devices = list(backlog[0]), list(backlog[1])
    finish = np.full((n_slot, n_user), np.nan)
    uav_of = np.where(offload.any(axis=2), offload.argmax(axis=2), -1)
    for n, u in zip(*np.nonzero(work_cycles > 0)):
        m = uav_of[n, u]
        if m < 0:
            _, finish[n, u], devices[u] = admit(devices[u], f_user, n * dt, f_user, work_cycles[n, u])
        else:
            _, finish[n, u], servers[m] = admit(servers[m], f_max, n * dt + trans_s[n, u, m], cpu_hz[n, u, m],
                                                work_cycles[n, u])
    return finish


class ListQueue:
    """One processor's bookings as :func:`planner.queueing.admit` makes them, on a mutable list: the same
    floats in the same order (tested against admit), without a new immutable state per booking. The
    planner's walks book hundreds of tasks per call, where admit's states cost more than its arithmetic.

    ``jobs``: the running tasks as (finish_s, share_hz), by finish; ``last_start_s``: the last start.
    While every running task holds the same share u (the planner's k tasks at f_max/k each), admit's
    sums of running shares depend only on how many run: a task of share u fits beside j of them iff
    j ≤ c(u), the largest j with Σⱼ u + u ≤ the capacity (summed by ``sum`` as admit sums, so the same
    comparison), and the start and the room come from the job list by index instead of by its sums."""

    __slots__ = ("capacity_hz", "limit_hz", "last_start_s", "jobs", "uniform_hz", "_fits")

    def __init__(self, capacity_hz: float, state: QueueState | None = None) -> None:
        self.capacity_hz = capacity_hz
        self.limit_hz = capacity_hz * (1.0 + CAPACITY_RTOL)
        self.last_start_s = -np.inf if state is None else state.last_start_s
        self.jobs = [] if state is None else list(state.running)
        shares = {s for _, s in self.jobs}
        self.uniform_hz = shares.pop() if len(shares) == 1 else None  # the running tasks' one share, if one
        self._fits: dict[float, int] = {}

    def _fits_beside(self, share: float) -> int:
        """c(share): how many running tasks of this share one more of it fits beside (admit's sums)."""
        c = self._fits.get(share)
        if c is None:
            c = 0
            while sum([share] * (c + 1)) + share <= self.limit_hz:
                c += 1
            self._fits[share] = c
        return c

    def admit(self, ready_s: float, share_hz: float, work_cycles: float) -> float:
        """Book one task as admit does; returns its finish (its start is ``last_start_s`` after the call)."""
        capacity = self.capacity_hz
        share = capacity if capacity < share_hz else share_hz  # min(share_hz, capacity), as admit takes it
        if not share > 0.0:
            raise ValueError(f"a task needs a positive CPU share (got {share_hz!r} Hz)")
        last = self.last_start_s
        t = last if last > ready_s else ready_s  # max(ready_s, last start)
        jobs = [j for j in self.jobs if j[0] > t]
        uniform = self.uniform_hz == share
        if jobs:
            if uniform:  # admit waits for one finish group after another until at most c run
                c = self._fits_beside(share)
                if len(jobs) > c:
                    t = jobs[len(jobs) - c - 1][0]
                    jobs = [j for j in jobs if j[0] > t]
            else:
                limit = self.limit_hz
                if share + min([s for _, s in jobs]) > limit:
                    t, jobs = jobs[-1][0], []  # fits beside none of them: admit's one step to the last finish
                else:
                    while jobs and sum([s for _, s in jobs]) + share > limit:
                        t = jobs[0][0]
                        jobs = [j for j in jobs if j[0] > t]
        finish = t + work_cycles / share
        self.uniform_hz = share if uniform or not jobs else None
        bisect.insort(jobs, (finish, share))
        self.last_start_s, self.jobs = t, jobs
        return finish

    def room_s(self, share_hz: float) -> float:
        """The earliest time from which a task of ``share_hz`` (≤ capacity) fits beside the running tasks
        that admit would still see (−inf: from the start): the finish before the first finish-value group
        whose suffix of shares, summed as admit sums them, leaves room. A task ready at t then starts at
        max(t, last start, room_s) — admit's start without its waiting loop."""
        jobs = self.jobs
        if not jobs:
            return -np.inf
        if self.uniform_hz == share_hz:  # the first group start p ≥ n − c, so the finish of job n − c − 1
            n, c = len(jobs), self._fits_beside(share_hz)
            return -np.inf if n <= c else jobs[n - c - 1][0]
        limit = self.limit_hz
        shares = [s for _, s in jobs]
        if share_hz + min(shares) > limit:  # fits beside none: every suffix is full
            return jobs[-1][0]
        before = -np.inf
        for p, (finish, _) in enumerate(jobs):
            if (p == 0 or finish > before) and sum(shares[p:]) + share_hz <= limit:  # before: the previous finish
                return before
            before = finish
        return before  # after every job: a share ≤ capacity always has room


def evaluate(scenario: Scenario, instance: Instance, decisions: Decisions, *, rate_bps_override: np.ndarray | None = None) -> Evaluation:
    """Totals and the normalised objective of eq. 14 plus the miss penalty, each task counted once.

    Under ``compute.occupancy = "queued"`` a task's delay runs from its release
    to its finish on a shared processor (waiting included, past the horizon if
    need be); under ``"per-slot"`` it is the paper's own service time.
    """
    bits = instance.task_bits  # (N, U)
    work = bits * instance.cycles_per_bit[None, :]
    has_task = bits > 0
    if rate_bps_override is None:
        dist = uav_user_distance_m(decisions.pos_m, instance.user_pos_m, scenario.uav.altitude_m)
        rate = rate_bps(channel_gain(dist, scenario.uav.altitude_m, scenario.channel), scenario)
    else:
        rate = rate_bps_override
    offload = decisions.offload.astype(bool) & has_task[:, :, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        comp_s = np.where(offload, work[:, :, None] / decisions.cpu_hz, 0.0)
        trans_s = np.where(offload, bits[:, :, None] / rate, 0.0)
        offload_delay = np.where(offload, comp_s + trans_s, 0.0)
    local_delay = work / scenario.users.cpu_hz
    is_off = offload.any(axis=2)
    if scenario.compute.occupancy == "queued":
        release_s = np.arange(bits.shape[0])[:, None] * scenario.time.slot_s
        delay = np.where(has_task, queued_finish_s(scenario, work, offload, decisions.cpu_hz, trans_s, instance.backlog) - release_s, 0.0)
    else:
        delay = np.where(is_off, offload_delay.sum(axis=2), np.where(has_task, local_delay, 0.0))
    missed = has_task & (delay > instance.deadline_s[None, :] * (1 + 1e-9))

    speed = airspeed_m_s(decisions.vel_m_s, scenario)  # (M, N), the ground speed in calm air
    flight_j = float(propulsion_power_w(speed, scenario.propulsion).sum() * scenario.time.slot_s)
    compute_j = float(np.sum(np.where(offload, scenario.uav.switched_capacitance * decisions.cpu_hz**2 * work[:, :, None], 0.0)))
    offloaded_bits = float(np.sum(np.where(is_off, bits, 0.0)))
    delay_total = float(delay.sum())
    w = objective_weights(scenario, instance)
    energy = flight_j + compute_j
    misses = int(missed.sum())
    objective = (w.delay_per_s * delay_total + w.energy_per_j * energy - w.bits_per_bit * offloaded_bits
                 + w.miss_per_task * misses)
    metrics = Metrics(
        objective=float(objective),
        delay_s=delay_total,
        uav_energy_j=energy,
        offloaded_bits=offloaded_bits,
        deadline_misses=misses,
        flight_energy_j=flight_j,
        compute_energy_j=compute_j,
        tasks=int(has_task.sum()),
        load_factor=load_factor(scenario, instance),
    )
    return Evaluation(metrics, rate, delay, local_delay, offload_delay, missed)
