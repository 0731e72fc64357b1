"""The queued A/F step prices all servers at once with the floats of planner.queueing.admit."""

import numpy as np
import pytest

from planner.allocation import deadline_floor_hz
from planner.instance import generate_instance
from planner.model import Decisions, evaluate, objective_weights
from planner import queued
from planner.queued import queued_offloading, queued_offloading_levels, queued_shares_hz
from planner.queueing import QueueState, admit
from planner.reference import reference_loop
from planner.scenario import Scenario


def _task_by_task(scenario, instance, rate_bps, w, concurrency):
    """The step as one admit call per task and server (the definition the fast path must equal)."""
    n_slot, n_user, n_uav = rate_bps.shape
    bits = instance.task_bits
    work = bits * instance.cycles_per_bit[None, :]
    f_user, f_max = scenario.users.cpu_hz, scenario.uav.cpu_max_hz
    with np.errstate(divide="ignore"):
        trans_s = bits[:, :, None] / rate_bps
    own_ok = trans_s + work[:, :, None] / f_max <= instance.deadline_s[None, :, None]
    share = queued_shares_hz(scenario, w, deadline_floor_hz(instance, rate_bps), concurrency)
    energy = w.energy_per_j * scenario.uav.switched_capacitance * share**2 * work[:, :, None]
    tau = instance.deadline_s * (1 + 1e-9)
    cost_of = lambda delay, u: w.delay_per_s * delay + (w.miss_per_task if delay > tau[u] else 0.0)  # noqa: E731
    offload = np.zeros(rate_bps.shape, bool)
    servers, devices = [QueueState()] * n_uav, [QueueState()] * n_user
    for n in range(n_slot):
        release, used = n * scenario.time.slot_s, np.zeros(n_uav, int)
        for u in np.nonzero(bits[n] > 0)[0]:
            _, finish, after = admit(devices[u], f_user, release, f_user, work[n, u])
            best, best_m, best_state = cost_of(finish - release, u), -1, after
            for m in range(n_uav):
                if used[m] < scenario.uav.tasks_per_slot_max and own_ok[n, u, m]:
                    _, finish, after = admit(servers[m], f_max, release + trans_s[n, u, m], share[n, u, m], work[n, u])
                    cost = cost_of(finish - release, u) + energy[n, u, m] - w.bits_per_bit * bits[n, u]
                    if cost < best:
                        best, best_m, best_state = cost, m, after
            if best_m < 0:
                devices[u] = best_state
            else:
                servers[best_m], offload[n, u, best_m] = best_state, True
                used[best_m] += 1
    return offload


@pytest.mark.parametrize("scalar_up_to", [0, 10_000])  # every size on arrays, then every size on floats
@pytest.mark.parametrize("n_uav, concurrency, weight_energy, weight_miss",
                         [(3, 1, 1.0, 0.0), (4, 3, 10.0, 0.0), (2, 4, 1.0, 0.0), (3, 2, 1.0, 5.0), (17, 2, 10.0, 0.0)])
def test_fast_queued_step_equals_the_task_by_task_step(n_uav, concurrency, weight_energy, weight_miss, scalar_up_to,
                                                       monkeypatch):
    monkeypatch.setattr(queued, "_SCALAR_UP_TO", scalar_up_to)
    s = Scenario().replace(uav={"count": n_uav}, users={"count": 4 * n_uav, "task_probability": 0.6},
                           time={"n_slots": 20, "horizon_s": 40.0},
                           objective={"weight_energy": weight_energy, "weight_miss": weight_miss})
    inst = generate_instance(s, n_uav + concurrency)
    loop = reference_loop(s)
    shape = (s.time.n_slots, s.users.count, n_uav)
    d = Decisions(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, np.zeros(shape, bool), np.zeros(shape))
    rate, w = evaluate(s, inst, d).rate_bps, objective_weights(s, inst)
    offload, _ = queued_offloading(s, inst, rate, w, concurrency)
    assert offload.sum() > 0
    assert np.array_equal(offload, _task_by_task(s, inst, rate, w, concurrency))
    # Every level at once, in one walk over the tasks, as each level alone.
    together = queued_offloading_levels(s, inst, rate, w, [1, concurrency, 4])
    for k, (off_k, cpu_k) in zip([1, concurrency, 4], together):
        alone = queued_offloading(s, inst, rate, w, k)
        assert np.array_equal(off_k, alone[0]) and np.array_equal(cpu_k, alone[1])


def _admit_by_waiting(state, capacity, ready, share_hz, work):
    """admit's definition: wait for one finish after another until the share fits."""
    share = min(share_hz, capacity)
    t = max(ready, state.last_start_s)
    jobs = [j for j in state.running if j[0] > t]
    while jobs and sum(s for _, s in jobs) + share > capacity * (1.0 + 1e-12):
        t = jobs[0][0]
        jobs = [j for j in jobs if j[0] > t]
    return t, t + work / share


def test_admit_shortcut_for_serial_servers_equals_waiting():
    rng = np.random.default_rng(3)
    for _ in range(300):
        state = QueueState()
        for _ in range(int(rng.integers(1, 12))):
            share = float(rng.choice([1.2e9, 0.6e9, 0.4e9, 0.9e9]))
            ready, work = float(rng.uniform(0, 20)), float(rng.uniform(1e9, 6e9))
            start, finish = _admit_by_waiting(state, 1.2e9, ready, share, work)
            got_start, got_finish, state = admit(state, 1.2e9, ready, share, work)
            assert (got_start, got_finish) == (start, finish)
