"""Experience buffer for the hidden-layer training (appendix ``s:inner layer training``).

The buffer holds up to ``p_max`` pairs ``(x_t, u^a_t)``; each training
samples ``p0`` of them. Once it is full, a new pair either replaces the
oldest (``fifo``) or is kept only if it raises the smallest singular value
of the data matrix (``svd``), following the singular-value-maximising
selection the paper cites: with ``T`` the matrix whose columns are the
stored data vectors, the paper compares the singular values of ``T T^T``
with the new pair put in place of each stored one and keeps the best
replacement if it improves on the current matrix.

The paper's data vectors are the labels ``u^a``; with one input ``T T^T`` is
then a scalar and the rule only prefers large labels. By default the data
vector is the pair ``[x; u^a]`` (``svd_on: pair``), which keeps the buffer
spread over the states as well as the labels; ``svd_on: label`` is the
literal reading.

The rule is evaluated without decomposing every replacement: a Rayleigh
bound along the weakest direction of the current matrix discards the slots
whose replacement cannot improve on it (see :meth:`ExperienceBuffer._offer_svd`),
which leaves the decisions those of decomposing all of them.
"""

from __future__ import annotations

import numpy as np


class ExperienceBuffer:
    """Stores ``(x, u^a)`` pairs.

    Parameters
    ----------
    d, m : state and input dimensions.
    p_max : capacity.
    p0 : samples drawn per training.
    selection : ``"svd"`` or ``"fifo"``.
    svd_on : ``"pair"`` (``[x; u^a]``) or ``"label"`` (``u^a``).
    """

    def __init__(self, d: int, m: int, p_max: int, p0: int, selection: str = "svd", svd_on: str = "pair") -> None:
        if p0 > p_max:
            raise ValueError(f"p0 = {p0} exceeds p_max = {p_max}")
        if selection not in ("svd", "fifo"):
            raise ValueError(f"unknown selection {selection!r}")
        if svd_on not in ("pair", "label"):
            raise ValueError(f"unknown svd_on {svd_on!r}")
        self.d, self.m, self.p_max, self.p0 = d, m, p_max, p0
        self.selection, self.svd_on = selection, svd_on
        self.X = np.zeros((p_max, d))
        self.U = np.zeros((p_max, m))
        self.count = 0
        self._next = 0  # FIFO write position once full
        k = d + m if svd_on == "pair" else m
        self._G = np.zeros((k, k))
        self._T = np.zeros((p_max, k))  # the data vectors as rows (T^T), kept with X and U
        self.replacements = 0
        # (lambda_min(G), its eigenvector v, slack, (v.t_i)^2 per slot) until the
        # buffer changes; after a replacement only lambda_min(G) is known.
        self._svd: tuple | None = None
        self.rejections = 0
        # Pairs pushed by the control loop and not yet offered to the selection.
        self._pending_X = np.zeros((p_max, d))
        self._pending_U = np.zeros((p_max, m))
        self._n_pending = 0

    def _vector(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.concatenate([x, u]) if self.svd_on == "pair" else np.asarray(u, float)

    def push(self, x: np.ndarray, u: np.ndarray) -> None:
        """Queue a pair for :meth:`add` (O(1), the control loop's path).

        The buffer is read only when a training samples it, so offering the
        queued pairs in order just before (:meth:`flush`) selects exactly
        what offering each at once would; the selection's cost moves from
        every step to the retraining instants.
        """
        k = self._n_pending
        self._pending_X[k] = x
        self._pending_U[k] = u
        self._n_pending = k + 1
        if self._n_pending == self.p_max:
            self.flush()

    @property
    def size(self) -> int:
        """Pairs stored once the queue is flushed (every pair is kept until the buffer is full)."""
        return min(self.count + self._n_pending, self.p_max)

    def flush(self) -> None:
        """Offer every queued pair, in order."""
        n, self._n_pending = self._n_pending, 0
        for k in range(n):
            self.add(self._pending_X[k].copy(), self._pending_U[k].copy())

    def data_matrix(self) -> np.ndarray:
        """``T``: stored data vectors as columns, shape ``(k, count)``."""
        n = self.count
        if self.svd_on == "pair":
            return np.hstack([self.X[:n], self.U[:n]]).T
        return self.U[:n].T

    def smallest_singular_value(self) -> float:
        return float(np.sqrt(max(np.linalg.eigvalsh(self._G)[0], 0.0)))

    def add(self, x: np.ndarray, u: np.ndarray) -> bool:
        """Offer a pair; returns whether it was stored."""
        z = self._vector(x, u)
        if self.count < self.p_max:
            i = self.count
            self.count += 1
        elif self.selection == "fifo":
            i = self._next
            self._next = (self._next + 1) % self.p_max
            old = self._vector(self.X[i], self.U[i])
            self._G -= np.outer(old, old)
        else:
            return self._offer_svd(x, u, z)
        self.X[i], self.U[i], self._T[i] = x, u, z
        self._G += np.outer(z, z)
        self._svd = None
        return True

    def _offer_svd(self, x: np.ndarray, u: np.ndarray, z: np.ndarray) -> bool:
        """The ``svd`` rule once full: put ``z`` in the slot that maximises ``lambda_min`` if that beats the current one.

        ``G_i = G - t_i t_i^T + z z^T`` for every slot ``i``. For a unit
        vector ``v`` (the eigenvector of ``lambda_min(G)``), ``lambda_min(G_i)
        <= v^T G_i v = v^T G v - (v.t_i)^2 + (v.z)^2``: a slot with ``(v.t_i)^2
        >= (v.z)^2 + v^T G v - lambda_min(G) + tol`` cannot beat ``G`` and is
        not decomposed (most offers of a settled loop are rejected on this
        test alone). ``tol`` (``1e-12 (tr G + |z|^2)``, far above the rounding
        of the eigenvalues) keeps every slot rounding could decide, so the decisions
        are those of decomposing every ``G_i``. ``lambda_min(G)``, ``v``, the
        slack and ``(v.t_i)^2`` change only when a pair is stored.
        """
        if self._svd is None or self._svd[1] is None:
            G = self._G
            v = np.linalg.eigh(G)[1][:, 0]
            lam_G = np.linalg.eigvalsh(G)[0] if self._svd is None else self._svd[0]
            slack = float(v @ G @ v) - lam_G + 1e-12 * float(np.trace(G))
            self._svd = (lam_G, v, slack, (self._T @ v) ** 2)
        lam_G, v, slack, tv2 = self._svd
        slots = np.flatnonzero(tv2 < float(z @ v) ** 2 + slack + 1e-12 * float(z @ z))
        if slots.size:
            T = self._T[slots]
            cand = self._G[None] - T[:, :, None] * T[:, None, :] + np.outer(z, z)[None]
            lam = np.linalg.eigvalsh(cand)[:, 0]
            j = int(np.argmax(lam))
            if lam[j] > lam_G:
                i = int(slots[j])
                self._G = cand[j]
                self.X[i], self.U[i], self._T[i] = x, u, z
                # lambda_min of the new G is known (the same decomposition of the same matrix).
                self._svd = (lam[j], None, None, None)
                self.replacements += 1
                return True
        self.rejections += 1
        return False

    def sample(self, rng: np.random.Generator, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``n`` (default ``p0``) distinct stored pairs, drawn at random."""
        self.flush()
        n = self.p0 if n is None else n
        idx = rng.choice(self.count, size=min(n, self.count), replace=False)
        return self.X[idx].copy(), self.U[idx].copy()

    def sample_split(self, rng: np.random.Generator, n: int | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``D_k`` as :meth:`sample` (the same draw from the same generator), and the stored pairs left out.

        The left-out pairs are held-out buffer samples for the training's
        early stopping and its held-out losses (``TrainingJob.X_held``).
        """
        self.flush()
        n = self.p0 if n is None else n
        idx = rng.choice(self.count, size=min(n, self.count), replace=False)
        rest = np.setdiff1d(np.arange(self.count), idx)
        return self.X[idx].copy(), self.U[idx].copy(), self.X[rest].copy(), self.U[rest].copy()


def flush_many(buffers: list[ExperienceBuffer]) -> None:
    """:meth:`ExperienceBuffer.flush` of each buffer, with the ``svd`` rule's linear algebra of the buffers'
    ``k``-th offers done together.

    Buffers of loops stepped side by side hold their queued pairs at the same
    steps. The pairs are offered in turn, each buffer its own in its order,
    as :meth:`~ExperienceBuffer.flush` does; for the offers the ``svd`` rule
    decides (the buffer full), the decompositions of the buffers whose
    ``lambda_min(G)`` and eigenvector must be computed again are one stacked
    ``eigh`` (and ``eigvalsh``), and the candidate matrices of all of them one
    ``eigvalsh``: LAPACK once per matrix, on the same matrix, so every
    decision and every stored value is the one of the buffer alone
    (``tests/controller/test_buffer_many.py``).
    """
    queues = []
    for b in buffers:
        n, b._n_pending = b._n_pending, 0
        if n:
            queues.append((b, n))
    for k in range(max((n for _, n in queues), default=0)):
        decided: dict[tuple, list] = {}
        for b, n in queues:
            if k >= n:
                continue
            x, u = b._pending_X[k].copy(), b._pending_U[k].copy()
            if b.count < b.p_max or b.selection != "svd":
                b.add(x, u)
            else:
                decided.setdefault((b._G.shape[0], b.p_max), []).append((b, x, u, b._vector(x, u)))
        for offers in decided.values():
            _offer_svd_many(offers)


def _offer_svd_many(offers: list) -> None:
    """:meth:`ExperienceBuffer._offer_svd` of each ``(buffer, x, u, z)``, the buffers' matrices of one size."""
    stale = [b for b, _, _, _ in offers if b._svd is None or b._svd[1] is None]
    if stale:
        G = np.stack([b._G for b in stale])
        V = np.linalg.eigh(G)[1][:, :, 0]  # each row the strided column eigh(G)[1][:, 0] of the buffer alone
        fresh = [r for r, b in enumerate(stale) if b._svd is None]
        lam_fresh = dict(zip(fresh, np.linalg.eigvalsh(G[fresh])[:, 0])) if fresh else {}
        vGv = np.matmul(np.matmul(V[:, None, :], G), V[:, :, None])[:, 0, 0]
        tv = np.matmul(np.stack([b._T for b in stale]), V[:, :, None])[:, :, 0]
        for r, b in enumerate(stale):
            lam_G = lam_fresh[r] if r in lam_fresh else b._svd[0]
            slack = float(vGv[r]) - lam_G + 1e-12 * float(np.trace(b._G))
            b._svd = (lam_G, V[r], slack, tv[r] ** 2)
    # The Rayleigh test of every slot of every buffer at once: (z.v)^2 + slack + 1e-12 |z|^2 per buffer, each
    # product the one _offer_svd takes (z against the strided eigenvector column, z against itself).
    R, k = len(offers), offers[0][0]._G.shape[0]
    Z = np.stack([z for _, _, _, z in offers])
    cols = np.empty((R, k, k))
    cols[:, :, 0] = np.stack([b._svd[1] for b, _, _, _ in offers])
    zv = np.matmul(Z[:, None, :], cols[:, :, :1])[:, 0, 0]
    zz = np.matmul(Z[:, None, :], Z[:, :, None])[:, 0, 0]
    slack = np.array([b._svd[2] for b, _, _, _ in offers])
    thr = zv ** 2 + slack + 1e-12 * zz
    owner, slot = np.nonzero(np.stack([b._svd[3] for b, _, _, _ in offers]) < thr[:, None])
    counts = np.bincount(owner, minlength=R)
    if owner.size:
        T = np.stack([b._T for b, _, _, _ in offers])[owner, slot]
        G = np.stack([b._G for b, _, _, _ in offers])
        cand = G[owner] - T[:, :, None] * T[:, None, :] + (Z[:, :, None] * Z[:, None, :])[owner]
        lam = np.linalg.eigvalsh(cand)[:, 0]
    start = 0
    for r, (b, x, u, z) in enumerate(offers):
        c = int(counts[r])
        if c:
            j = start + int(np.argmax(lam[start : start + c]))
            start += c
            if lam[j] > b._svd[0]:
                i = int(slot[j])
                b._G = cand[j]
                b.X[i], b.U[i], b._T[i] = x, u, z
                b._svd = (lam[j], None, None, None)
                b.replacements += 1
                continue
        b.rejections += 1
