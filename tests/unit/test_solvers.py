"""planner.solvers: every backend gives the generic solver's optimum; statuses are an enum; ECOS is refused."""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog

from planner.errors import InputError
from planner.scenario import Scenario
from planner.solvers import LP_BACKENDS, SolveStatus, conic_backend, solve_conic, solve_lp


@pytest.mark.parametrize("backend", LP_BACKENDS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lp_backends_match_scipy_linprog(backend, seed):
    rng = np.random.default_rng(seed)
    n, m = 12, 7
    c = rng.normal(size=n)
    G = sp.csc_matrix(rng.uniform(0, 1, size=(m, n)))
    h = rng.uniform(1, 3, size=m)
    upper = rng.uniform(0.5, 1.5, size=n)
    ref = linprog(c, A_ub=G.toarray(), b_ub=h, bounds=list(zip(np.zeros(n), upper)), method="highs")
    sol = solve_lp(c, G, h, upper, backend)
    assert sol.status in (SolveStatus.SOLVED, SolveStatus.ALMOST_SOLVED) and sol.backend == backend
    assert float(c @ sol.x) == pytest.approx(ref.fun, abs=1e-5)


@pytest.mark.parametrize("backend", ["clarabel", "scs"])
def test_conic_backends_solve_a_second_order_cone(backend):
    """min x0 + x1 s.t. ‖(x0, x1)‖ ≤ 1: optimum −√2 at x = −(1, 1)/√2."""
    q = np.array([1.0, 1.0])
    A = sp.csc_matrix(np.array([[0.0, 0.0], [-1.0, 0.0], [0.0, -1.0]]))
    b = np.array([1.0, 0.0, 0.0])
    sol = solve_conic(sp.csc_matrix((2, 2)), q, A, b, n_zero=0, n_nonneg=0, soc_dims=[3], backend=backend)
    assert sol.status is SolveStatus.SOLVED
    np.testing.assert_allclose(sol.x, -np.ones(2) / np.sqrt(2), atol=1e-5)


def test_an_infeasible_problem_is_failed_with_no_x():
    # x ≤ -1 and x ≥ 0
    sol = solve_lp(np.ones(1), sp.csc_matrix([[1.0]]), np.array([-1.0]), np.ones(1), "clarabel")
    assert sol.status is SolveStatus.FAILED and sol.x is None and sol.text


def test_backend_per_block():
    assert conic_backend("osqp") == "clarabel" and conic_backend("scs") == "scs"
    with pytest.raises(ValueError, match="unknown LP backend"):
        solve_lp(np.ones(1), sp.csc_matrix([[1.0]]), np.ones(1), np.ones(1), "ecos")
    with pytest.raises(InputError, match="solver.backend"):
        Scenario().replace(solver={"backend": "ecos"})
