"""P1.3: UAV trajectories by successive convex approximation (SCA).

With the offloading A and CPU shares F fixed, each SCA step solves one convex
conic program, assembled directly as sparse conic data (no modelling-layer
compile per step) and handed to Clarabel (default) or SCS:

* transmission delay D/R: R is convex in z = ‖q − w‖² + H² (with p_LoS frozen
  at the current point), so the tangent R_lb(z) ≤ R(z) is concave in q and
  t ≥ D/R_lb is a rotated second-order cone;
* induced power Pi·(…)^½ → Pi·y with y⁻² ≤ y_r² + 2y_r(y − y_r) + (2v_rᵀv − ‖v_r‖²)/v0²,
  and the parasite term ‖v‖³ on the speed epigraph, each a tower of two 3-dim
  second-order cones (symmetric cones, which Clarabel solves to full accuracy
  where its power-cone steps stalled);
* V_max, a_max, the acceleration-jump bound and the per-slot distance stay
  exact (SOC); V_min and separation are linearised (inner approximations —
  the paper's eq. 36 sign fixed); V_min holds inside each slot as well, at
  the interior points of :func:`interior_speed_floor` (the paper bounds only the
  slot boundaries, where constant acceleration between two boundary speeds
  of V_min dips below it mid-slot; the flight's setpoints follow the plan's
  slots, so the dip would be flown);
* offloaded tasks keep their deadlines, R_lb ≥ D/(τ − W/f);
* a box trust region, and a step is accepted only if the *true* objective
  drops and the true constraints hold; otherwise the region shrinks;
* stop rule: the SCA ends once a step's *predicted* gain (the surrogate at the
  current point, where it is exact, minus the step's optimum) is below the
  tolerance, accepted or not. The trust regions are nested boxes around the
  same point, so every smaller region predicts no more: shrinking and solving
  again is futile. Under ``compute.occupancy = "queued"`` that is where the
  solves went: once the trajectory is at the step's own fixed point, the
  candidates differ by solver round-off and change ρ by < 1e-9, and the loop
  halved the region down to 1 m, 5–16 solves per plan;
* separation rows only where they can bind (:mod:`planner.separation`);
* no-fly zones: per zone, UAV and slot one linearised half-plane for the slot's hull (:mod:`planner.keepout`);
  the same step with a slack on those rows is the feasibility phase that clears a start loop (:mod:`planner.restore`).

Internal units: positions in hectometres, rates in Mbit/s, sizes in Mbit, so
the conic data is well scaled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from planner.conic import Conic, add_cones3, add_difference_cones, affine
from planner.constraints import check_constraints
from planner.instance import Instance
from planner.keepout import keepout_rows
from planner.model import (Decisions, Evaluation, airspeed_m_s, dbm_to_w, evaluate, los_probability,
                           objective_weights, pathloss_linear, propulsion_power_w)
from planner.scenario import Scenario
from planner.separation import SeparationRows, separation_candidates, separation_rows, violated_rows
from planner.solvers import MODEL_BACKEND, ConicSession, SolveStatus, conic_backend

__all__ = ["ACCEL_MARGIN", "RateTangent", "ScaResult", "StepSolution", "StepStatus", "induced_bound", "induced_y",
           "interior_speed_floor", "objective_scale", "optimise_trajectory", "planned_accel_max_m_s2", "rate_tangent",
           "solve_step", "step_objective_at", "step_problem", "unpack_step"]

_L = 100.0  # metres per internal length unit
_V = 10.0  # m/s per internal speed unit (velocities and the speed epigraph w)
_MBIT = 1e6
_FAMILIES_Q = ("speed_max", "speed_min", "accel_max", "accel_jump", "dynamics", "slot_distance",
               "separation", "periodic", "area", "offload_deadline", "no_fly")


@dataclass(frozen=True, eq=False)
class RateTangent:
    """R_lb(z) = c0 + c1·z (bit/s, z in m²) at z_r; value/slope are R(z_r), R'(z_r)."""

    c0: np.ndarray
    c1: np.ndarray
    value: np.ndarray
    p_los: np.ndarray


