"""``AdaptiveLaw.update`` against the paper's law computed here (issue 16): projection active, one input and several.

The reference step is written from the module's equations, independently of
the class::

    K_bar_{t+1} = K_t + theta / |phi|^2  phi  u_tilde_t^T        (e:update_law)
    K^(i)_{t+1} = K_bar^(i) min(1, W_bar_i / |K_bar^(i)|)          (e:projection)

The bounds ``W_bar_i`` range over 0.01 .. 10 (below and above 1, where
``|K|^2`` and ``|K|`` compare differently with ``W_bar`` and ``W_bar^2``) and
the updates are large enough that the projection is often active.

The certificate's premises ``|K^(i)| <= W_bar_i`` and ``|u^a_i| <= W_bar_i
sqrt(n)`` (``n = n_L + 1``) are checked exactly, in rational arithmetic, on
the floats the class computes, with saturated features aligned to the column
(the margin ``kappa_n`` of ``projection_margin`` makes them hold; without it
they fail by a few ulps).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import controller.adaptive as adaptive
from controller.adaptive import AdaptiveLaw, project_columns, projection_margin


def _hand_projection(K: np.ndarray, W_bar: np.ndarray) -> np.ndarray:
    """``e:projection`` column by column, with Python floats."""
    out = np.array(K, float)
    for i in range(K.shape[1]):
        norm = sum(float(v) ** 2 for v in K[:, i]) ** 0.5
        if norm > W_bar[i]:
            out[:, i] = [float(v) * (W_bar[i] / norm) for v in K[:, i]]
    return out


def _reference_step(K: np.ndarray, theta: float, W_bar: np.ndarray, phi: np.ndarray, u_tilde: np.ndarray) -> np.ndarray:
    K_bar = K + (theta / float(phi @ phi)) * np.outer(phi, u_tilde)
    return _hand_projection(K_bar, W_bar)


def _close(a: np.ndarray, b: np.ndarray, rtol: float = 1e-12) -> None:
    scale = max(1.0, float(np.max(np.abs(b))))
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale)


# --------------------------------------------------------------------------- project_columns by hand


def test_project_columns_against_a_hand_computation():
    K = np.array([[3.0, 0.1, 0.0], [4.0, 0.2, 2.0]])  # column norms 5, sqrt(0.05), 2
    W = np.array([2.5, 1.0, 2.0])
    P = project_columns(K, W)
    np.testing.assert_allclose(P[:, 0], [1.5, 2.0], rtol=1e-15)  # scaled by 2.5 / 5
    assert np.array_equal(P[:, 1], K[:, 1])  # inside: unchanged
    assert np.array_equal(P[:, 2], K[:, 2])  # on the boundary: unchanged
    # Below 1: a column of norm 0.5 against W = 0.3 (0.5^2 = 0.25 < 0.3, yet 0.5 > 0.3) is scaled.
    P = project_columns(np.array([[0.3], [0.4]]), np.array([0.3]))
    np.testing.assert_allclose(P[:, 0], [0.18, 0.24], rtol=1e-15)


# --------------------------------------------------------------------------- deterministic boundary cases


@pytest.mark.parametrize("m", [1, 2, 3])
def test_a_column_between_W_bar_and_its_square_is_handled_as_the_projection_says(m):
    """``W_bar = 4``: a norm of 3 is inside (not scaled up); ``W_bar = 0.25``: a norm of 0.4 is outside."""
    p, theta = 3, 0.5
    phi = np.array([1.0, 0.0, 0.0])
    for W, target, expected in ((4.0, 3.0, 3.0), (0.25, 0.4, 0.25)):
        law = AdaptiveLaw(p, m, theta, np.full(m, W))
        # One step from K = 0: column i becomes theta u_tilde_i phi / |phi|^2 = [target, 0, 0].
        law.update(phi, np.full(m, target / theta))
        np.testing.assert_allclose(law.column_norms(), np.full(m, expected), rtol=1e-14)
        np.testing.assert_allclose(law.K, np.outer(phi, np.full(m, expected)), rtol=1e-14)


# --------------------------------------------------------------------------- hypothesis: projection often active


@st.composite
def _problems(draw, large_updates: bool = True):
    m = draw(st.integers(1, 3))
    p = draw(st.integers(2, 6))
    theta = draw(st.floats(0.01, 0.99))
    W_bar = np.array([10.0 ** draw(st.floats(-2.0, 1.0)) for _ in range(m)])
    K0_scale = draw(st.floats(0.0, 3.0))
    seed = draw(st.integers(0, 2**32 - 1))
    steps = draw(st.integers(1, 12))
    rng = np.random.default_rng(seed)
    K0 = rng.standard_normal((p, m)) * K0_scale * W_bar
    seq = []
    for _ in range(steps):
        phi = np.concatenate([[1.0], rng.uniform(-3.0, 3.0, p - 1)])  # bias feature first
        if large_updates:
            # Column i moves by theta |u_tilde_i| / |phi|: up to a few W_bar_i, so the ball is left often.
            u = rng.uniform(-1.0, 1.0, m) * W_bar * np.linalg.norm(phi) / theta * rng.uniform(0.2, 4.0)
        else:
            u = rng.uniform(-1.0, 1.0, m) * 1e-3
        seq.append((phi, u))
    return m, p, theta, W_bar, K0, seq


@settings(max_examples=300, deadline=None)
@given(_problems())
def test_update_is_the_projected_law_and_keeps_every_column_within_its_bound(problem):
    m, p, theta, W_bar, K0, seq = problem
    law = AdaptiveLaw(p, m, theta, W_bar, K0=K0)
    K = _hand_projection(K0, W_bar)
    _close(law.K, K)
    for phi, u in seq:
        before = law.K
        law.update(phi, u)
        K = _reference_step(before, theta, W_bar, phi, u)
        _close(law.K, K)
        _close(law.K, project_columns(before + (theta / (phi @ phi)) * np.outer(phi, u), W_bar))
        norms = np.linalg.norm(law.K, axis=0)
        assert np.all(norms <= W_bar * (1 + 1e-12)), (norms, W_bar)
        np.testing.assert_allclose(law.column_norms(), norms, rtol=1e-12)
        np.testing.assert_allclose(law.control(phi), -law.K.T @ phi, rtol=1e-12, atol=1e-12 * np.abs(law.K).max())


@settings(max_examples=100, deadline=None)
@given(_problems(large_updates=False))
def test_an_inactive_projection_leaves_the_unprojected_update(problem):
    m, p, theta, _, K0, seq = problem
    W_bar = np.full(m, 1e6)  # never active: the column norms stay far below
    law = AdaptiveLaw(p, m, theta, W_bar, K0=K0)
    assert np.array_equal(law.K, K0)
    K = np.array(K0, float)
    for phi, u in seq:
        law.update(phi, u)
        K = K + (theta / (phi @ phi)) * np.outer(phi, u)
        _close(law.K, K, rtol=1e-13)


def test_the_projection_is_active_in_most_generated_steps():
    """The large-update strategy does exercise the projection (a check on the test itself)."""
    active = total = 0
    rng = np.random.default_rng(0)
    for _ in range(200):
        m = int(rng.integers(1, 4))
        W_bar = 10.0 ** rng.uniform(-2, 1, m)
        theta = rng.uniform(0.01, 0.99)
        K = np.zeros((4, m))
        for _ in range(5):
            phi = np.concatenate([[1.0], rng.uniform(-3, 3, 3)])
            u = rng.uniform(-1, 1, m) * W_bar * np.linalg.norm(phi) / theta * rng.uniform(0.2, 4.0)
            K_bar = K + (theta / (phi @ phi)) * np.outer(phi, u)
            active += int(np.sum(np.linalg.norm(K_bar, axis=0) > W_bar))
            total += m
            K = _hand_projection(K_bar, W_bar)
    assert 0.3 < active / total < 0.95


@pytest.mark.parametrize("theta", [0.0, 1.0, -0.1, 1.5, 2.0, 10.0])
def test_theta_outside_the_open_unit_interval_is_refused(theta):
    """The paper's law needs 0 < theta < 1 (Lemma 1): both ends and beyond are refused."""
    with pytest.raises(ValueError, match="theta must lie in"):
        AdaptiveLaw(3, 1, theta, [1.0])


