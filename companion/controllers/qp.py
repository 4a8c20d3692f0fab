"""One OSQP problem set up once and re-solved with new values: the MPC/MFPC workhorse.

osqp 1.x Python API: `setup(P, q, A, l, u, **settings)` with the settings named
`warm_starting`, `polishing`, `adaptive_rho_interval` (1.x spellings), then
`update(Px=..., q=..., l=..., u=...)` and `solve()`. Values of P (upper triangle, CSC
order) and A may change; their sparsity may not. Adaptive rho is time-based unless
`adaptive_rho_interval` is set, so it is set: the same inputs give the same iterates.

`solve()` of the public wrapper builds a results namespace from every info field on
each call (tens of microseconds); when the compiled solver object is reachable we call
it directly and read x, status and iterations from it, else we fall back to the API.
Its info and solution objects are views of the solver's own structs (the same object
on every access, updated by each solve), so they are fetched once, at setup; the
vectors go in positionally (pybind11's keyword matching is a second code path per
call). In flight every distinct call costs: the caches are cold after the 10 ms gap.
"""

from __future__ import annotations

import math

import numpy as np
import osqp
import scipy.sparse as sp

SOLVED = (int(osqp.SolverStatus.OSQP_SOLVED), int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE))
OSQP_INFTY = 1e30  # osqp.constant("OSQP_INFTY")


def upper_pattern(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of a dense n x n upper triangle, in CSC storage order."""
    rows = [r for c in range(n) for r in range(c + 1)]
    cols = [c for c in range(n) for _ in range(c + 1)]
    return np.array(rows), np.array(cols)


class FastQp:
    """min 1/2 x'Px + q'x  s.t.  l <= Ax <= u, set up once, updated in place.

    P is the upper triangle (CSC) with every entry that may ever be nonzero stored.
    """

    def __init__(self, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, lo: np.ndarray,
                 hi: np.ndarray, eps: float, *, rho_interval: int = 25,
                 max_iter: int = 4000) -> None:
        self.prob = osqp.OSQP()
        self.prob.setup(P, q, A, np.maximum(lo, -OSQP_INFTY),
                        np.minimum(hi, OSQP_INFTY), verbose=False, warm_starting=True,
                        polishing=False, adaptive_rho=True,
                        adaptive_rho_interval=rho_interval, eps_abs=eps, eps_rel=eps,
                        max_iter=max_iter, check_termination=5)
        self._solver = getattr(self.prob, "_solver", None)
        self._fast = all(hasattr(self._solver, a) for a in
                         ("update_data_vec", "update_data_mat", "solve", "solution", "info"))
        if self._fast:
            self._info, self._solution = self._solver.info, self._solver.solution
        self.failures = 0
        self.iterations = 0
        self.last_x: np.ndarray | None = None
        self.last_values: list[float] = []
        """last_x as floats (the finiteness check makes the list anyway)."""

    def update_p(self, Px: np.ndarray) -> None:
        """New values of P now (OSQP refactors its KKT system here, not at the next
        solve): for work done off a sample's path."""
        if self._fast:
            self._solver.update_data_mat(P_x=Px, P_i=None, A_x=None, A_i=None)
        else:  # pragma: no cover - other osqp builds
            self.prob.update(Px=Px)

    def solve(self, Px: np.ndarray | None, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              Ax: np.ndarray | None = None) -> np.ndarray | None:
        """New values in, x out (None, counted in `failures`, if OSQP did not solve).

        l and u must already lie within +-OSQP_INFTY (use it for "no bound").
        """
        if self._fast:
            s, info = self._solver, self._info
            s.update_data_vec(q, lo, hi)
            if Px is not None or Ax is not None:
                s.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)
            s.solve()
            status, x, self.iterations = info.status_val, self._solution.x, info.iter
        else:  # pragma: no cover - other osqp builds
            kwargs = {"q": q, "l": lo, "u": hi}
            if Px is not None:
                kwargs["Px"] = Px
            if Ax is not None:
                kwargs["Ax"] = Ax
            self.prob.update(**kwargs)
            res = self.prob.solve(raise_error=False)
            status, x, self.iterations = res.info.status_val, res.x, res.info.iter
        # sum of a list: a numpy reduction costs more than the ten additions
        values = None if x is None else x.tolist()
        if int(status) not in SOLVED or values is None or not math.isfinite(sum(values)):
            self.failures += 1
            return None
        self.last_x, self.last_values = x, values
        return x
