"""The box-QP backends behind FallbackBoxQP: the judge's minimiser path against the result path."""

from __future__ import annotations

import numpy as np

from controller.qp import FallbackBoxQP, QPResult


def _qp(rng, n=8):
    M = rng.standard_normal((n, n))
    return M @ M.T + n * np.eye(n)


def test_minimiser_is_bitwise_solve_z_of_the_same_sequence():
    """minimiser(f, lb, ub) makes the calls solve() makes (the same warm start): the same minimisers, in turn."""
    rng = np.random.default_rng(0)
    H = _qp(rng)
    a, b = FallbackBoxQP(), FallbackBoxQP()
    a.setup(H, 8)
    b.setup(H, 8)
    for _ in range(100):
        f = rng.standard_normal(8) * rng.choice([0.1, 10.0])
        lb, ub = -rng.uniform(0.1, 1, 8), rng.uniform(0.1, 1, 8)
        assert np.array_equal(a.solve(f, lb, ub).z, b.minimiser(f, lb, ub))


def test_minimiser_falls_back_as_solve_does():
    """A failing DAQP solve: the secondary answers, the failure is counted, and the next call starts cold."""
    rng = np.random.default_rng(1)
    H = _qp(rng)
    qp = FallbackBoxQP()
    qp.setup(H, 8)
    f, lb, ub = rng.standard_normal(8), -np.ones(8), np.ones(8)
    qp.minimiser(f, lb, ub)

    class Failing:
        def update(self, **kwargs):
            pass

        def solve(self):
            return np.zeros(8), 0.0, -1, {}

    qp.primary._model = Failing()
    seen = []
    qp.secondary.solve = lambda f, lb, ub: seen.append(1) or QPResult(np.full(8, 0.5), np.zeros(8), 1, "osqp")
    assert np.array_equal(qp.minimiser(f, lb, ub), np.full(8, 0.5))
    assert qp.fallbacks == 1 and seen == [1] and qp.primary._model is None
    z = qp.minimiser(f, lb, ub)  # cold again: DAQP
    assert qp.fallbacks == 1 and np.all(np.abs(z) <= 1 + 1e-9)
