"""The system model against hand computations and a slow scalar reference."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.instance import generate_instance
from planner.local import plan_local
from planner.model import (
    SPEED_OF_LIGHT_M_S,
    Decisions,
    channel_gain,
    evaluate,
    los_probability,
    objective_weights,
    pathloss_linear,
    propulsion_power_w,
    rate_bps,
)
from planner.scenario import Scenario


def test_free_space_loss_at_one_kilometre():
    ch = Scenario().channel
    # Friis at 2 GHz and 1 km: 20 log10(4π d f / c) = 98.46 dB.
    expected_db = 20 * math.log10(4 * math.pi * 1000 * 2e9 / SPEED_OF_LIGHT_M_S)
    assert abs(10 * math.log10(pathloss_linear(np.array(1000.0), 2.0, ch)) - expected_db) < 1e-9
    assert abs(expected_db - 98.46) < 0.01


def test_hover_power_is_blade_plus_induced():
    prop = Scenario().propulsion
    assert math.isclose(float(propulsion_power_w(0.0, prop)), prop.blade_profile_power_w + prop.induced_power_w)


def test_propulsion_power_by_hand_at_20_m_s():
    p = Scenario().propulsion
    v = 20.0
    blade = p.blade_profile_power_w * (1 + 3 * v**2 / p.tip_speed_m_s**2)
    induced = p.induced_power_w * math.sqrt(math.sqrt(1 + v**4 / (4 * p.induced_velocity_m_s**4)) - v**2 / (2 * p.induced_velocity_m_s**2))
    parasite = 0.5 * p.fuselage_drag_ratio * p.air_density_kg_m3 * p.rotor_solidity * p.rotor_disc_area_m2 * v**3
    assert math.isclose(float(propulsion_power_w(v, p)), blade + induced + parasite, rel_tol=1e-12)


def test_rate_formula_by_hand():
    s = Scenario()
    gain = 1e-10
    snr = 1.0 * gain / 1e-13  # 30 dBm = 1 W, -100 dBm = 1e-13 W
    assert math.isclose(float(rate_bps(np.array(gain), s)), 20e6 * math.log2(1 + snr), rel_tol=1e-12)


def test_los_probability_straight_above_is_high():
    ch = Scenario().channel
    p90 = float(los_probability(np.array(100.0), 100.0, ch))
    assert math.isclose(p90, 1 / (1 + 9.61 * math.exp(-0.16 * (90 - 9.61))), rel_tol=1e-12)
    assert float(los_probability(np.array(3000.0), 100.0, ch)) < p90


def test_sampled_channel_averages_to_the_mean_channel():
    s = Scenario()
    dist = np.full(200_000, 500.0)
    mean_gain = float(channel_gain(dist[:1], 100.0, s.channel, fading=True, shadowing=True)[0])
    sampled = channel_gain(dist, 100.0, s.channel, np.random.default_rng(1), fading=True, shadowing=False)
    assert abs(sampled.mean() / mean_gain - 1) < 0.01


def test_local_plan_delay_is_sum_of_local_delays():
    s = Scenario.paper()  # each task on its device on its own (eq. 4); the queued model adds the waits
    inst = generate_instance(s, 3)
    r = plan_local(s, inst)
    expected = float((inst.task_bits * inst.cycles_per_bit).sum() / s.users.cpu_hz)
    assert math.isclose(r.metrics.delay_s, expected, rel_tol=1e-12)
    w = objective_weights(s, inst)
    # All-local delay is the delay normaliser, so its term is exactly w1 = 1.
    assert math.isclose(w.delay_per_s * r.metrics.delay_s, 1.0, rel_tol=1e-12)


def _scalar_reference(s, inst, d):
    """Per task, per UAV loops — slow and obvious."""
    n_uav, n_slot, n_user = s.uav.count, s.time.n_slots, s.users.count
    ch = s.channel
    delay = energy = bits_off = 0.0
    misses = 0
    for n in range(n_slot):
        for m in range(n_uav):
            v = math.hypot(*d.vel_m_s[m, n])
            energy += float(propulsion_power_w(v, s.propulsion)) * s.time.slot_s
        for u in range(n_user):
            D = inst.task_bits[n, u]
            if D <= 0:
                continue
            C = inst.cycles_per_bit[u]
            t = D * C / s.users.cpu_hz
            for m in range(n_uav):
                if d.offload[n, u, m]:
                    dx = d.pos_m[m, n] - inst.user_pos_m[u]
                    dist = math.sqrt(dx @ dx + s.uav.altitude_m**2)
                    theta = math.degrees(math.asin(s.uav.altitude_m / dist))
                    p = 1 / (1 + ch.los_a * math.exp(-ch.los_b * (theta - ch.los_a)))
                    fs = (4 * math.pi * ch.reference_distance_m * ch.carrier_hz / SPEED_OF_LIGHT_M_S) ** 2
                    g = p / (fs * dist**ch.pathloss_exp_los) + (1 - p) / (fs * dist**ch.pathloss_exp_nlos)
                    r = ch.bandwidth_hz * math.log2(1 + 1.0 * g / 1e-13)
                    f = d.cpu_hz[n, u, m]
                    t = D / r + D * C / f
                    energy += s.uav.switched_capacitance * f**2 * D * C
                    bits_off += D
            delay += t
            misses += t > inst.deadline_s[u] * (1 + 1e-9)
    return delay, energy, bits_off, misses


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    n_uav=st.integers(1, 3),
    n_user=st.integers(1, 5),
    n_slot=st.integers(3, 8),
)
def test_vectorised_evaluator_matches_scalar_reference(seed, n_uav, n_user, n_slot):
    s = Scenario.paper().replace(uav={"count": n_uav}, users={"count": n_user, "task_probability": 0.7},
                                 time={"n_slots": n_slot, "horizon_s": 2.0 * n_slot})
    inst = generate_instance(s, seed)
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 2500, size=(n_uav, n_slot, 2))
    vel = rng.normal(0, 20, size=(n_uav, n_slot, 2))
    acc = rng.normal(0, 2, size=(n_uav, n_slot, 2))
    choice = rng.integers(-1, n_uav, size=(n_slot, n_user))
    offload = np.zeros((n_slot, n_user, n_uav), dtype=bool)
    for m in range(n_uav):
        offload[:, :, m] = choice == m
    cpu = np.where(offload, rng.uniform(1e8, 1.2e9, size=offload.shape), 0.0)
    d = Decisions(pos, vel, acc, offload, cpu)
    metrics = evaluate(s, inst, d).metrics
    delay, energy, bits_off, misses = _scalar_reference(s, inst, d)
    assert math.isclose(metrics.delay_s, delay, rel_tol=1e-9)
    assert math.isclose(metrics.uav_energy_j, energy, rel_tol=1e-9)
    assert math.isclose(metrics.offloaded_bits, bits_off, rel_tol=1e-12, abs_tol=1e-6)
    assert metrics.deadline_misses == misses
