"""The planner's blocks against oracles: KKT vs a generic convex solve, assignment vs brute force."""

import itertools

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.allocation import allocate_cpu, cubic_root_f
from planner.offloading import OffloadCosts, Strategy, solve_offloading

W_DELAY, W_ENERGY, KAPPA = 1 / 1900, 1 / 33700, 1e-27


def test_cubic_root_solves_the_stationarity_equation():
    rng = np.random.default_rng(0)
    a, lam, b = rng.uniform(0, 2, 100), rng.uniform(0, 3, 100), rng.uniform(0.1, 5, 100)
    f = cubic_root_f(a, lam, b)
    assert np.all(f > 0)
    assert np.allclose(a * f**3 + lam * f**2 - b, 0, atol=1e-10)


def _oracle(work, floor, f_max, w_energy):
    """Generic convex solve (cvxpy + Clarabel) in GHz / Gcycles for conditioning."""
    f = cp.Variable(len(work))
    Wg = work / 1e9
    energy = w_energy * KAPPA * 1e27 * cp.multiply(Wg, cp.square(f))  # κ f² W with f in GHz
    prob = cp.Problem(cp.Minimize(cp.sum(W_DELAY * cp.multiply(Wg, cp.inv_pos(f)) + energy)),
                      [cp.sum(f) <= f_max / 1e9, f >= floor / 1e9])
    prob.solve(solver="CLARABEL")
    return f.value * 1e9, prob.value


def _objective(f, work, w_energy):
    return float(np.sum(W_DELAY * work / f + w_energy * KAPPA * f**2 * work))


@pytest.mark.parametrize("w_energy", [W_ENERGY, 1e3])  # sum-constrained and interior (λ = 0) regimes
@pytest.mark.parametrize("seed", range(5))
def test_kkt_matches_generic_convex_solve(seed, w_energy):
    rng = np.random.default_rng(seed)
    n_task = rng.integers(1, 6)
    work = rng.uniform(0.8e9, 2.4e9, n_task)
    floor = np.where(rng.uniform(size=n_task) < 0.4, rng.uniform(0, 1.2e9 / n_task, n_task), 0.0)
    offload = np.ones((1, n_task, 1), dtype=bool)
    alloc = allocate_cpu(offload, work[None, :], 1.2e9, W_DELAY, w_energy, KAPPA, floor_hz=floor[None, :, None])
    f = alloc.cpu_hz[0, :, 0]
    f_ref, _ = _oracle(work, floor, 1.2e9, w_energy)
    assert _objective(f, work, w_energy) <= _objective(f_ref, work, w_energy) * (1 + 1e-7)
    assert f.sum() <= 1.2e9 * (1 + 1e-12) and np.all(f >= floor * (1 - 1e-12))
    # KKT residuals: stationarity with μ ≥ 0 only on active floors, complementary slackness on the sum.
    lam = alloc.lam[0, 0]
    grad = -W_DELAY * work / f**2 + 2 * w_energy * KAPPA * work * f
    mu = grad + lam
    free = f > floor * (1 + 1e-9)
    scale = np.abs(W_DELAY * work / f**2).max()
    assert np.all(np.abs(mu[free]) <= 1e-6 * scale)
    assert np.all(mu[~free] >= -1e-6 * scale)
    assert lam >= 0 and lam * (1.2e9 - f.sum()) <= 1e-6 * scale * 1.2e9


def test_kkt_is_vectorised_over_slots_and_uavs():
    rng = np.random.default_rng(3)
    offload = rng.uniform(size=(20, 8, 3)) < 0.3
    work = rng.uniform(0.8e9, 2.4e9, (20, 8))
    alloc = allocate_cpu(offload, work, 1.2e9, W_DELAY, W_ENERGY, KAPPA)
    for n, m in itertools.product(range(20), range(3)):
        users = np.nonzero(offload[n, :, m])[0]
        if len(users):
            single = allocate_cpu(np.ones((1, len(users), 1), bool), work[n, users][None], 1.2e9, W_DELAY, W_ENERGY, KAPPA)
            assert np.allclose(alloc.cpu_hz[n, users, m], single.cpu_hz[0, :, 0], rtol=1e-6)  # bisection tolerance 1e-7 on the sum
    assert np.all(alloc.cpu_hz[~offload] == 0)