def _rate_and_slope(z: np.ndarray, p_los: np.ndarray, scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    ch = scenario.channel
    snr_per_gain = dbm_to_w(scenario.users.transmit_power_dbm) / dbm_to_w(ch.noise_power_dbm)
    d = np.sqrt(z)
    g_los = p_los / pathloss_linear(d, ch.pathloss_exp_los, ch)
    g_nlos = (1 - p_los) / pathloss_linear(d, ch.pathloss_exp_nlos, ch)
    gain = g_los + g_nlos
    dgain_dz = -(ch.pathloss_exp_los / 2) * g_los / z - (ch.pathloss_exp_nlos / 2) * g_nlos / z
    rate = ch.bandwidth_hz * np.log2(1 + snr_per_gain * gain)
    slope = ch.bandwidth_hz / np.log(2) * snr_per_gain * dgain_dz / (1 + snr_per_gain * gain)
    return rate, slope


def rate_tangent(z_r_m2: np.ndarray, scenario: Scenario, p_los: np.ndarray | None = None) -> RateTangent:
    """Tangent of R(z) at z_r with p_LoS frozen (by default at its value at z_r)."""
    z_r = np.asarray(z_r_m2, dtype=float)
    if p_los is None:
        p_los = los_probability(np.sqrt(z_r), scenario.uav.altitude_m, scenario.channel)
    value, slope = _rate_and_slope(z_r, p_los, scenario)
    return RateTangent(value - slope * z_r, slope, value, p_los)


def induced_bound(y: np.ndarray, v: np.ndarray, y_r: np.ndarray, v_r: np.ndarray, v0: float) -> np.ndarray:
    """Affine lower bound of y² + ‖v‖²/v0² at (y_r, v_r); v shapes (..., 2)."""
    return y_r**2 + 2 * y_r * (y - y_r) + (2 * np.sum(v_r * v, axis=-1) - np.sum(v_r * v_r, axis=-1)) / v0**2


def induced_y(speed: np.ndarray, v0: float) -> np.ndarray:
    v2 = speed**2
    return np.sqrt(np.sqrt(1 + v2**2 / (4 * v0**4)) - v2 / (2 * v0**2))


@dataclass(frozen=True, eq=False)
class ScaResult:
    decisions: Decisions
    objective: float
    iterations: int  # convex solves
    accepted: int
    solver_s: float
    objective_history: tuple[float, ...]
    statuses: tuple[StepStatus, ...] = ()  # one per convex solve
    # The stop rule ended the call at the initial trust region: the last solve predicted no gain from
    # `decisions` (then a call on them repeats it and stops) or from a point it left by less than tol.
    settled: bool = False
    evaluation: Evaluation | None = None  # evaluate() of `decisions`, so the caller need not repeat it


StepStatus = SolveStatus  # how each SCA step's convex solve ended (planner.solvers)


def _solve_conic(P, q, A, b, n_zero, n_nonneg, soc_dims, backend, session: ConicSession | None = None):
    """Returns (x or None, solve time in s, StepStatus, the solver's own status text).

    Without Clarabel's iterative refinement: the step's data is scaled to ~1 (module text), every step
    from the default scenario to M39 ends Solved without it, the plans' ρ move by round-off (< 1e-13
    on the default scenario, docs/results.md) and each solve takes a third less. ``session``: the
    solver of the steps before (one :func:`optimise_trajectory` call), which a step with their
    sparsity pattern reuses."""
    if session is None or session.backend != backend:
        session = ConicSession(backend, refine=False)
    sol = session.solve(P, q, A, b, n_zero=n_zero, n_nonneg=n_nonneg, soc_dims=soc_dims)
    return sol.x, sol.solve_s, sol.status, sol.text


def step_problem(scenario: Scenario, instance: Instance, d: Decisions, trust_m: float, w,
                  separation: SeparationRows | None = None, restore_m: float | None = None):
    """Assemble the convex step at the current point d. Returns data and unpacking indices.

    separation: the separation rows to state (None: every pair in every slot). restore_m: the feasibility
    phase (:mod:`planner.restore`) instead: each keep-out row gets a slack r ≥ 0 and asks restore_m more
    clearance, and the objective is Σ r plus a small pull towards d (w unused)."""
    uav, dt = scenario.uav, scenario.time.slot_s
    prop = scenario.propulsion
    M, N = uav.count, scenario.time.n_slots
    H = uav.altitude_m
    q_r = d.pos_m / _L
    v_r = d.vel_m_s
    speed_r = np.linalg.norm(v_r, axis=2)
    # Propulsion is priced at the airspeed v − c in the forecast wind c: affine in v, so every
    # propulsion term keeps its cone form with v − c in place of v (c = 0 is the calm step, unchanged).
    c = np.asarray(scenario.wind.vector_m_s) if scenario.wind.speed_m_s > 0 else None
    air_r = v_r if c is None else v_r - c
    air_speed_r = speed_r if c is None else np.linalg.norm(air_r, axis=2)
    y_r = induced_y(air_speed_r, prop.induced_velocity_m_s)

    # Offloaded pairs k = (n, u, m) — the only ones whose rate matters.
    kn, ku, km = np.nonzero(d.offload & (instance.task_bits[:, :, None] > 0))
    K = len(kn)

    # Variable layout.
    n_q = M * N * 2
    o_q, o_v = 0, n_q
    o_a = o_v + n_q
    o_y = o_a + M * (N - 1) * 2
    o_w = o_y + M * N
    o_s = o_w + M * N
    o_u = o_s + M * N
    o_p = o_u + M * N
    o_t = o_p + M * N
    o_e = o_t + K
    o_wa = o_e + K  # airspeed epigraph ‖v − c‖ ≤ w_a (wind only)
    o_r = o_wa + (M * N if c is not None else 0)  # keep-out slacks (restore_m only)
    ko = keepout_rows(scenario.no_fly, d.pos_m, v_r, dt, np.sqrt(2) * trust_m + uav.speed_max_m_s * dt)
    n_var = o_r + (len(ko) if restore_m is not None else 0)
    iq = o_q + np.arange(n_q).reshape(M, N, 2)
    iv = o_v + np.arange(n_q).reshape(M, N, 2)
    ia = o_a + np.arange(M * (N - 1) * 2).reshape(M, N - 1, 2)
    iy = o_y + np.arange(M * N).reshape(M, N)
    iw = o_w + np.arange(M * N).reshape(M, N)
    i_s = o_s + np.arange(M * N).reshape(M, N)
    iu = o_u + np.arange(M * N).reshape(M, N)  # induced-power tower: ũ ≥ 1/ỹ
    ip = o_p + np.arange(M * N).reshape(M, N)  # parasite tower: p̃ ≥ ω²
    it = o_t + np.arange(K)
    ie = o_e + np.arange(K)
    i_wa = o_wa + np.arange(M * N).reshape(M, N) if c is not None else iw

    con = Conic()
    # --- zero cone: dynamics (1a, 1b) and fixed periodic start/end.
    cols = np.stack([iq[:, 1:], iq[:, :-1], iv[:, :-1], ia], axis=-1).reshape(-1, 4)
    con.add(cols, np.tile([1.0, -1.0, -dt * _V / _L, -0.5 * dt**2 / _L], (len(cols), 1)), np.zeros(len(cols)))
    cols = np.stack([iv[:, 1:], iv[:, :-1], ia], axis=-1).reshape(-1, 3)
    con.add(cols, np.tile([1.0, -1.0, -dt / _V], (len(cols), 1)), np.zeros(len(cols)))
    start = np.asarray(uav.start_pos_m) / _L
    ends = np.stack([iq[:, 0], iq[:, -1]], axis=1)  # (M, 2, 2)
    pinned = np.stack([start, np.asarray(uav.end_pos_m or uav.start_pos_m) / _L], axis=1)  # q_I, q_F
    con.add(ends.reshape(-1, 1), np.ones((ends.size, 1)), pinned.reshape(-1))
    n_zero = con.n_rows

    # --- nonnegative cone (A x ≤ b).
    size = np.array([scenario.area.size_x_m, scenario.area.size_y_m]) / _L
    flat_q = iq.reshape(-1, 1)
    upper = np.minimum(np.broadcast_to(size, q_r.shape), q_r + trust_m / _L).reshape(-1)
    lower = np.maximum(0.0, q_r - trust_m / _L).reshape(-1)
    con.add(flat_q, np.ones_like(flat_q, dtype=float), upper)
    con.add(flat_q, -np.ones_like(flat_q, dtype=float), -lower)
    con.add(iw.reshape(-1, 1), np.ones((M * N, 1)), np.full(M * N, uav.speed_max_m_s / _V))
    if uav.speed_min_m_s > 0:
        unit = v_r / np.maximum(speed_r, 1e-9)[..., None]
        con.add(iv.reshape(-1, 2), -unit.reshape(-1, 2), np.full(M * N, -uav.speed_min_m_s / _V))
        # V_min inside each slot too: at s = k/K the velocity is (1 − s)·v[n] + s·v[n+1] (constant
        # acceleration), linearised like the boundary rows; the flight's setpoints follow it (docs/design.md §6).
        floor, s_k = interior_speed_floor(scenario)
        if len(s_k) and N > 1:
            v_in = (1 - s_k)[:, None] * v_r[:, :-1, None] + s_k[:, None] * v_r[:, 1:, None]  # (M, N−1, K−1, 2)
            unit = v_in / np.maximum(np.linalg.norm(v_in, axis=-1), 1e-9)[..., None]
            shape = unit.shape[:3]
            cols = np.concatenate([np.broadcast_to(iv[:, :-1, None], unit.shape),
                                   np.broadcast_to(iv[:, 1:, None], unit.shape)], axis=-1).reshape(-1, 4)
            vals = -np.concatenate([(1 - s_k)[:, None] * unit, s_k[:, None] * unit], axis=-1).reshape(-1, 4)
            con.add(cols, vals, np.full(int(np.prod(shape)), -floor / _V))
    if M > 1:
        # The linearised separation rows (planner.separation): all of them unless the caller chose
        # the ones that can bind.
        rows = separation_rows(q_r, uav.separation_min_m / _L) if separation is None else separation
        if len(rows):
            cols = np.concatenate([iq[rows.i, rows.n], iq[rows.j, rows.n]], axis=-1)
            con.add(cols, np.concatenate([-rows.unit, rows.unit], axis=-1), rows.b)
    if len(ko):  # keep-out rows uᵀx ≥ β at q[n], q[n+1] and q[n] + v[n]·dt/2 (planner.keepout); rows with
        # more slack than a hull point can move in this step cannot bind and are left out
        qv = [np.concatenate([iq[ko.uav, ko.slot + j], iv[ko.uav, ko.slot]], -1) for j in (0, 1, 0)]
        u = -ko.unit
        vals = [np.concatenate([u, u * s], -1) for s in (0.0, 0.0, 0.5 * dt * _V / _L)]
        if restore_m is None:
            con.add(np.stack(qv, 1).reshape(-1, 4), np.stack(vals, 1).reshape(-1, 4), np.repeat(-ko.beta / _L, 3))
        else:  # −uᵀx − r ≤ −(β + restore_m), one slack r per row shared by its three hull points; r ≥ 0
            ir = o_r + np.arange(len(ko))
            cols = np.concatenate([np.stack(qv, 1), np.repeat(ir[:, None, None], 3, 1)], -1).reshape(-1, 5)
            vals = np.concatenate([np.stack(vals, 1), -np.ones((len(ko), 3, 1))], -1).reshape(-1, 5)
            con.add(cols, vals, np.repeat(-(ko.beta + restore_m) / _L, 3))
            con.add(ir[:, None], -np.ones((len(ko), 1)), np.zeros(len(ko)))
    # Rate tangents and deadline rows R_lb ≥ D/(τ − W/f).
    bits = instance.task_bits[kn, ku]
    work = bits * instance.cycles_per_bit[ku]
    z_r = np.sum((d.pos_m[km, kn] - instance.user_pos_m[ku]) ** 2, axis=-1) + H**2
    tan = rate_tangent(z_r, scenario)
    # Each pair's variables are scaled by their values at the current point, so they are ~1:
    # e = e_ref·ẽ (squared horizontal distance, hm²), t = t_ref·t̃ (s), and the rate
    # r = r_ref·(ρ0 + ρ1·ẽ) with r_ref the current rate (Mbit/s), so ρ0 + ρ1 = 1 at e_ref.
    e_r = (z_r - H**2) / _L**2
    e_ref = np.maximum(e_r, 1.0)
    r_ref = tan.value / _MBIT
    rho0 = (tan.c0 + tan.c1 * H**2) / _MBIT / r_ref
    rho1 = tan.c1 * _L**2 * e_ref / _MBIT / r_ref  # negative
    t_ref = bits / _MBIT / r_ref
    slack_s = instance.deadline_s[ku] - work / d.cpu_hz[kn, ku, km]
    r_min = bits / _MBIT / np.maximum(slack_s, 1e-9) / r_ref
    if K:
        # R_lb ≥ r_min as ẽ ≤ (ρ0 − r_min)/(−ρ1). Rows that cannot bind inside the trust region
        # (e ≤ (‖q_r − w‖ + √2·trust)²) are left out.
        e_bound = (rho0 - r_min) / np.maximum(-rho1, 1e-300)
        reach = (np.sqrt(e_r) + np.sqrt(2) * trust_m / _L) ** 2 / e_ref
        binds = e_bound < reach
        if binds.any():
            con.add(ie[binds].reshape(-1, 1), np.ones((int(binds.sum()), 1)), e_bound[binds])
    n_nonneg = con.n_rows - n_zero

    # --- second-order cones.
    soc_dims: list[int] = []
    # speed epigraph ‖v‖ ≤ w
    cols = np.stack([iw, iv[..., 0], iv[..., 1]], axis=-1).reshape(-1, 1)
    con.add(cols, -np.ones((len(cols), 1)), np.zeros(len(cols)))
    soc_dims += [3] * (M * N)
    if c is not None:  # airspeed epigraph ‖v − c‖ ≤ w_a
        cols = np.stack([i_wa, iv[..., 0], iv[..., 1]], axis=-1).reshape(-1, 1)
        con.add(cols, -np.ones((len(cols), 1)), np.tile([0.0, -c[0] / _V, -c[1] / _V], M * N))
        soc_dims += [3] * (M * N)
    # ‖a‖ ≤ a_max
    cols = np.stack([ia[..., 0], ia[..., 0], ia[..., 1]], axis=-1).reshape(-1, 1)
    vals = np.tile([0.0, -1.0, -1.0], M * (N - 1)).reshape(-1, 1)
    con.add(cols, vals, np.tile([planned_accel_max_m_s2(scenario), 0.0, 0.0], M * (N - 1)))
    soc_dims += [3] * (M * (N - 1))
    jump = 0.5 * uav.jerk_max_m_s3 * dt
    if jump < 2 * uav.accel_max_m_s2 and N > 2:  # otherwise ‖a‖ ≤ a_max implies it
        soc_dims += add_difference_cones(con, ia, jump)
    soc_dims += add_difference_cones(con, iq, uav.speed_max_m_s * dt / _L)  # ‖q[n+1] − q[n]‖ ≤ V_max dt
    if K:
        # ẽ ≥ ‖q − w‖²/e_ref:  ‖(2(q − w)/√e_ref, ẽ − 1)‖ ≤ ẽ + 1
        root = np.sqrt(e_ref)
        w_u = instance.user_pos_m[ku] / _L / root[:, None]
        qk = iq[km, kn]  # (K, 2)
        cols = np.stack([ie, qk[:, 0], qk[:, 1], ie], axis=-1).reshape(-1, 1)
        vals = np.stack([-np.ones(K), -2 / root, -2 / root, -np.ones(K)], axis=-1).reshape(-1, 1)
        b = np.stack([np.ones(K), -2 * w_u[:, 0], -2 * w_u[:, 1], -np.ones(K)], axis=-1).reshape(-1)
        con.add(cols, vals, b)
        soc_dims += [4] * K
        # t·r ≥ D as t̃·r̃ ≥ 1 with r̃ = ρ0 + ρ1·ẽ:  ‖(2, t̃ − r̃)‖ ≤ t̃ + r̃
        cols = np.stack([np.stack([it, ie], -1), np.stack([it, ie], -1), np.stack([it, ie], -1)], axis=1).reshape(-1, 2)
        vals = np.stack([np.stack([-np.ones(K), -rho1], -1), np.zeros((K, 2)), np.stack([-np.ones(K), rho1], -1)], axis=1).reshape(-1, 2)
        b = np.stack([rho0, np.full(K, 2.0), -rho0], axis=-1).reshape(-1)
        con.add(cols, vals, b)
        soc_dims += [3] * K

    # --- the two propulsion terms, as towers of 3-dim second-order cones. A power cone states
    # each in one row triple, but Clarabel's steps on that nonsymmetric cone stall short of full
    # accuracy at the large sizes (M 6, U 40, N 100 ended AlmostSolved); the symmetric towers solve
    # to full accuracy, as cvxpy's own canonicalisation of the same terms (planner.cvx_reference) does.
    v0 = prop.induced_velocity_m_s
    ones = np.ones((M, N))
    # Induced power: y² L(y, v) ≥ 1, scaled to ~1 at the current point as y = y_r·ỹ and L̃ = y_r²·L
    # (y_r² + ‖v_r‖²/v0² = 1/y_r², so ỹ = L̃ = 1 there); with ũ: ũ·ỹ ≥ 1 and ũ² ≤ L̃.
    # With wind the linearisation is in the airspeed a = v − c: 2a_rᵀa − ‖a_r‖² = 2a_rᵀv − 2a_rᵀc − ‖a_r‖².
    yr2 = y_r**2
    shift = 0.0 if c is None else 2 * (air_r @ c)
    l_const = -yr2 * (yr2 + (air_speed_r**2 + shift) / v0**2)
    l_terms = [(iy, 2 * yr2**2), (iv[..., 0], 2 * yr2 * air_r[..., 0] * _V / v0**2),
               (iv[..., 1], 2 * yr2 * air_r[..., 1] * _V / v0**2)]
    add_cones3(con, affine(0.0, (iu, ones), (iy, ones)), affine(2.0), affine(0.0, (iu, ones), (iy, -ones)))
    add_cones3(con, affine(l_const + 1, *l_terms), affine(0.0, (iu, 2 * ones)), affine(l_const - 1, *l_terms))
    # Parasite power ‖v‖³ = w_c³·s̃ with w_c the current speed (≥ 1 m/s) and ω = w/w_c:
    # ω³ ≤ s̃ as p̃ ≥ ω² and p̃² ≤ s̃·ω.
    w_c = np.maximum(air_speed_r, 1.0)
    omega = (i_wa, _V / w_c)
    add_cones3(con, affine(1.0, (ip, ones)), affine(0.0, (omega[0], 2 * omega[1])), affine(-1.0, (ip, ones)))
    add_cones3(con, affine(0.0, (i_s, ones), omega), affine(0.0, (ip, 2 * ones)),
                affine(0.0, (i_s, ones), (omega[0], -omega[1])))
    soc_dims += [3] * (4 * M * N)

    A, b = con.matrix(n_var)
    if restore_m is not None:  # Σ r (hm) + ε‖q − q_r‖²: the pull keeps the rest of the loop where it was
        qvec, p_diag = np.zeros(n_var), np.zeros(n_var)
        qvec[o_r:] = 1.0
        qvec[iq.reshape(-1)] = -2 * _RESTORE_PULL * q_r.reshape(-1)
        p_diag[iq.reshape(-1)] = 2 * _RESTORE_PULL
        return (sp.diags(p_diag, format="csc"), qvec, A, b, n_zero, n_nonneg, soc_dims), (iq, iv, ia)
    scale = objective_scale(scenario, w)
    parasite = 0.5 * prop.fuselage_drag_ratio * prop.air_density_kg_m3 * prop.rotor_solidity * prop.rotor_disc_area_m2
    qvec = np.zeros(n_var)
    qvec[iy.reshape(-1)] = scale * w.energy_per_j * dt * prop.induced_power_w * y_r.reshape(-1)
    qvec[i_s.reshape(-1)] = scale * w.energy_per_j * dt * parasite * (w_c**3).reshape(-1)
    qvec[it] = scale * w.delay_per_s * t_ref
    p_diag = np.zeros(n_var)
    blade = scale * w.energy_per_j * dt * prop.blade_profile_power_w * 3 / prop.tip_speed_m_s**2
    p_diag[iv.reshape(-1)] = blade * 2 * _V**2
    if c is not None:  # ‖_V·ṽ − c‖² = _V²‖ṽ‖² − 2_V·cᵀṽ + ‖c‖²
        qvec[iv[..., 0].reshape(-1)] += blade * (-2 * _V * c[0])
        qvec[iv[..., 1].reshape(-1)] += blade * (-2 * _V * c[1])
    P = sp.diags(p_diag, format="csc")
    return (P, qvec, A, b, n_zero, n_nonneg, soc_dims), (iq, iv, ia)


ACCEL_MARGIN = 0.01
_RESTORE_PULL = 1e-3  # per hm² of move: small next to a metre of shortfall (0.01 hm), so it only breaks ties


def planned_accel_max_m_s2(scenario: Scenario) -> float:
    """The acceleration the SCA step lets a plan use: a_max less :data:`ACCEL_MARGIN`.

    The flight's jerk-limited segments (docs/design.md §6) join the plan's slot states, whose acceleration
    jumps at every boundary; ruckig meets them with a little more acceleration inside the slot than the plan's
    constant one. A plan that rides a_max exactly (a tight turn into a headwind does) leaves it none, and its
    segment misses the slot by a few ms (2.001–2.004 s of 2 s on the default scenario in 8 m/s wind, seeds 0–4);
    1 % of a_max is enough there. Calm default plans stay far below a_max (1.3 of 5 m/s²)."""
    return scenario.uav.accel_max_m_s2 * (1.0 - ACCEL_MARGIN)


def interior_speed_floor(scenario: Scenario) -> tuple[float, np.ndarray]:
    """The speed floor inside each slot and the fractions s = k/K of the slot where the step imposes it.

    The mission promises V_min − tol at every setpoint (tol the flight's speed tolerance). The plan's
    own motion (constant acceleration per slot) takes half of that: the floor is V_min − tol/4 at the
    K − 1 interior points, and since ‖v‖² is a convex quadratic in time with curvature 2‖a‖² ≤ 2a_max²,
    between points h = dt/K apart it dips at most a_max²h²/4 (in m²/s²) below the floor squared; K
    (2 … 16) is the smallest that keeps that dip within another tol/4. The jerk-limited setpoints
    (mecflight, docs/design.md §6) keep the remaining tol/2. Returns (floor_m_s, (K − 1,) fractions);
    no fractions when there is no V_min.
    """
    uav = scenario.uav
    v_min, a_max, dt = uav.speed_min_m_s, uav.accel_max_m_s2, scenario.time.slot_s
    if v_min <= 0:
        return 0.0, np.zeros(0)
    quarter = scenario.flight.speed_tolerance_m_s / 4
    floor = max(v_min - quarter, 0.5 * v_min)
    dip = min(quarter, 0.5 * floor)
    h_max = 2 * math.sqrt(floor**2 - (floor - dip) ** 2) / max(a_max, 1e-9)
    k = 16 if h_max <= 0 else int(min(16, max(2, math.ceil(dt / h_max - 1e-9))))
    return floor, np.arange(1, k) / k


def step_objective_at(scenario: Scenario, instance: Instance, d: Decisions, w) -> float:
    """The step's objective at its own linearisation point d (the surrogate is exact there):
    objective_scale × (w_E·(flight energy − the blade profile's constant P0·dt per UAV-slot)
    + w_T·Σ upload time of the offloaded tasks). Its difference to the step's optimum is the
    step's predicted gain (:func:`optimise_trajectory` stops once that is below its tolerance)."""
    prop, dt, H = scenario.propulsion, scenario.time.slot_s, scenario.uav.altitude_m
    speed = airspeed_m_s(d.vel_m_s, scenario)
    # The step leaves out constants: P0·dt per UAV-slot, and in wind the blade term's 3P0‖c‖²/U²·dt.
    calm = prop.blade_profile_power_w * (1 + 3 * scenario.wind.speed_m_s**2 / prop.tip_speed_m_s**2)
    flight = np.sum(propulsion_power_w(speed, prop) - calm) * dt
    kn, ku, km = np.nonzero(d.offload & (instance.task_bits[:, :, None] > 0))
    z = np.sum((d.pos_m[km, kn] - instance.user_pos_m[ku]) ** 2, axis=-1) + H**2
    upload = np.sum(instance.task_bits[kn, ku] / rate_tangent(z, scenario).value)
    return float(objective_scale(scenario, w) * (w.energy_per_j * flight + w.delay_per_s * upload))


def objective_scale(scenario: Scenario, w) -> float:
    """The step's objective is ρ's Q-dependent part times this: one UAV-slot of hover costs ~1."""
    prop = scenario.propulsion
    hover = w.energy_per_j * scenario.time.slot_s * (prop.blade_profile_power_w + prop.induced_power_w)
    return 1.0 / hover if hover > 0 else 1.0 / max(w.delay_per_s, 1e-300)


@dataclass(frozen=True, eq=False)
class StepSolution:
    """One convex SCA step: the new trajectory (None if the solve failed), the step's optimal
    objective (ρ's surrogate times :func:`objective_scale`), the status and the solve time
    (summed over the rounds of separation rows, :func:`solve_step`). ``watch``: the keys of the
    separation rows that were stated (:class:`planner.separation.SeparationRows`), for the next step."""

    decisions: Decisions | None
    objective: float
    status: StepStatus
    solver_status: str
    solve_s: float
    rounds: int = 1
    watch: np.ndarray | None = None


def solve_step(scenario: Scenario, instance: Instance, d: Decisions, trust_m: float,
               backend: str = "clarabel", watch: np.ndarray | None = None,
               all_pairs: bool = False, session: ConicSession | None = None) -> StepSolution:
    """Assemble and solve one SCA step at the point d (the fast path, conic data built directly).

    Separation rows are stated only where they can bind (planner.separation): the rows the trust
    region does not imply, added round by round where the solution violates them, starting from
    those in ``watch`` (keys from an earlier step). The result is the optimum of the step with every
    row; ``all_pairs`` states every row at once instead (the reference the tests compare with).
    ``session``: a solver to reuse where the sparsity pattern allows (:class:`planner.solvers.ConicSession`).
    """
    w = objective_weights(scenario, instance)
    if all_pairs or scenario.uav.count < 2:
        return _solve_rows(scenario, instance, d, trust_m, w, backend, None, session)
    separation_hm = scenario.uav.separation_min_m / _L
    candidates = separation_candidates(d.pos_m / _L, trust_m / _L, separation_hm)
    active = violated_rows(candidates, d.pos_m / _L)[0]  # pairs already about to bind
    if watch is not None:
        active |= np.isin(candidates.key, watch)
    solve_s, rounds = 0.0, 0
    while True:
        rounds += 1
        complete = rounds > _SEPARATION_ROUNDS  # then every candidate row, in one last solve
        if complete:
            active[:] = True
        step = _solve_rows(scenario, instance, d, trust_m, w, backend, candidates.subset(active), session)
        solve_s += step.solve_s
        if step.decisions is None:
            break
        add, violated = violated_rows(candidates, step.decisions.pos_m / _L)
        if not violated or complete or not (add & ~active).any():
            break
        active |= add
    return StepSolution(step.decisions, step.objective, step.status, step.solver_status, solve_s, rounds,
                        candidates.key[active])


_SEPARATION_ROUNDS = 6  # rounds of added rows before the step states every candidate row


def _solve_rows(scenario, instance, d, trust_m, w, backend, separation, session=None) -> StepSolution:
    data, idx = step_problem(scenario, instance, d, trust_m, w, separation)
    x, solve_s, status, text = _solve_conic(*data, backend, session)
    if x is None:
        return StepSolution(None, float("nan"), status, text, solve_s)
    P, q = data[0], data[1]
    return StepSolution(unpack_step(x, idx, d), float(q @ x + 0.5 * x @ (P @ x)), status, text, solve_s)


def unpack_step(x: np.ndarray, idx, d: Decisions) -> Decisions:
    iq, iv, ia = idx
    pos = x[iq] * _L
    vel = x[iv] * _V
    acc = np.concatenate([x[ia], x[ia][:, -1:]], axis=1)  # a[N−1] drives nothing; keep it continuous
    return Decisions(pos, vel, acc, d.offload, d.cpu_hz)


def _predicted_gain(scenario: Scenario, instance: Instance, d: Decisions, step: StepSolution, w) -> float:
    """The drop in ρ the step's surrogate promises from d to its optimum (≥ 0 up to solver accuracy)."""
    return (step_objective_at(scenario, instance, d, w) - step.objective) / objective_scale(scenario, w)


def _acceptable(scenario: Scenario, instance: Instance, d: Decisions) -> bool:
    report = check_constraints(scenario, instance, d)
    return not any(v.family in _FAMILIES_Q for v in report.violations)


def optimise_trajectory(
    scenario: Scenario,
    instance: Instance,
    d: Decisions,
    *,
    iterations: int | None = None,
    trust_m: float | None = None,
    backend: str | None = None,
    tol: float = 1e-5,
    stop_on_prediction: bool = True,
    evaluation: Evaluation | None = None,
) -> ScaResult:
    """SCA on Q with A and F fixed; the true objective never increases. ``stop_on_prediction``: the
    stop rule of the module text (off: only an accepted step's true gain or the region ends it).
    ``evaluation``: ``evaluate(scenario, instance, d)`` if the caller has it (run_bcd's incumbent), so the
    start is not evaluated twice; the result carries the evaluation of its own decisions."""
    iterations = iterations or scenario.solver.sca_iterations_max
    trust = trust_m or scenario.solver.trust_region_m
    backend = backend or scenario.solver.backend
    backend = conic_backend(backend)  # OSQP takes no cones: the SCA runs on Clarabel then (planner.solvers)
    if backend == MODEL_BACKEND:  # the readable formulation (planner.cvx_reference), the same StepSolution
        from planner.cvx_reference import step_cvxpy

        def solve(s, i, point, region, _backend, _watch):
            return step_cvxpy(s, i, point, region)
    else:
        # One solver for the call's steps: a step with the last one's sparsity pattern (the same rows:
        # at the default size every step) keeps its KKT ordering and factorisation structure.
        session = ConicSession(backend, refine=False)

        def solve(s, i, point, region, step_backend, step_watch):
            return solve_step(s, i, point, region, step_backend, step_watch, session=session)
    current = d
    current_ev = evaluation if evaluation is not None else evaluate(scenario, instance, current)
    rho = current_ev.metrics.objective
    history = [rho]
    solver_s = 0.0
    solves = accepted = 0
    statuses: list[StepStatus] = []
    settled = False
    watch = None  # separation rows that mattered in earlier steps (planner.separation)
    w = objective_weights(scenario, instance)
    for _ in range(iterations):
        step = solve(scenario, instance, current, trust, backend, watch)
        watch = step.watch if step.watch is not None else watch
        statuses.append(step.status)
        solves += 1
        solver_s += step.solve_s
        if step.decisions is None:
            trust *= 0.5
            if trust < 1.0:
                break
            continue
        candidate = step.decisions
        candidate_ev = evaluate(scenario, instance, candidate)
        rho_new = candidate_ev.metrics.objective
        predicted = _predicted_gain(scenario, instance, current, step, w) if stop_on_prediction else np.inf
        futile = predicted < tol * max(abs(rho), 1e-12)
        if rho_new < rho and _acceptable(scenario, instance, candidate):
            improvement = (rho - rho_new) / max(abs(rho), 1e-12)
            current, current_ev, rho = candidate, candidate_ev, rho_new
            history.append(rho)
            accepted += 1
            if improvement < tol or futile:
                settled = futile and trust == (trust_m or scenario.solver.trust_region_m)
                break
        elif futile:
            settled = trust == (trust_m or scenario.solver.trust_region_m)
            break  # a smaller trust region can only predict less (module text, "stop rule")
        else:
            trust *= 0.5
            if trust < 1.0:
                break
    return ScaResult(current, rho, solves, accepted, solver_s, tuple(history), tuple(statuses), settled, current_ev)

