"""Tests for certificates.polytope, each against an independent computation.

References used: closed-form box support functions, scipy.spatial.ConvexHull
(Qhull) for vertices and H-representations of random polytopes, and the
vertex-based Pontryagin difference (intersection of translates).
"""

from __future__ import annotations

import dataclasses
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from certificates.polytope import (
    Box,
    HPolytope,
    convex_hull_2d,
    minkowski_sum_support,
    pontryagin_difference,
    pontryagin_difference_vertex,
)


def _random_hull(rng: np.random.Generator, d: int, n: int, scale: float = 1.0,
                 center: np.ndarray | None = None) -> tuple[HPolytope, np.ndarray]:
    """Random polytope: H-form from Qhull facets, and its Qhull vertices."""
    pts = scale * rng.standard_normal((n, d))
    if center is not None:
        pts = pts + center
    hull = ConvexHull(pts)
    eq = hull.equations  # rows [a, c] with a^T x + c <= 0 inside
    return HPolytope(eq[:, :-1], -eq[:, -1]), pts[hull.vertices]


def _unit_directions(rng: np.random.Generator, d: int, k: int) -> np.ndarray:
    D = rng.standard_normal((k, d))
    return D / np.linalg.norm(D, axis=1, keepdims=True)


def _same_point_set(P: np.ndarray, Q: np.ndarray, tol: float) -> bool:
    if P.shape != Q.shape:
        return False
    dist = np.linalg.norm(P[:, None, :] - Q[None, :, :], axis=2)
    return bool(np.all(dist.min(axis=1) < tol) and np.all(dist.min(axis=0) < tol))


def _signed_area(V: np.ndarray) -> float:
    x, y = V[:, 0], V[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def test_box_support_lp_matches_closed_form() -> None:
    rng = np.random.default_rng(1)
    lo, hi = np.array([-1.0, -0.5, 0.2]), np.array([2.0, 0.5, 0.3])
    D = rng.standard_normal((40, 3))
    lp = HPolytope.from_box(lo, hi).support(D)
    closed = np.maximum(D * hi, D * lo).sum(axis=1)  # written out here, not Box.support
    np.testing.assert_allclose(lp, closed, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(Box(lo, hi).support(D), closed, rtol=0, atol=1e-14)
    assert isinstance(HPolytope.from_box(lo, hi).support(D[0]), float)


def test_box_vertices_and_support_agree() -> None:
    box = Box([-1.0, 0.0, 2.0], [1.0, 3.0, 2.5])
    V = box.vertices()
    assert V.shape == (8, 3)
    assert len({tuple(v) for v in V}) == 8
    D = np.random.default_rng(2).standard_normal((30, 3))
    np.testing.assert_allclose(box.support(D), (D @ V.T).max(axis=1), atol=1e-14)
    np.testing.assert_array_equal(box.to_hpolytope().contains(V, tol=1e-12), np.ones(8, bool))


def test_support_unbounded_and_empty() -> None:
    half_plane = HPolytope(np.array([[1.0, 0.0]]), np.array([1.0]))
    assert half_plane.support(np.array([1.0, 0.0])) == pytest.approx(1.0)
    assert half_plane.support(np.array([0.0, 1.0])) == np.inf
    empty = HPolytope(np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0]))  # x <= -1 and x >= 1
    assert empty.support(np.array([1.0])) == -np.inf
    assert empty.is_empty()


def test_contains_with_tolerance() -> None:
    P = HPolytope.from_box([0.0, 0.0], [1.0, 1.0])
    pts = np.array([[0.5, 0.5], [1.0, 1.0], [1.0 + 1e-12, 0.5], [1.1, 0.5]])
    np.testing.assert_array_equal(P.contains(pts), [True, True, True, False])
    assert P.contains(np.array([1.05, 0.5]), tol=0.1)


