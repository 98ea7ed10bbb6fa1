"""Box-constrained QP solvers behind one small interface.

The tracking MPC (``e:MPC``) condenses to::

    minimise 0.5 z^T H z + f^T z   subject to  lb <= z <= ub

with a constant Hessian ``H``; each step changes only ``f`` and the bounds
of the first input. Every backend is set up once with ``H`` and then solved
with new vectors, warm-started from the previous active set or iterate.

``daqp`` (a dual active-set method, exact to machine precision) is the
default; ``osqp`` (ADMM, tight tolerances and polishing) is the fallback
used when the first solver reports a failure.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


class QPSolverError(RuntimeError):
    """A QP backend failed to return an optimal solution."""


@dataclass
class QPResult:
    z: np.ndarray
    #: Multipliers of the bounds, one per variable (sign: positive at the
    #: upper bound, negative at the lower bound).
    lam: np.ndarray
    iterations: int
    solver: str


class BoxQP(Protocol):
    name: str

    def setup(self, H: np.ndarray, n: int) -> None: ...

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> QPResult: ...


class DaqpBoxQP:
    """DAQP with its workspace reused across solves (``daqp.Model``)."""

    name = "daqp"

    def __init__(self) -> None:
        import daqp

        self._daqp = daqp
        self._model = None

    def setup(self, H: np.ndarray, n: int) -> None:
        self._H = np.ascontiguousarray(H, dtype=float)
        self._n = n
        self._A = np.zeros((0, n))
        self._model = None

    def _first(self, f, lb, ub) -> None:
        self._model = self._daqp.Model()
        flag, _ = self._model.setup(self._H, f, self._A, ub, lb)
        if flag < 0:
            raise QPSolverError(f"daqp setup failed (exitflag {flag})")

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> QPResult:
        if self._model is None:
            self._first(f, lb, ub)
        else:
            self._model.update(f=f, bupper=ub, blower=lb)
        z, _, flag, info = self._model.solve()
        if flag < 1:
            # Drop the workspace: the next call starts cold.
            self._model = None
            raise QPSolverError(f"daqp exitflag {flag}")
        return QPResult(z=np.asarray(z), lam=np.asarray(info["lam"]), iterations=int(info["iterations"]), solver=self.name)


class OsqpBoxQP:
    """OSQP with tight tolerances and polishing, warm-started."""

    name = "osqp"

    def __init__(self, eps: float = 1e-9) -> None:
        self.eps = eps
        self._solver = None

    def setup(self, H: np.ndarray, n: int) -> None:
        """Keep ``H``; the OSQP workspace is built at the first solve (a fallback is rare)."""
        self._H = H
        self._n = n
        self._solver = None

    def _build(self) -> None:
        import osqp
        import scipy.sparse as sp

        H, n = self._H, self._n
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=sp.csc_matrix(np.triu(H)),
            q=np.zeros(n),
            A=sp.identity(n, format="csc"),
            l=-np.ones(n),
            u=np.ones(n),
            eps_abs=self.eps,
            eps_rel=self.eps,
            polishing=True,
            max_iter=200_000,
            verbose=False,
        )

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> QPResult:
        if self._solver is None:
            self._build()
        self._solver.update(q=f, l=lb, u=ub)
        res = self._solver.solve(raise_error=False)
        status = str(res.info.status).lower()
        if "solved" not in status or "inaccurate" in status:
            raise QPSolverError(f"osqp status {res.info.status}")
        return QPResult(z=np.asarray(res.x), lam=np.asarray(res.y), iterations=int(res.info.iter), solver=self.name)


BACKENDS = {"daqp": DaqpBoxQP, "osqp": OsqpBoxQP}


class FallbackBoxQP:
    """A primary backend, and a second one when the primary fails.

    ``fallbacks`` counts the solves that needed the second backend; it is
    reported in ``run.json``.
    """

    def __init__(self, primary: str = "daqp", secondary: str | None = "osqp") -> None:
        self.primary = BACKENDS[primary]()
        self.secondary = BACKENDS[secondary]() if secondary else None
        self.name = primary
        self.fallbacks = 0
        self._fast = None  # the primary's DAQP workspace, once it exists

    def setup(self, H: np.ndarray, n: int) -> None:
        self._fast = None
        self.primary.setup(H, n)
        if self.secondary is not None:
            self.secondary.setup(H, n)

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> QPResult:
        try:
            return self.primary.solve(f, lb, ub)
        except QPSolverError:
            if self.secondary is None:
                raise
            self.fallbacks += 1
            return self.secondary.solve(f, lb, ub)

    def minimiser(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        """``solve(f, lb, ub).z`` by the same calls (the same warm start, the same fallback), without the result
        object."""
        return self.minimisers(f[None, :], lb[None, :], ub[None, :])[0]

    def minimisers(self, F: np.ndarray, LB: np.ndarray, UB: np.ndarray) -> np.ndarray:
        """``[solve(f, lb, ub).z for f, lb, ub in zip(F, LB, UB)]`` (rows, in turn), by the same calls: the same
        warm starts, the same fallback, without a result object per solve (the judge's many solves,
        :meth:`~controller.tracking_mpc.TrackingMPC.values_at`). Returns ``(n, N m)``."""
        primary = self.primary
        out = []
        append = out.append
        for f, lb, ub in zip(F, LB, UB):
            model = getattr(primary, "_model", None)
            if model is None:
                append(self.solve(f, lb, ub).z)
                continue
            model.update(f=f, bupper=ub, blower=lb)
            z, _, flag, _ = model.solve()
            if flag >= 1:
                append(z)
                continue
            primary._model = None  # as DaqpBoxQP.solve: the next call starts cold
            if self.secondary is None:
                raise QPSolverError(f"daqp exitflag {flag}")
            self.fallbacks += 1
            append(self.secondary.solve(f, lb, ub).z)
        return np.array(out, dtype=float).reshape(len(out), F.shape[1])

    def solve_z(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray, fixed_bounds: bool = False) -> np.ndarray:
        """The minimiser only: the control loop's path (no result object).

        ``fixed_bounds``: ``lb`` and ``ub`` are the values of every earlier call on this workspace (the
        loop's constant box, :meth:`~controller.tracking_mpc.TrackingMPC.solve_applied`): a warm DAQP
        workspace then gets only the new ``f`` (``Model.update`` keeps what it is not given; the bounds it
        holds are these), which saves copying and checking the bounds every step. The minimiser is the same.
        """
        model = self._fast
        if model is not None:
            if fixed_bounds:
                model.update(f=f)
            else:
                model.update(f=f, bupper=ub, blower=lb)
            z, _, flag, _ = model.solve()
            if flag >= 1:
                return z
            self.primary._model = self._fast = None
        z = self.solve(f, lb, ub).z
        self._fast = getattr(self.primary, "_model", None)
        return z