def _brute_force(costs: OffloadCosts, capacity: int) -> float:
    n_slot, n_user, n_uav = costs.offload.shape
    total = 0.0
    for n in range(n_slot):
        best = np.inf
        for choice in itertools.product(range(-1, n_uav), repeat=n_user):
            load = np.bincount([c for c in choice if c >= 0], minlength=n_uav)
            if (load > capacity).any():
                continue
            cost = sum(costs.local[n, u] if c < 0 else costs.offload[n, u, c] for u, c in enumerate(choice))
            best = min(best, cost)
        total += best
    return total


def _random_costs(seed, n_slot, n_user, n_uav):
    rng = np.random.default_rng(seed)
    off = rng.normal(0, 1, (n_slot, n_user, n_uav))
    off[rng.uniform(size=off.shape) < 0.25] = np.inf
    return OffloadCosts(off, rng.normal(0.3, 0.6, (n_slot, n_user)))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), n_user=st.integers(1, 5), n_uav=st.integers(1, 3), capacity=st.integers(1, 3))
def test_assignment_matches_brute_force(seed, n_user, n_uav, capacity):
    costs = _random_costs(seed, 2, n_user, n_uav)
    result = solve_offloading(costs, capacity, Strategy.ASSIGNMENT)
    assert result.cost == pytest.approx(_brute_force(costs, capacity), abs=1e-9)
    assert (result.offload.sum(axis=2) <= 1).all() and (result.offload.sum(axis=1) <= capacity).all()
    assert not (result.offload & ~np.isfinite(costs.offload)).any()


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10**6), threshold=st.sampled_from([0.3, 0.5, 0.7]), solver=st.sampled_from(["clarabel", "osqp"]))
def test_assignment_never_worse_than_rounding(seed, threshold, solver):
    costs = _random_costs(seed, 6, 6, 2)
    exact = solve_offloading(costs, 2, Strategy.ASSIGNMENT)
    rounded = solve_offloading(costs, 2, Strategy.ROUNDING, threshold, solver)
    assert exact.cost <= rounded.cost + 1e-9
    assert (rounded.offload.sum(axis=1) <= 2).all() and (rounded.offload.sum(axis=2) <= 1).all()


def _brute_force_copies(costs: OffloadCosts) -> float:
    """Best user→(UAV, copy) matching by enumeration: each UAV's users take distinct copies."""
    n_slot, n_user, n_uav, cap = costs.per_copy.shape
    total = 0.0
    for n in range(n_slot):
        best = np.inf
        for choice in itertools.product(range(-1, n_uav * cap), repeat=n_user):
            used = [c for c in choice if c >= 0]
            if len(used) != len(set(used)):
                continue
            cost = sum(costs.local[n, u] if c < 0 else costs.per_copy[n, u, c // cap, c % cap] for u, c in enumerate(choice))
            best = min(best, cost)
        total += best
    return total


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10**6), n_user=st.integers(1, 4), n_uav=st.integers(1, 2), cap=st.integers(1, 2))
def test_congestion_priced_assignment_matches_brute_force(seed, n_user, n_uav, cap):
    rng = np.random.default_rng(seed)
    base = rng.normal(0, 1, (1, n_user, n_uav, 1))
    per_copy = base + np.cumsum(rng.uniform(0, 1, (1, n_user, n_uav, cap)), axis=3)  # rising with the copy
    per_copy[rng.uniform(size=per_copy.shape) < 0.2] = np.inf
    costs = OffloadCosts(per_copy[..., 0], rng.normal(0.5, 0.6, (1, n_user)), per_copy)
    result = solve_offloading(costs, cap, Strategy.ASSIGNMENT)
    assert result.cost == pytest.approx(_brute_force_copies(costs), abs=1e-9)
    assert (result.offload.sum(axis=1) <= cap).all()
