"""Interval bound propagation of the feature network (certificates.interval).

Each bound is compared with an independent computation: the network's own
forward pass (controller.network) on dense grids, or closed forms.
"""

from __future__ import annotations

import json
import math

import dataclasses
import numpy as np
import pytest

from certificates.interval import FeatureNormBounds, feature_norm_bounds, propagate_box
from controller.network import ACTIVATIONS, FeatureNetwork, init_weights

X_LO = np.array([-np.pi / 6, -np.pi / 3])
X_HI = np.array([np.pi / 6, np.pi / 3])
PAPER_ACTS = ("relu", "relu", "tanh")


def _scaled(weights, s):
    return tuple((s * W, s * b) for W, b in weights)


def _dense_norms(weights, acts, lo, hi, n=301):
    axes = [np.linspace(l, h, n) for l, h in zip(lo, hi)]
    pts = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    phi = FeatureNetwork(weights, acts).features(pts)
    return np.linalg.norm(phi, axis=1)


@pytest.mark.parametrize("act", sorted(ACTIVATIONS))
def test_propagate_box_contains_samples(act):
    """Every sampled z_L of a box lies in that box's bounds (many boxes at once)."""
    rng = np.random.default_rng(1)
    acts = (act, "tanh", act)
    w = _scaled(init_weights([3, 6, 4, 5], rng), 2.5)
    centres = rng.uniform(-2, 2, size=(40, 3))
    widths = rng.uniform(0, 1.5, size=(40, 3))
    widths[0] = 0.0  # a degenerate box (a point)
    lo, hi = centres - widths, centres + widths
    zl, zh = propagate_box(w, acts, lo, hi)
    assert zl.shape == zh.shape == (40, 5)
    net = FeatureNetwork(w, acts)
    u = rng.random((40, 500, 3))
    pts = lo[:, None, :] + (hi - lo)[:, None, :] * u
    pts[:, 0, :] = lo  # the corners too
    pts[:, 1, :] = hi
    z = net.last_activation(pts.reshape(-1, 3)).reshape(40, 500, 5)
    assert np.all(z >= zl[:, None, :])
    assert np.all(z <= zh[:, None, :])
    # single-box call agrees with the vectorised one (BLAS rounding aside)
    zl3, zh3 = propagate_box(w, acts, lo[3], hi[3])
    np.testing.assert_allclose(zl3, zl[3], rtol=0, atol=1e-13)
    np.testing.assert_allclose(zh3, zh[3], rtol=0, atol=1e-13)


def test_propagate_box_affine_closed_form():
    """One identity layer: the bounds are W mid + b -+ |W| rad (rounding aside)."""
    rng = np.random.default_rng(2)
    W = rng.normal(size=(4, 3))
    b = rng.normal(size=4)
    lo = np.array([-1.0, 0.5, -0.25])
    hi = np.array([0.5, 2.0, 0.25])
    zl, zh = propagate_box(((W, b),), ("identity",), lo, hi)
    mid, rad = (lo + hi) / 2, (hi - lo) / 2
    np.testing.assert_allclose(zl, W @ mid + b - np.abs(W) @ rad, rtol=0, atol=1e-13)
    np.testing.assert_allclose(zh, W @ mid + b + np.abs(W) @ rad, rtol=0, atol=1e-13)
    assert np.all(zl <= W @ mid + b - np.abs(W) @ rad)  # outward, never inward
    assert np.all(zh >= W @ mid + b + np.abs(W) @ rad)


def test_propagate_box_rejects_empty_box():
    w = init_weights([2, 3], np.random.default_rng(0))
    with pytest.raises(ValueError):
        propagate_box(w, ("relu",), np.array([1.0, 0.0]), np.array([0.0, 1.0]))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_feature_norm_bounds_against_dense_sampling(seed, scale):
    """Paper architecture [2,5,5,3] relu/relu/tanh on the paper-like box."""
    w = _scaled(init_weights([2, 5, 5, 3], np.random.default_rng(seed)), scale)
    res = feature_norm_bounds(w, PAPER_ACTS, X_LO, X_HI)
    norms = _dense_norms(w, PAPER_ACTS, X_LO, X_HI)
    assert res.n_cells <= 20000
    assert res.sigma_sound >= norms.max()
    assert res.sigma_sound <= 1.01 * norms.max()
    assert res.m_sound <= norms.min()
    assert res.m_sound >= 1.0
    # the empirical sides are witnessed values, so they lie inside the sound ones
    assert res.sigma_empirical <= res.sigma_sound
    assert res.m_empirical >= res.m_sound
    assert res.sigma_empirical >= 0.999 * norms.max()
    # tanh last: the trivial bound sqrt(1 + n_L) = 2 holds and is not tighter here
    assert res.sigma_trivial == pytest.approx(2.0, abs=1e-12)
    assert res.sigma_trivial >= 2.0
    assert res.sigma_sound <= res.sigma_trivial