@pytest.mark.parametrize("theta", [1e-9, 0.5, 1.0 - 1e-12])
def test_theta_inside_the_open_unit_interval_is_accepted(theta):
    assert AdaptiveLaw(3, 1, theta, [1.0]).theta == theta


@pytest.mark.parametrize("W_bar", [[0.0], [1.0, 0.0], [-1.0, 2.0]])
def test_a_bound_that_is_not_positive_is_refused(W_bar):
    with pytest.raises(ValueError, match="every W_bar_i must be positive"):
        AdaptiveLaw(3, len(W_bar), 0.5, W_bar)


# --------------------------------------------------------------------------- exact: |K^(i)| <= W_bar_i, |u^a_i| <= W_bar_i sqrt(n)


def _sq_norm(w: np.ndarray) -> Fraction:
    """``sum w_j^2`` exactly (the floats' binary values over a common power-of-two denominator)."""
    pairs = [float(v).as_integer_ratio() for v in w]
    D = max(d for _, d in pairs)
    return Fraction(sum((p * (D // d)) ** 2 for p, d in pairs), D * D)


def _aligned(w: np.ndarray) -> np.ndarray:
    """Saturated features ``[1, +-1, ...]`` with ``|phi . w| = sum |w_j|`` (the largest for ``|phi_j| <= 1``)."""
    s0 = 1.0 if w[0] >= 0 else -1.0
    phi = np.where(w >= 0, s0, -s0)
    phi[0] = 1.0
    return phi


def _search(trials: int, seed: int):
    """Adversarial steps, checked exactly: ``{(path, claim): [worst excess, inputs, count]}`` of the violations.

    ``n`` from 2 to 300, ``W_bar`` in 0.01 .. 10 (not powers of two), columns
    pushed to the boundary by the constructor (a large aligned ``K0``) and by
    updates up to ``1e6`` times the ball along saturated features.  Also
    returns how many checked columns lay within ``1e-12`` of their bound.
    """
    rng = np.random.default_rng(seed)
    found: dict = {}
    at_boundary = checked = 0

    def check(law, n, W_bar, phi, path, what):
        nonlocal at_boundary, checked
        W = -law.K
        for i in range(W.shape[1]):
            W2 = Fraction(float(W_bar[i])) ** 2
            sq = _sq_norm(W[:, i])
            checked += 1
            at_boundary += int(sq >= W2 * (1 - Fraction(1, 10**12)))
            excesses = [("K_column_norms", sq - W2, None)]
            for p in (_aligned(W[:, i]), phi):
                if p is not None:
                    excesses += [("ua_bound", Fraction(float(u)) ** 2 - Fraction(float(W_bar[k])) ** 2 * n, k)
                                 for k, u in enumerate(law.control(p))]
            for claim, ex, k in excesses:
                if ex > 0:
                    entry = found.setdefault((path, claim), [ex, None, 0])
                    entry[2] += 1
                    if ex >= entry[0]:
                        entry[0], entry[1] = ex, (what, n, float(W_bar[i if k is None else k]))

    for trial in range(trials):
        n = int(round(np.exp(rng.uniform(np.log(2), np.log(300)))))
        m = 1 if trial % 2 == 0 else int(rng.integers(2, 4))
        path = "one input" if m == 1 else "several inputs"
        W_bar = 10.0 ** rng.uniform(-2.0, 1.0, m)
        theta = rng.uniform(0.05, 0.95)
        K0 = None
        if rng.uniform() < 0.5:  # the constructor projects a large column along saturated features
            signs = np.concatenate([[1.0], rng.choice([-1.0, 1.0], n - 1)])
            K0 = np.outer(signs, -W_bar * rng.choice([-1.0, 1.0], m) * 10.0 ** rng.uniform(0.0, 6.0, m))
        law = AdaptiveLaw(n, m, theta, W_bar, K0=K0)
        check(law, n, W_bar, None, path, "constructor")
        for _ in range(2):
            if rng.uniform() < 0.8:
                phi = np.concatenate([[1.0], np.tanh(rng.choice([-40.0, 40.0], n - 1))])  # saturated: exactly +-1
            else:
                phi = np.concatenate([[1.0], np.tanh(rng.normal(0.0, 3.0, n - 1))])
            u = rng.choice([-1.0, 1.0], m) * W_bar * np.sqrt(n) / theta * 10.0 ** rng.uniform(-0.3, 6.0, m)
            law.update(phi, u)
            check(law, n, W_bar, phi, path, "update")
    return found, at_boundary, checked


def test_the_column_and_input_bounds_hold_exactly_in_floats_on_adversarial_inputs():
    """``sum w_j^2 <= W_bar_i^2`` and ``u^a_i^2 <= W_bar_i^2 n`` in exact arithmetic, both code paths."""
    found, at_boundary, checked = _search(3000, seed=0)
    assert not found, {k: (float(v[0]), v[1], v[2]) for k, v in found.items()}
    assert at_boundary > 0.6 * checked  # the columns did sit at their bounds (a check on the test itself)


def test_without_the_margin_the_same_search_finds_exact_violations(monkeypatch):
    """The paper's projection in floats (``kappa = 0``) beats both bounds by a few ulps, on both paths."""
    monkeypatch.setattr(adaptive, "projection_margin", lambda n: Fraction(0))
    found, _, _ = _search(300, seed=0)
    for path in ("one input", "several inputs"):
        for claim in ("K_column_norms", "ua_bound"):
            assert found.get((path, claim), [0, None, 0])[2] > 0, (path, claim, sorted(found))


def test_a_column_along_saturated_features_beats_the_bound_by_an_ulp_without_the_margin(monkeypatch):
    """``n = 2``, ``W_bar = 1.1``, ``phi = [1, 1]``, a large step from 0: the paper's projection gives
    ``u^a = 1.5556349186104048 > 1.1 sqrt(2)``; with the margin the bound holds."""
    phi, u = np.ones(2), np.array([-1000.0])
    for m in (1, 2):
        law = AdaptiveLaw(2, m, 0.5, np.full(m, 1.1))
        law.update(phi, np.full(m, u[0]))
        for i, ua in enumerate(law.control(phi)):
            assert Fraction(float(ua)) ** 2 <= Fraction(1.1) ** 2 * 2
            assert _sq_norm(-law.K[:, i]) <= Fraction(1.1) ** 2
    monkeypatch.setattr(adaptive, "projection_margin", lambda n: Fraction(0))
    for m in (1, 2):
        law = AdaptiveLaw(2, m, 0.5, np.full(m, 1.1))
        law.update(phi, np.full(m, u[0]))
        ua = law.control(phi)
        assert float(ua[0]) == 1.5556349186104048
        assert Fraction(float(ua[0])) ** 2 - Fraction(1.1) ** 2 * 2 == Fraction(8592503115994969, 2**104)
        assert _sq_norm(-law.K[:, 0]) - Fraction(1.1) ** 2 == Fraction(8592503115994969, 2**105)


def test_the_margin_is_tiny_and_closes_the_rounding_analysis_exactly():
    """``0 < kappa_n < 1e-12`` for ``n <= 1000`` (about ``(3 n + 7) u / 2``), and ``(1 - kappa_n)^2 <= Q_n``."""
    u = Fraction(1, 2**53)
    for n in list(range(1, 50)) + [99, 101, 256, 500, 999, 1000]:
        kappa = projection_margin(n)
        assert 0 < kappa < Fraction(1, 10**12)
        assert abs(kappa / ((3 * n + 7) * u / 2) - 1) < Fraction(1, 10**9)
        gamma = n * u / (1 - n * u)
        R = (1 + u) ** 4 / ((1 - u) ** 2 * (1 - gamma))  # |w|^2 <= R W_eff^2 after a projection
        assert (1 - kappa) ** 2 * (1 + u) * (1 + gamma) ** 2 * R <= 1
    law = AdaptiveLaw(6, 3, 0.5, [0.3, 1.1, 7.7])
    for W_bar, W_eff in zip(law.W_bar, law._W_eff):
        shrunk = Fraction(float(W_bar)) * (1 - projection_margin(6))
        assert Fraction(float(W_eff)) <= shrunk < Fraction(np.nextafter(W_eff, np.inf))  # rounded down
        assert 1 - 1e-14 < W_eff / W_bar < 1


@pytest.mark.parametrize("W_bar", [[2.0**-301], [1e-100], [2.0**301], [float("inf")], [float("nan")]])
def test_a_bound_outside_the_premise_of_the_margin_is_refused(W_bar):
    """The rounding analysis assumes ``2^-300 <= W_bar_i <= 2^300`` (no underflow of ``W_bar_i^2``)."""
    with pytest.raises(ValueError, match=r"must lie in \[2\^-300, 2\^300\]"):
        AdaptiveLaw(3, 1, 0.5, W_bar)
