"""Every call to a convex solver, behind one interface with one status enum.

The planner hands conic data it assembled itself (scipy.sparse matrices and
cone sizes) to Clarabel, SCS or OSQP here and nowhere else, and the readable
cvxpy models of :mod:`planner.cvx_reference` are solved by :func:`solve_model`;
solver status strings are read only in this module and come back as
:class:`SolveStatus`.

Which backend a block can use (``solver.backend`` in the scenario):

=============  ==========================  =============================================
block          backends                    with any other backend
=============  ==========================  =============================================
LP relaxation  clarabel, osqp, scs         —
SCA step       clarabel, scs, cvxpy        clarabel (OSQP takes no second-order
                                           cones); the plan records what ran
CPU shares     cvxpy                       the KKT Newton of planner.allocation
=============  ==========================  =============================================

``cvxpy`` runs P1.2 and P1.3 through the cvxpy formulations (solved by Clarabel
under cvxpy): the same optimum, slower by the modelling layer's compile on every
call, and the place to extend the model (docs/design.md §5).
"""

from __future__ import annotations

import enum
import time
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

__all__ = ["BACKENDS", "CONIC_BACKENDS", "LP_BACKENDS", "MODEL_BACKEND", "ConicSession", "ModelSolution", "Solution",
           "SolveStatus", "conic_backend", "solve_conic", "solve_lp", "solve_model"]

LP_BACKENDS = ("clarabel", "osqp", "scs")
CONIC_BACKENDS = ("clarabel", "scs")
MODEL_BACKEND = "cvxpy"  # P1.2 and P1.3 through planner.cvx_reference's formulations
BACKENDS = (*LP_BACKENDS, MODEL_BACKEND)  # what solver.backend may name


class SolveStatus(enum.Enum):
    """How a convex solve ended: to full accuracy, to the solver's reduced accuracy, or not at all."""

    SOLVED = "solved"
    ALMOST_SOLVED = "almost_solved"
    FAILED = "failed"


@dataclass(frozen=True, eq=False)
class Solution:
    """x: the primal solution (None when FAILED); text: the solver's own status, for messages."""

    x: np.ndarray | None
    status: SolveStatus
    solve_s: float
    backend: str
    text: str


_CLARABEL = {"Solved": SolveStatus.SOLVED, "AlmostSolved": SolveStatus.ALMOST_SOLVED}
_SCS = {"solved": SolveStatus.SOLVED, "solved_inaccurate": SolveStatus.ALMOST_SOLVED}
_OSQP = {"solved": SolveStatus.SOLVED, "solved inaccurate": SolveStatus.ALMOST_SOLVED}


def conic_backend(requested: str) -> str:
    """The backend the SCA step runs on for ``solver.backend = requested``."""
    return requested if requested in (*CONIC_BACKENDS, MODEL_BACKEND) else "clarabel"


@dataclass(frozen=True, eq=False)
class ModelSolution:
    """A cvxpy problem's solve: its optimum (nan when FAILED; the values sit on its variables),
    the status, the wall time of the whole call (the compile and the solve) and cvxpy's own status."""

    objective: float
    status: SolveStatus
    solve_s: float
    text: str
    backend: str = MODEL_BACKEND


_CVXPY = {"optimal": SolveStatus.SOLVED, "optimal_inaccurate": SolveStatus.ALMOST_SOLVED}


def solve_model(problem, solver: str = "CLARABEL", **settings) -> ModelSolution:
    """Solve a ``cvxpy.Problem`` with ``solver`` (a cvxpy solver name) and its ``settings``; a solver error
    is FAILED, not raised."""
    import cvxpy as cp

    start = time.perf_counter()
    try:
        with warnings.catch_warnings():  # cvxpy warns of an inaccurate solution: the status says so
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=solver, **settings)
        text = str(problem.status)
    except cp.error.SolverError as exc:
        text = f"solver error: {exc}"
    status = _CVXPY.get(text, SolveStatus.FAILED)
    value = float(problem.value) if status is not SolveStatus.FAILED else float("nan")
    return ModelSolution(value, status, time.perf_counter() - start, text)


def solve_conic(P: sp.spmatrix, q: np.ndarray, A: sp.spmatrix, b: np.ndarray, *, n_zero: int, n_nonneg: int,
                soc_dims=(), backend: str = "clarabel", refine: bool = True) -> Solution:
    """min ½xᵀPx + qᵀx s.t. b − Ax in (zero^n_zero × R+^n_nonneg × SOC(d)…), rows in that order.

    ``refine``: Clarabel's iterative refinement of each KKT solve (SCS ignores it). Off is for data the
    caller has scaled itself (the SCA step, :mod:`planner.trajectory`), where the refinement changes the
    answer by round-off and costs a third of the solve."""
    return ConicSession(backend, refine).solve(P, q, A, b, n_zero=n_zero, n_nonneg=n_nonneg, soc_dims=soc_dims)


