"""The empirical beta's LP on many points: constraint generation against the whole LP."""

from __future__ import annotations

import numpy as np
import pytest

from deepmpc_verify import observed


def _points(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, 2)) * np.logspace(-4, 0, n)[:, None]
    r2 = np.sum(x**2, axis=1)
    phi = np.hstack([np.ones((n, 1)), np.tanh(x @ rng.standard_normal((2, 3)))])
    h = phi @ np.array([[0.2], [-0.1], [0.05], [0.3]]) + rng.uniform(-1, 1, (n, 1)) * r2[:, None] * 3.0
    return h, phi, r2


def test_constraint_generation_finds_the_whole_lps_optimum(monkeypatch):
    """Above LP_WHOLE_POINTS the LP is solved on a growing subset of its points: the same optimum (to the
    solver's tolerance) as the LP over every point, and its W* meets every point's rows."""
    h, phi, r2 = _points(3 * observed.LP_WHOLE_POINTS // 2)
    rounds = []
    import scipy.optimize

    real = scipy.optimize.linprog

    def counting(*args, **kwargs):
        rounds.append(kwargs["A_ub"].shape[0] // 2)
        return real(*args, **kwargs)

    monkeypatch.setattr(scipy.optimize, "linprog", counting)
    fast = observed._fit_beta(h, phi, r2)
    assert 1 <= len(rounds) and max(rounds) < r2.size  # never the whole LP
    monkeypatch.setattr(observed, "LP_WHOLE_POINTS", 10 * r2.size)
    whole = observed._fit_beta(h, phi, r2)
    assert rounds[-1] == r2.size
    assert fast["value"] == pytest.approx(whole["value"], rel=1e-7)
    # Every point's ratio at the generated W* is no larger than at the whole LP's W* (both meet the rows, which
    # are divided by |x_t|, to HiGHS's tolerance: at |x_t|^2 = 1e-11 that allows a ratio above beta).
    ratio = np.abs(fast["residual"][:, 0]) / r2
    assert np.max(ratio) <= np.max(np.abs(whole["residual"][:, 0]) / r2) * (1 + 1e-9)
    large = r2 > 1e-4  # where the rows' tolerance is small against beta
    assert np.max(ratio[large]) <= fast["value"] * (1 + 1e-6)


def test_a_failed_generated_lp_says_what_failed(monkeypatch):
    import scipy.optimize

    h, phi, r2 = _points(observed.LP_WHOLE_POINTS + 10, seed=1)

    class Infeasible:
        status, x, message = 2, None, "The problem is infeasible. (HiGHS Status 8)"

    monkeypatch.setattr(scipy.optimize, "linprog", lambda *a, **k: Infeasible())
    fit = observed._fit_beta(h, phi, r2)
    assert fit["value"] is None and fit["failure"].startswith("HiGHS highs reported the problem infeasible")
