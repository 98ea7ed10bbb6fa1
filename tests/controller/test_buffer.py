"""Experience buffer: SVD-based selection against FIFO."""

from __future__ import annotations

import numpy as np
import pytest

from controller.buffer import ExperienceBuffer


def _sigma_min(buf: ExperienceBuffer) -> float:
    """Smallest singular value of the stored data, computed from scratch."""
    return float(np.linalg.svd(buf.data_matrix(), compute_uv=False)[-1])


def _stream(rng):
    diverse = rng.standard_normal((60, 3))
    # Then a long run of nearly collinear data: what a loop settling at a point produces.
    settled = np.array([0.3, 0.0, -0.2]) + 1e-3 * rng.standard_normal((400, 3))
    return np.vstack([diverse, settled])


def test_svd_selection_raises_smallest_singular_value_against_fifo():
    rng = np.random.default_rng(0)
    data = _stream(rng)
    bufs = {sel: ExperienceBuffer(2, 1, p_max=40, p0=20, selection=sel) for sel in ("svd", "fifo")}
    for z in data:
        for b in bufs.values():
            b.add(z[:2], z[2:])
    s_svd, s_fifo = _sigma_min(bufs["svd"]), _sigma_min(bufs["fifo"])
    assert s_fifo < 0.05
    assert s_svd > 20 * s_fifo
    # The incremental Gram matrix agrees with the stored data.
    for b in bufs.values():
        assert b.smallest_singular_value() == pytest.approx(_sigma_min(b), rel=1e-6)


def test_svd_replacement_is_the_best_single_swap():
    """Brute force over every slot with a full SVD (independent of the Gram update)."""
    rng = np.random.default_rng(1)
    buf = ExperienceBuffer(2, 1, p_max=8, p0=4, selection="svd")
    for z in rng.standard_normal((8, 3)):
        buf.add(z[:2], z[2:])
    for _ in range(30):
        z = rng.standard_normal(3) * rng.uniform(0.1, 3)
        T = buf.data_matrix().copy()
        before = np.linalg.svd(T, compute_uv=False)[-1]
        best = max(
            np.linalg.svd(np.where(np.arange(8)[None, :] == i, z[:, None], T), compute_uv=False)[-1]
            for i in range(8)
        )
        stored = buf.add(z[:2], z[2:])
        after = _sigma_min(buf)
        if best > before + 1e-9:
            assert stored and after == pytest.approx(best, rel=1e-9)
        elif best < before - 1e-9:
            assert not stored and after == pytest.approx(before, rel=1e-12)


def test_fifo_keeps_the_latest_pairs():
    buf = ExperienceBuffer(1, 1, p_max=3, p0=2, selection="fifo")
    for k in range(7):
        buf.add(np.array([float(k)]), np.array([-float(k)]))
    assert sorted(buf.X[:, 0]) == [4.0, 5.0, 6.0]
    X, U = buf.sample(np.random.default_rng(0))
    assert X.shape == (2, 1) and np.all(X[:, 0] == -U[:, 0])


def test_sample_split_draws_what_sample_draws_and_holds_out_the_rest():
    rng = np.random.default_rng(3)
    buf = ExperienceBuffer(2, 1, p_max=30, p0=12)
    for z in rng.standard_normal((30, 3)):
        buf.push(z[:2], z[2:])
    X, U = buf.sample(np.random.default_rng(7))
    Xs, Us, Xh, Uh = buf.sample_split(np.random.default_rng(7))
    assert np.array_equal(X, Xs) and np.array_equal(U, Us)
    assert Xh.shape == (18, 2) and Uh.shape == (18, 1)
    together = np.vstack([np.hstack([Xs, Us]), np.hstack([Xh, Uh])])
    stored = np.hstack([buf.X, buf.U])
    assert sorted(map(tuple, together)) == sorted(map(tuple, stored))


class _ReferenceSvdBuffer:
    """The ``svd`` rule written out: every slot's replacement decomposed, every offer."""

    def __init__(self, d, m, p_max, svd_on):
        self.d, self.p_max, self.svd_on = d, p_max, svd_on
        self.X, self.U = np.zeros((p_max, d)), np.zeros((p_max, m))
        self.count = 0
        k = d + m if svd_on == "pair" else m
        self.G = np.zeros((k, k))

    def vectors(self):
        return np.hstack([self.X, self.U]) if self.svd_on == "pair" else self.U.copy()

    def add(self, x, u):
        z = np.concatenate([x, u]) if self.svd_on == "pair" else np.asarray(u, float)
        if self.count < self.p_max:
            self.X[self.count], self.U[self.count] = x, u
            self.count += 1
            self.G += np.outer(z, z)
            return True
        T = self.vectors()
        cand = self.G[None] - T[:, :, None] * T[:, None, :] + np.outer(z, z)[None]
        lam = np.linalg.eigvalsh(cand)[:, 0]
        i = int(np.argmax(lam))
        if lam[i] <= np.linalg.eigvalsh(self.G)[0]:
            return False
        self.G = cand[i]
        self.X[i], self.U[i] = x, u
        return True


def _random_stream(rng, n, k):
    """Diverse pairs, then a settling loop (nearly collinear), then a disturbance, at random scales."""
    a = rng.standard_normal((n // 3, k)) * rng.uniform(0.1, 3.0, k)
    centre = rng.standard_normal(k)
    b = centre + rng.uniform(1e-4, 1e-1) * rng.standard_normal((n // 3, k))
    c = centre + rng.standard_normal((n - 2 * (n // 3), k)) * rng.uniform(0.01, 1.0)
    return np.vstack([a, b, c])


@pytest.mark.parametrize("seed", range(12))
def test_svd_selection_makes_the_decisions_of_the_reference_rule(seed):
    rng = np.random.default_rng(seed)
    d, m = int(rng.integers(1, 4)), int(rng.integers(1, 3))
    p_max = int(rng.integers(3, 60))
    svd_on = ("pair", "label")[seed % 2]
    buf = ExperienceBuffer(d, m, p_max=p_max, p0=min(3, p_max), selection="svd", svd_on=svd_on)
    ref = _ReferenceSvdBuffer(d, m, p_max, svd_on)
    stream = _random_stream(rng, 400, d + m)
    decisions = [buf.add(z[:d], z[d:]) == ref.add(z[:d], z[d:]) for z in stream]
    assert all(decisions)
    assert np.array_equal(buf.X, ref.X) and np.array_equal(buf.U, ref.U)
    assert buf.replacements + buf.rejections == len(stream) - p_max
    # The stream replaced some slots and rejected some offers: both branches ran.
    assert buf.replacements > 0 and buf.rejections > 0


def test_queued_pairs_are_selected_as_offered_one_by_one():
    rng = np.random.default_rng(5)
    stream = _random_stream(rng, 500, 3)
    pushed = ExperienceBuffer(2, 1, p_max=40, p0=20)
    added = ExperienceBuffer(2, 1, p_max=40, p0=20)
    for k, z in enumerate(stream):
        pushed.push(z[:2], z[2:])
        added.add(z[:2], z[2:])
        if k % 37 == 0:
            pushed.flush()
    pushed.flush()
    assert np.array_equal(pushed.X, added.X) and np.array_equal(pushed.U, added.U)
    assert (pushed.replacements, pushed.rejections) == (added.replacements, added.rejections)
