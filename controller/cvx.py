"""One way to call a cvxpy solver: a crash of the solver is a ``SolverError``, never an escape.

Clarabel is written in Rust; on some inputs (e.g. an SDP whose data
overflowed) it panics, and pyo3 raises ``PanicException``, a
``BaseException`` that every ``except Exception`` lets through; cvxpy
itself raises ``ValueError`` on data that is ``inf`` or ``nan``. Every
solve of the project goes through :func:`solve`, so both are handled where
a failed solve already is (not proven, no witness, infeasible governor).
"""

from __future__ import annotations

import cvxpy as cp


def solve(problem: cp.Problem, solver: str, **options) -> float:
    """``problem.solve(solver=solver, **options)``; a solver panic raises :class:`cvxpy.error.SolverError`."""
    try:
        return problem.solve(solver=solver, **options)
    except ValueError as exc:
        # cvxpy refuses data that overflowed to inf or nan before the solver sees it: the problem cannot be posed.
        if "NaN or Inf" not in str(exc):
            raise
        raise cp.error.SolverError(f"{solver}: the problem data is not finite") from None
    except (KeyboardInterrupt, SystemExit, GeneratorExit):
        raise
    except BaseException as exc:
        if isinstance(exc, cp.error.SolverError) or not _is_panic(exc):
            raise
        raise cp.error.SolverError(f"{solver} crashed: {str(exc).splitlines()[0] if str(exc) else 'panic'}") from None


def _is_panic(exc: BaseException) -> bool:
    """A Rust panic surfaced by pyo3 (its type lives in the module ``pyo3_runtime``)."""
    kind = type(exc)
    return kind.__name__ == "PanicException" or kind.__module__ == "pyo3_runtime"
