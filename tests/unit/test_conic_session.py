"""planner.solvers.ConicSession: a problem with the last one's sparsity pattern and cones reuses the solver
(new data, the same optimum to the solver's tolerance); any other problem, or a failed solve, starts afresh."""

import numpy as np
import pytest
import scipy.sparse as sp

from planner.solvers import ConicSession, SolveStatus, solve_conic


def _ball(centre, radius, weight):
    """min ½‖x‖²·weight + 1ᵀx over ‖x − centre‖ ≤ radius and x0 ≥ −5: rows (x0 bound), SOC (r, x − c)."""
    n = len(centre)
    A = sp.vstack([sp.csc_matrix(([-1.0], ([0], [0])), shape=(1, n)), sp.csc_matrix((1, n)), -sp.eye(n)], format="csc")
    b = np.concatenate([[5.0, radius], -np.asarray(centre, float)])
    return sp.diags(np.full(n, weight), format="csc"), np.ones(n), A, b, n


@pytest.mark.parametrize("refine", [True, False])
def test_a_session_reuses_the_solver_for_the_same_pattern_and_matches_fresh_solves(refine):
    session = ConicSession("clarabel", refine=refine)
    for i, (centre, radius, weight) in enumerate([([3.0, 1.0, 0.0], 1.0, 0.5), ([2.0, -1.0, 1.0], 0.7, 2.0),
                                                   ([0.5, 0.5, 0.5], 2.0, 1.0)]):
        P, q, A, b, n = _ball(centre, radius, weight)
        got = session.solve(P, q, A, b, n_zero=0, n_nonneg=1, soc_dims=[n + 1])
        fresh = solve_conic(P, q, A, b, n_zero=0, n_nonneg=1, soc_dims=[n + 1], refine=refine)
        assert got.status is SolveStatus.SOLVED and session.reused == i
        # On the sphere: x = (λc − 1)/(w + λ) with λ = ‖1 + wc‖/r − w.
        c = np.asarray(centre)
        lam = np.linalg.norm(1 + weight * c) / radius - weight
        best = (lam * c - 1) / (weight + lam)
        def objective(x):
            return 0.5 * weight * x @ x + x.sum()
        for x in (got.x, fresh.x):  # a reused solve is as close to the optimum as a fresh one
            np.testing.assert_allclose(x, best, atol=5e-5)
            assert objective(x) == pytest.approx(objective(best), rel=1e-7, abs=1e-7)
        if i == 0:  # the first solve is a fresh one: the same floats
            assert np.array_equal(got.x, fresh.x)


def test_another_pattern_or_cone_list_solves_afresh():
    session = ConicSession()
    P, q, A, b, n = _ball([3.0, 1.0, 0.0], 1.0, 0.5)
    session.solve(P, q, A, b, n_zero=0, n_nonneg=1, soc_dims=[n + 1])
    P2, q2, A2, b2, n2 = _ball([3.0, 1.0, 0.0, 1.0], 1.0, 0.5)  # one more variable
    two = session.solve(P2, q2, A2, b2, n_zero=0, n_nonneg=1, soc_dims=[n2 + 1])
    assert session.reused == 0
    assert np.array_equal(two.x, solve_conic(P2, q2, A2, b2, n_zero=0, n_nonneg=1, soc_dims=[n2 + 1]).x)
    # the same matrix read with the bound row as a zero cone: a different cone list
    session.solve(P2, q2, A2, b2, n_zero=1, n_nonneg=0, soc_dims=[n2 + 1])
    assert session.reused == 0


def test_a_failed_solve_is_not_reused():
    session = ConicSession()
    A = sp.csc_matrix(np.array([[1.0], [-1.0]]))
    infeasible = session.solve(sp.csc_matrix((1, 1)), np.ones(1), A, np.array([-1.0, -1.0]), n_zero=0, n_nonneg=2)
    assert infeasible.status is SolveStatus.FAILED and infeasible.x is None
    ok = session.solve(sp.csc_matrix((1, 1)), np.ones(1), A, np.array([2.0, 1.0]), n_zero=0, n_nonneg=2)
    assert ok.status is SolveStatus.SOLVED and session.reused == 0
    assert ok.x[0] == pytest.approx(-1.0, abs=1e-7)


def test_scs_solves_afresh_and_unknown_backends_are_refused():
    session = ConicSession("scs")
    P, q, A, b, n = _ball([3.0, 1.0, 0.0], 1.0, 0.5)
    sol = session.solve(P, q, A, b, n_zero=0, n_nonneg=1, soc_dims=[n + 1])
    assert sol.status is SolveStatus.SOLVED and sol.backend == "scs" and session.reused == 0
    with pytest.raises(ValueError, match="unknown conic backend"):
        ConicSession("osqp")
