"""``solver.backend = "cvxpy"``: P1.2 and P1.3 through planner.cvx_reference's formulations, a plan equal to the fast path's."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mecflight.planning import plan
from planner.allocation import allocate_cpu
from planner.cvx_reference import allocate_cpu_cvxpy
from planner.scenario import Scenario
from planner.solvers import BACKENDS, SolveStatus


def test_a_cvxpy_plan_equals_the_fast_paths_plan():
    """Per-slot compute (the paper's model), so P1.2 runs through the KKT problem, not the queued shares. Three
    outer iterations of three SCA steps each: nine cvxpy solves, each of whose results the next iteration
    builds on, prove the path as well as a converged run (whose cvxpy compiles took 20-40 s)."""
    s = Scenario.paper().replace(uav={"count": 2}, users={"count": 5}, time={"n_slots": 16, "horizon_s": 32.0},
                                 solver={"outer_iterations_max": 3, "sca_iterations_max": 3})
    fast = plan(s, "jtoratc", 0)
    model = plan(s, "jtoratc", 0, solver="cvxpy")
    assert model.scenario.solver.backend == "cvxpy"
    assert model.history["details"]["solvers"] == {"trajectory": "cvxpy", "allocation": "cvxpy"}
    assert fast.history["details"]["solvers"] == {"trajectory": "clarabel"}
    statuses = model.history["sca_status"]
    assert len(statuses) > 3 and all(st == SolveStatus.SOLVED.value for st in statuses)
    assert model.metrics.objective == pytest.approx(fast.metrics.objective, rel=1e-6)
    assert np.array_equal(model.decisions.offload, fast.decisions.offload)
    # The trajectory agrees to the solvers' accuracy (the objective is flat along some directions).
    assert np.abs(model.decisions.pos_m - fast.decisions.pos_m).max() <= 0.5
    assert np.allclose(model.decisions.cpu_hz, fast.decisions.cpu_hz, rtol=1e-3, atol=1.0)


def test_the_scenario_takes_every_solver_backend():
    for backend in BACKENDS:
        assert Scenario().replace(solver={"backend": backend}).solver.backend == backend
    with pytest.raises(Exception, match="backend"):
        Scenario().replace(solver={"backend": "ecos"})


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10**6), n_slot=st.integers(1, 3), n_user=st.integers(1, 5), n_uav=st.integers(1, 3),
       w_energy=st.sampled_from([1 / 33700, 1e-3]))
def test_cvxpy_allocation_matches_the_kkt_allocation(seed, n_slot, n_user, n_uav, w_energy):
    """Within the budget and on the floors exactly (the deadline check sends home any task below its floor)."""
    rng = np.random.default_rng(seed)
    offload = rng.uniform(size=(n_slot, n_user, n_uav)) < 0.6
    work = rng.uniform(0.8e9, 2.4e9, (n_slot, n_user))
    floor = np.where(rng.uniform(size=offload.shape) < 0.5, rng.uniform(0, 0.6e9, offload.shape), 0.0)
    args = (offload, work, 1.2e9, 1 / 1900, w_energy, 1e-27)
    fast, model = allocate_cpu(*args, floor_hz=floor), allocate_cpu_cvxpy(*args, floor_hz=floor)
    assert np.array_equal(fast.feasible, model.feasible)
    ok = model.feasible[:, None, :] & offload
    assert np.all(model.cpu_hz.sum(axis=1) <= 1.2e9 * (1 + 1e-12))
    assert np.all(model.cpu_hz[ok] >= floor[ok])

    def cost(f):
        f = np.where(ok, f, 1.0)
        return np.sum(np.where(ok, 1 / 1900 * work[:, :, None] / f + w_energy * 1e-27 * f**2 * work[:, :, None], 0.0))

    assert cost(model.cpu_hz) == pytest.approx(cost(fast.cpu_hz), rel=1e-6)
    assert np.allclose(model.cpu_hz, fast.cpu_hz, rtol=1e-3)