def test_chebyshev_center_of_box_and_triangle() -> None:
    c, r = HPolytope.from_box([0.0, -1.0], [4.0, 1.0]).chebyshev_center()
    assert r == pytest.approx(1.0)
    assert c[1] == pytest.approx(0.0, abs=1e-9)
    # Right triangle with legs 1: inradius (a + b - c)/2 = (2 - sqrt 2)/2.
    tri = HPolytope(np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]), np.array([0.0, 0.0, 1.0]))
    c, r = tri.chebyshev_center()
    assert r == pytest.approx((2 - np.sqrt(2)) / 2, rel=1e-9)
    np.testing.assert_allclose(c, [r, r], atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_vertices_match_qhull_with_redundant_rows(seed: int) -> None:
    rng = np.random.default_rng(seed)
    P, V_ref = _random_hull(rng, 2, 25)
    # Redundant rows: facets pushed outward, duplicates and a row touching a vertex.
    extra_A = np.vstack([P.A[:5], P.A[:3], rng.standard_normal((4, 2))])
    extra_b = np.concatenate([P.b[:5] + 0.3, P.b[:3], np.zeros(4)])
    extra_b[-4:] = np.max(extra_A[-4:] @ V_ref.T, axis=1) + np.array([0.0, 0.5, 1.0, 2.0])
    Pr = HPolytope(np.vstack([P.A, extra_A]), np.concatenate([P.b, extra_b]))
    V = Pr.vertices()
    assert _same_point_set(V, V_ref, 1e-8)
    assert _signed_area(V) > 0
    # counter-clockwise and convex: every turn is a left turn
    e1 = np.roll(V, -1, axis=0) - V
    e2 = np.roll(V, -2, axis=0) - np.roll(V, -1, axis=0)
    assert np.all(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0)


def test_vertices_degenerate_segment_and_point() -> None:
    seg = HPolytope(np.array([[0.0, 1.0], [0.0, -1.0], [1.0, 0.0], [-1.0, 0.0]]),
                    np.array([0.0, 0.0, 2.0, 1.0]))
    V = seg.vertices()
    assert _same_point_set(V, np.array([[-1.0, 0.0], [2.0, 0.0]]), 1e-9)
    point = HPolytope.from_box([0.3, -0.2], [0.3, -0.2])
    np.testing.assert_allclose(point.vertices(), [[0.3, -0.2]], atol=1e-9)
    with pytest.raises(ValueError):
        HPolytope(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([1.0, 1.0])).vertices()
    with pytest.raises(ValueError):
        HPolytope.from_box([0, 0, 0], [1, 1, 1]).vertices()


def test_convex_hull_2d_against_qhull() -> None:
    pts = np.random.default_rng(7).standard_normal((200, 2))
    ref = pts[ConvexHull(pts).vertices]
    assert _same_point_set(convex_hull_2d(pts), ref, 1e-12)


def test_pontryagin_self_difference_is_origin() -> None:
    """P (-) P = {0}: degenerate but nonempty (MPT3 returns the empty set)."""
    rng = np.random.default_rng(11)
    for d in (2, 3):
        P, V = _random_hull(rng, d, 12)
        for D in (pontryagin_difference(P, P.support), pontryagin_difference_vertex(P, V)):
            assert not D.is_empty(tol=1e-9)
            c, r = D.chebyshev_center()
            assert abs(r) < 1e-9
            np.testing.assert_allclose(c, 0.0, atol=1e-7)
            assert D.contains(np.zeros(d), tol=1e-9)
            offsets = 1e-4 * _unit_directions(rng, d, 20)
            assert not np.any(D.contains(offsets, tol=1e-9))
        if d == 2:
            np.testing.assert_allclose(pontryagin_difference(P, P.support).vertices(), [[0.0, 0.0]], atol=1e-7)
    box = HPolytope.from_box([-1.0, -2.0], [3.0, 0.5])
    D = pontryagin_difference(box, box.support)
    assert not D.is_empty(tol=1e-12)
    # A slightly larger S must give the empty set, by more than the tolerance.
    D_shrunk = pontryagin_difference(box, lambda a: box.support(a) + 1e-6 * np.linalg.norm(a, axis=1))
    assert D_shrunk.is_empty(tol=1e-9)


@pytest.mark.parametrize("d,seed", [(2, 0), (2, 1), (2, 2), (3, 3), (3, 4)])
def test_pontryagin_support_equals_vertex_method(d: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    P, _ = _random_hull(rng, d, 30, scale=2.0)
    S, S_pts = _random_hull(rng, d, 15, scale=0.2, center=0.05 * rng.standard_normal(d))
    D_support = pontryagin_difference(P, S.support)  # h_S by LP on Qhull's H-form of S
    D_vertex = pontryagin_difference_vertex(P, S_pts)  # translates by Qhull's vertices
    assert not D_support.is_empty() and not D_vertex.is_empty()
    dirs = _unit_directions(rng, d, 60)
    np.testing.assert_allclose(D_support.support(dirs), D_vertex.support(dirs), atol=1e-7)
    if d == 2:
        assert _same_point_set(D_support.vertices(), D_vertex.vertices(), 1e-7)
    # Defining property of P (-) S on its vertices: x + S subset P.
    if d == 2:
        for x in D_vertex.vertices():
            assert np.all(P.contains(x + S_pts, tol=1e-7))


def test_minkowski_sum_support_of_boxes() -> None:
    a, b = Box([-1.0, 0.0], [1.0, 2.0]), Box([0.0, -3.0], [0.5, 1.0])
    h = minkowski_sum_support(a.support, b.support)
    D = np.random.default_rng(5).standard_normal((25, 2))
    total = Box(a.lo + b.lo, a.hi + b.hi)  # the sum of two boxes is the box of summed bounds
    np.testing.assert_allclose(h(D), total.support(D), atol=1e-13)
    assert isinstance(h(D[0]), float)


def test_hpolytope_is_immutable() -> None:
    P = HPolytope.from_box([0.0], [1.0])
    with pytest.raises(ValueError):
        P.b[0] = 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        P.A = np.eye(1)  # type: ignore[misc]
