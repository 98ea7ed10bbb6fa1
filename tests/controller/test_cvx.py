"""controller.cvx.solve: a solver crash or non-finite data is a SolverError, nothing else is swallowed."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from controller.cvx import solve


def _raising(exc: BaseException):
    class Fake:
        def solve(self, **_):
            raise exc

    return Fake()


def _panic(message: str) -> BaseException:
    kind = type("PanicException", (BaseException,), {"__module__": "pyo3_runtime"})
    return kind(message)


def test_a_rust_panic_becomes_a_solver_error():
    with pytest.raises(cp.error.SolverError, match="crashed: Eigval error"):
        solve(_raising(_panic("Eigval error: Eigen(1)\nmore")), cp.CLARABEL)


def test_interrupts_and_other_errors_pass_through():
    for exc in (KeyboardInterrupt(), SystemExit(3), ValueError("another problem"), RuntimeError("bug")):
        with pytest.raises(type(exc)):
            solve(_raising(exc), cp.CLARABEL)


def test_non_finite_problem_data_is_a_solver_error():
    x = cp.Variable()
    prob = cp.Problem(cp.Minimize(cp.square(x) * np.inf + x), [x >= 1])
    with pytest.raises(cp.error.SolverError, match="not finite"):
        solve(prob, cp.CLARABEL)


def test_a_good_problem_is_solved():
    x = cp.Variable()
    value = solve(cp.Problem(cp.Minimize(cp.square(x - 2))), cp.CLARABEL)
    assert abs(value) < 1e-8 and abs(float(x.value) - 2) < 1e-6
