"""Adaptive law (e:update_law) and projection (e:projection)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from controller.adaptive import AdaptiveLaw, project_columns
from controller.network import FeatureNetwork, init_weights
from controller.system import LinearPrior


def test_residual_decays_at_rate_one_minus_theta(paper_plant):
    """Constant h at a fixed state: u^a + h shrinks by (1 - theta) per step (closed form)."""
    A, B = paper_plant
    prior = LinearPrior(A, B)
    net = FeatureNetwork(init_weights([2, 5, 3], np.random.default_rng(0)), ("relu", "tanh"))
    theta, h = 0.3, np.array([0.2])
    law = AdaptiveLaw(net.n_features, 1, theta, [10.0])  # bound never active
    x = np.array([0.1, -0.2])
    phi = net.features(x)
    u_m = np.array([0.05])
    residuals = []
    for _ in range(15):
        u_a = law.control(phi)
        x_next = prior.step(x, u_a + u_m, h)
        u_tilde = prior.matched_residual(x, x_next, u_m)
        assert np.allclose(u_tilde, u_a + h, atol=1e-12)
        residuals.append(float(u_tilde[0]))
        law.update(phi, u_tilde)
    expected = h[0] * (1 - theta) ** np.arange(15)
    assert np.allclose(residuals, expected, rtol=1e-9, atol=1e-14)


def test_multi_input_update_matches_formula():
    rng = np.random.default_rng(1)
    p, m = 4, 3
    law = AdaptiveLaw(p, m, 0.5, np.full(m, 100.0), K0=rng.standard_normal((p, m)))
    phi = np.concatenate([[1.0], rng.standard_normal(p - 1)])
    ut = rng.standard_normal(m)
    K_expected = law.K + 0.5 / (phi @ phi) * np.outer(phi, ut)
    law.update(phi, ut)
    assert np.allclose(law.K, K_expected)


@settings(max_examples=200, deadline=None)
@given(
    K=arrays(np.float64, (5, 3), elements=st.floats(-1e3, 1e3)),
    W=arrays(np.float64, (3,), elements=st.floats(1e-3, 10.0)),
)
def test_projection_keeps_columns_within_bounds(K, W):
    P = project_columns(K, W)
    norms = np.linalg.norm(P, axis=0)
    assert np.all(norms <= W * (1 + 1e-12))
    for i in range(3):
        if np.linalg.norm(K[:, i]) <= W[i]:
            assert np.array_equal(P[:, i], K[:, i])
        else:  # scaled, same direction
            assert np.allclose(P[:, i] * np.linalg.norm(K[:, i]), K[:, i] * W[i], rtol=1e-9, atol=1e-9)


def test_projection_property_e_effect_projection():
    """(W* - K)^T (K_bar - K) <= 0 for any W* in the ball (the property the proof uses)."""
    rng = np.random.default_rng(2)
    for _ in range(500):
        W = rng.uniform(0.1, 2.0, 2)
        K_bar = rng.standard_normal((4, 2)) * 3
        K = project_columns(K_bar, W)
        for i in range(2):
            w = rng.standard_normal(4)
            w *= W[i] * rng.uniform(0, 1) / np.linalg.norm(w)
            assert (w - K[:, i]) @ (K_bar[:, i] - K[:, i]) <= 1e-12


def test_single_input_update_is_bitwise_the_numpy_scalar_arithmetic():
    """The one-input update on Python floats against the same steps on numpy scalars (the form it replaced):
    theta / |phi|^2, times u_tilde_0, times phi, subtracted; the projection when |w|^2 > W2; every weight the
    same double, also with the projection active and with phi = 0 (an infinite step, as numpy gives it)."""
    import math

    rng = np.random.default_rng(7)
    for W_bar in (0.05, 100.0):
        law = AdaptiveLaw(4, 1, 0.5, [W_bar], K0=rng.standard_normal((4, 1)) * 0.01)
        w = law._w.copy()
        for k in range(300):
            phi = np.concatenate([[1.0], np.tanh(rng.standard_normal(3) * 3)])
            ut = rng.standard_normal(1) * rng.choice([1e-6, 1.0, 100.0])
            c = law.theta / phi.dot(phi)
            w -= (c * ut[0]) * phi
            n2 = w.dot(w)
            if n2 > law._W2_0:
                w *= law._W_eff0 / math.sqrt(n2)
            law.update(phi, ut)
            assert np.array_equal(law._w, w), k
    zero = AdaptiveLaw(3, 1, 0.5, [1.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        zero.update(np.zeros(3), np.array([0.1]))
    assert np.all(np.isnan(zero._w))