class ConicSession:
    """Successive conic solves (:func:`solve_conic`'s problem) that share one Clarabel solver where they can.

    A problem with the sparsity pattern and the cones of the one before it goes to that solver as new
    data (Clarabel's ``update``): the KKT system's ordering and symbolic factorisation are kept (a fifth
    of a default-size SCA solve). So is the first problem's equilibration, so such a solve ends within
    the solver's tolerance of a fresh one, not to the bit. SCS solves afresh every time."""

    def __init__(self, backend: str = "clarabel", refine: bool = True) -> None:
        if backend not in CONIC_BACKENDS:
            raise ValueError(f"unknown conic backend {backend!r} (known: {', '.join(CONIC_BACKENDS)})")
        self.backend, self.refine = backend, refine
        self.reused = 0  # solves that went to the solver before them as new data
        self._key: tuple | None = None
        self._solver = None

    def solve(self, P: sp.spmatrix, q: np.ndarray, A: sp.spmatrix, b: np.ndarray, *, n_zero: int, n_nonneg: int,
              soc_dims=()) -> Solution:
        if self.backend == "scs":
            return _solve_scs(P, q, A, b, n_zero, n_nonneg, soc_dims)
        import clarabel

        P, A = sp.triu(P, format="csc"), sp.csc_matrix(A)
        key = (int(n_zero), int(n_nonneg), tuple(int(d) for d in soc_dims), A.shape, A.indptr.tobytes(),
               A.indices.tobytes(), P.indptr.tobytes(), P.indices.tobytes())
        if key == self._key and self._solver.is_data_update_allowed():
            self._solver.update(P=P.data, q=q, A=A.data, b=b)
            self.reused += 1
        else:
            cones = [clarabel.ZeroConeT(n_zero), clarabel.NonnegativeConeT(n_nonneg)]
            cones += [clarabel.SecondOrderConeT(int(d)) for d in soc_dims]
            settings = clarabel.DefaultSettings()
            settings.verbose = False
            settings.max_iter = 200
            settings.iterative_refinement_enable = self.refine
            self._solver = None  # freed before the next is built: one solver's memory at a time
            self._solver, self._key = clarabel.DefaultSolver(P, q, A, b, cones, settings), key
        sol = self._solver.solve()
        text = str(sol.status).removeprefix("SolverStatus.")
        status = _CLARABEL.get(text, SolveStatus.FAILED)
        if status is SolveStatus.FAILED:
            self._key = None  # a failed solve's state is no start for the next problem
        x = np.asarray(sol.x) if status is not SolveStatus.FAILED else None
        return Solution(x, status, float(sol.solve_time), self.backend, text)


def _solve_scs(P, q, A, b, n_zero, n_nonneg, soc_dims) -> Solution:
    import scs

    data = {"P": sp.triu(P, format="csc"), "A": sp.csc_matrix(A), "b": b, "c": q}
    cone = {"z": int(n_zero), "l": int(n_nonneg), "q": [int(d) for d in soc_dims]}
    sol = scs.SCS(data, cone, verbose=False, eps_abs=1e-7, eps_rel=1e-7, max_iters=20000).solve()
    text = sol["info"]["status"]
    status = _SCS.get(text, SolveStatus.FAILED)
    x = np.asarray(sol["x"]) if status is not SolveStatus.FAILED else None
    return Solution(x, status, float(sol["info"]["solve_time"]) / 1000.0, "scs", text)


def solve_lp(c: np.ndarray, G: sp.spmatrix, h: np.ndarray, upper: np.ndarray, backend: str = "clarabel") -> Solution:
    """min cᵀx s.t. Gx ≤ h, 0 ≤ x ≤ upper."""
    n = c.size
    if backend == "osqp":
        import osqp

        A = sp.vstack([G, sp.eye(n)], format="csc")
        lower = np.concatenate([np.full(G.shape[0], -np.inf), np.zeros(n)])
        problem = osqp.OSQP()
        problem.setup(P=sp.csc_matrix((n, n)), q=c, A=A, l=lower, u=np.concatenate([h, upper]), verbose=False,
                      eps_abs=1e-7, eps_rel=1e-7, max_iter=20000, polishing=True)
        res = problem.solve(raise_error=False)
        text = str(res.info.status)
        status = _OSQP.get(text, SolveStatus.FAILED)
        ok = status is not SolveStatus.FAILED and res.x is not None and np.isfinite(res.x).all()
        return Solution(np.asarray(res.x) if ok else None, status if ok else SolveStatus.FAILED,
                        float(res.info.solve_time), backend, text)
    if backend in CONIC_BACKENDS:
        A = sp.vstack([G, sp.eye(n), -sp.eye(n)], format="csc")
        b = np.concatenate([h, upper, np.zeros(n)])
        return solve_conic(sp.csc_matrix((n, n)), c, A, b, n_zero=0, n_nonneg=A.shape[0], backend=backend)
    raise ValueError(f"unknown LP backend {backend!r} (known: {', '.join(LP_BACKENDS)})")
