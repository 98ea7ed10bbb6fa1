"""flush_many: the buffers of loops stepped side by side end as each buffer's own flush leaves it, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from controller.buffer import ExperienceBuffer, flush_many


def _state(b: ExperienceBuffer):
    svd = None if b._svd is None else tuple(None if v is None else np.asarray(v).tobytes() for v in b._svd)
    return (b.X.tobytes(), b.U.tobytes(), b._T.tobytes(), np.ascontiguousarray(b._G).tobytes(), b.count, b._next,
            b.replacements, b.rejections, b._n_pending, svd)


def _pairs(rng, steps, d, m):
    """A loop-like stream: states on a slow orbit with noise, labels a function of them with noise."""
    t = np.arange(steps)[:, None]
    X = np.hstack([np.sin(0.05 * t + k) for k in range(d)]) * rng.uniform(0.1, 1.0, d) + 0.02 * rng.standard_normal((steps, d))
    U = np.tanh(X[:, :m] @ rng.standard_normal((m, m))) + 0.05 * rng.standard_normal((steps, m))
    return X, U


@pytest.mark.parametrize("d,m,svd_on,selection", [(2, 1, "pair", "svd"), (3, 2, "pair", "svd"), (2, 1, "label", "svd"),
                                                  (2, 2, "label", "svd"), (2, 1, "pair", "fifo")])
def test_flush_many_is_each_buffers_flush(d, m, svd_on, selection):
    rng = np.random.default_rng(d * 10 + m)
    B, steps, p_max = 6, 400, 40
    streams = [_pairs(np.random.default_rng(100 + k), steps, d, m) for k in range(B)]
    alone = [ExperienceBuffer(d, m, p_max, 20, selection, svd_on) for _ in range(B)]
    together = [ExperienceBuffer(d, m, p_max, 20, selection, svd_on) for _ in range(B)]
    # Flushes at irregular steps; one buffer stops early (a diverged loop), one gets a sample in between.
    flush_at = set(rng.choice(steps, 25, replace=False).tolist())
    for t in range(steps):
        for k in range(B):
            if k == 0 and t >= 250:
                continue
            X, U = streams[k]
            alone[k].push(X[t], U[t])
            together[k].push(X[t], U[t])
        if t in flush_at:
            for b in alone:
                b.flush()
            flush_many(together)
        if t == 300:  # a sample flushes by itself, with the same draw
            a = alone[2].sample(np.random.default_rng(t))
            b = together[2].sample(np.random.default_rng(t))
            assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
    for b in alone:
        b.flush()
    flush_many(together)
    for a, b in zip(alone, together):
        assert _state(a) == _state(b)
    if selection == "svd":
        assert sum(b.replacements for b in together) > 0 and sum(b.rejections for b in together) > 0


def test_flush_many_of_nothing_and_of_buffers_of_two_sizes():
    flush_many([])
    rng = np.random.default_rng(0)
    small = [ExperienceBuffer(2, 1, 10, 5) for _ in range(2)]
    big = [ExperienceBuffer(3, 1, 10, 5) for _ in range(2)]
    ref = [ExperienceBuffer(2, 1, 10, 5) for _ in range(2)] + [ExperienceBuffer(3, 1, 10, 5) for _ in range(2)]
    for _ in range(40):
        for b, r in zip(small + big, ref):
            x, u = rng.standard_normal(b.d), rng.standard_normal(1)
            b.push(x, u)
            r.push(x, u)
    flush_many(small + big)
    for b, r in zip(small + big, ref):
        r.flush()
        assert _state(b) == _state(r)