def test_diagonal_identity_network_closed_form():
    """z = D x + b with diagonal D: IBP on an aligned grid is exact."""
    D = np.diag([2.0, -0.5])
    b = np.array([0.3, 1.0])
    lo, hi = np.array([-1.0, -1.0]), np.array([0.5, 3.0])
    res = feature_norm_bounds(((D, b),), ("identity",), lo, hi, cells_per_dim=(7, 5))
    sup_sq = inf_sq = 0.0
    for i in range(2):
        ends = [D[i, i] * lo[i] + b[i], D[i, i] * hi[i] + b[i]]
        sup_sq += max(e * e for e in ends)
        inf_sq += 0.0 if min(ends) <= 0 <= max(ends) else min(e * e for e in ends)
    assert res.sigma_sound >= math.sqrt(1 + sup_sq)
    assert res.sigma_sound == pytest.approx(math.sqrt(1 + sup_sq), rel=1e-12)
    # first component crosses 0 (-1.7 .. 1.3), second lies in [-0.5, 1.5]: crosses too
    assert inf_sq == 0.0
    assert res.m_sound == 1.0
    # a box where neither component reaches 0
    lo2, hi2 = np.array([0.1, -1.0]), np.array([0.5, 1.5])
    res2 = feature_norm_bounds(((D, b),), ("identity",), lo2, hi2, cells_per_dim=4)
    m_exact = math.sqrt(1 + (2 * 0.1 + 0.3) ** 2 + (-0.5 * 1.5 + 1.0) ** 2)
    assert res2.m_sound <= m_exact
    assert res2.m_sound == pytest.approx(m_exact, rel=1e-12)
    assert res2.m_empirical == pytest.approx(m_exact, rel=1e-12)  # a grid vertex
    assert res2.sigma_trivial is None


def test_general_affine_sup_is_at_a_vertex():
    """|W x + b| is convex: its sup over the box is the largest vertex value."""
    rng = np.random.default_rng(5)
    W, b = rng.normal(size=(3, 2)), rng.normal(size=3)
    lo, hi = np.array([-0.4, -1.0]), np.array([0.8, 0.2])
    vertices = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    sup = np.sqrt(1 + np.max(np.sum((vertices @ W.T + b) ** 2, axis=1)))
    res = feature_norm_bounds(((W, b),), ("identity",), lo, hi)
    assert res.sigma_sound >= sup
    assert res.sigma_sound <= sup * (1 + 1e-3)
    assert res.sigma_empirical == pytest.approx(sup, rel=1e-12)  # vertices are sampled


def test_sigmoid_last_trivial_bound_and_budget():
    w = _scaled(init_weights([2, 8, 4], np.random.default_rng(7)), 10.0)
    res = feature_norm_bounds(w, ("tanh", "sigmoid"), X_LO, X_HI, budget=900)
    assert res.cells_per_dim == (30, 30) and res.n_cells == 900
    assert res.sigma_trivial == pytest.approx(math.sqrt(5.0), rel=1e-12)
    assert res.sigma_sound == min(res.sigma_ibp, res.sigma_trivial)
    norms = _dense_norms(w, ("tanh", "sigmoid"), X_LO, X_HI, n=201)
    assert res.sigma_sound >= norms.max()
    assert res.m_sound <= norms.min()


def test_default_cell_count_and_to_dict():
    w = init_weights([3, 4, 2], np.random.default_rng(0))
    lo, hi = -np.ones(3), np.ones(3)
    res = feature_norm_bounds(w, ("relu", "elu"), lo, hi, budget=1000)
    assert res.cells_per_dim == (10, 10, 10)
    res2 = feature_norm_bounds(w, ("relu", "elu"), lo, hi, budget=999)
    assert res2.cells_per_dim == (9, 9, 9)
    d = res.to_dict()
    json.dumps(d)
    assert isinstance(res, FeatureNormBounds)
    assert set(d) >= {"sigma_sound", "sigma_empirical", "m_sound", "m_empirical",
                      "sigma_trivial", "method", "n_cells"}
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.sigma_sound = 0.0  # frozen
