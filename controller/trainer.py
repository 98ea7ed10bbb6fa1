"""Training of the hidden layers (appendix ``s:inner layer training``).

At each ``T_k`` the output layer is frozen to ``-K_{T_k}`` and the hidden
layers minimise, over ``p0`` buffer pairs ``(x_i, u^a_i)``::

    L = 1/p0 sum_i | u^a_i + K_{T_k}^T phi(x_i) |^2

with SGD and momentum (the paper: lr 0.01, momentum 0.9), in scaled
coordinates, on mini-batches, with early stopping on held-out samples (see
:class:`TrainingSettings`). Each training also fits a flexible smooth
function of ``x`` to the same samples (:func:`smooth_floors`): ``loss_floor``
says how much of the loss a function of the state could remove at all, and
``loss_floor_reachable`` how much with the output layer frozen to ``K``
(``|K^T phi|`` is bounded by ``|K|`` with a tanh last layer). The floors
are a measurement for the report, not work of the controller: with
``TrainingSettings.defer_floors`` the training leaves them out (and out of
its wall time) and :meth:`TrainingEvent.fill_floors` (or :func:`fill_floors`
for a list of events) computes the same values after the timed run.

Tiny networks train in numpy (:class:`_NumpyModel`): one forward/backward
pass per mini-batch into preallocated arrays, samples as columns, biases
folded into the products by a row of ones; it equals the torch reference
path (:class:`_TorchModel`) to rounding.

Measured on the paper's config (wing-rock.yaml, 20 runs, 140 retrainings
per controller, the defaults: mini-batches of 10, at most 200 epochs,
patience 50, the paper's lr 0.01 and momentum 0.9): the median retraining
closes 3.5 % (deep) and 31 % (shallow) of the gap to ``loss_floor``; with
the output layer frozen to ``-K`` as in the paper at most 30 % (deep) and
57 % (shallow) of it can be closed (``loss_floor_reachable``). The first
retraining of a run closes about a quarter of the gap; later ones often
close almost nothing, where the reachable floor is barely below the loss
(the old full-batch default, 100 gradient steps, closed 3.8 % on 4 runs; a
larger lr, 500 epochs or a loss scaled by ``|K_1|^2`` do not raise it).
The frozen output layer, not the optimiser, caps what the hidden layers
can learn.

Two modes:

``deterministic``
    training runs at ``T_k`` in the calling process and its result is
    applied ``training_delay`` steps later: reproducible, for Monte Carlo.
``background``
    the "secondary machine": a separate process trains while the loop
    runs; the loop never waits, polls once per step, and swaps the new
    hidden layers in when they arrive. If that process dies, the
    controller keeps its last weights and the event is recorded.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing as mp
import os
import queue
import signal
import sys
import time
from dataclasses import dataclass

import numpy as np

from .network import Weights
from .processes import main_module_hidden


_TORCH_ACTIVATIONS = {
    "relu": "relu",
    "tanh": "tanh",
    "sigmoid": "sigmoid",
    "softplus": "softplus",
    "elu": "elu",
    "leaky_relu": "leaky_relu",
    "identity": None,
}


@dataclass(frozen=True)
class TrainingSettings:
    """How one training runs.

    ``lr``, ``momentum``, ``epochs``, ``batch_size``: the SGD of the appendix
    (``epochs`` is a maximum when ``patience`` stops early). ``holdout``: the
    fraction of ``D_k`` held out (when the job brings no held-out samples of
    its own) for early stopping and the held-out losses. ``patience``: epochs
    without a better held-out loss before stopping (None: run every epoch);
    the weights of the best held-out epoch are returned. ``scale``: train in
    scaled coordinates (states divided by ``job.x_scale``, or by the largest
    ``|x|`` per state of the sample; the loss divided by the labels'
    variance, or by ``|K_1|^2`` when larger), undone in the returned weights. ``backend``: ``numpy`` (the
    fast path for tiny networks), ``torch``, or ``auto`` (numpy up to
    :data:`NUMPY_MAX_NEURONS` hidden neurons). ``defer_floors``: leave the
    loss floors (:func:`smooth_floors`, a diagnostic of the report, not work
    of the controller) out of the training and its wall time; the result
    keeps what they need and :meth:`TrainingEvent.fill_floors` computes them
    later (a :class:`BackgroundTrainer` computes them in its process).
    """

    lr: float = 0.01
    momentum: float = 0.9
    epochs: int = 100
    batch_size: int = 10
    holdout: float = 0.2
    patience: int | None = 50
    scale: bool = True
    backend: str = "auto"
    defer_floors: bool = False


#: Hidden neurons up to which ``backend: auto`` trains in numpy.
NUMPY_MAX_NEURONS = 64


@dataclass(frozen=True)
class TrainingJob:
    weights: Weights
    activations: tuple[str, ...]
    K: np.ndarray
    X: np.ndarray
    U: np.ndarray
    settings: TrainingSettings
    seed: int
    #: Held-out buffer samples (None: ``settings.holdout`` of ``X, U`` is held out).
    X_held: np.ndarray | None = None
    U_held: np.ndarray | None = None
    #: Input scale, e.g. the half-widths of the state set X (None: from the sample).
    x_scale: np.ndarray | None = None


@dataclass
class TrainingResult:
    weights: Weights
    loss_before: float
    loss_after: float
    seconds: float
    loss_floor: float | None = None
    held_loss_before: float | None = None
    held_loss_after: float | None = None
    held_loss_floor: float | None = None
    loss_floor_reachable: float | None = None
    held_loss_floor_reachable: float | None = None
    epochs: int = 0
    n_train: int = 0
    n_held: int = 0
    backend: str = ""

    #: With ``settings.defer_floors``: the inputs of the floors (scaled train
    #: and held-out samples, reachable label box), else None. Not a field.
    _floor_inputs = None


# --------------------------------------------------------------------------- parameter layout

def _blocks(v: np.ndarray, shapes) -> list[np.ndarray]:
    """Views of the flat vector ``v``: one block ``P_k = [W_k  b_k]`` of shape ``(n_k, n_{k-1} + 1)`` per layer."""
    out, o = [], 0
    for n_out, n_in in shapes:
        out.append(v[o : o + n_out * (n_in + 1)].reshape(n_out, n_in + 1))
        o += n_out * (n_in + 1)
    return out


# --------------------------------------------------------------------------- numpy path

class _Activation:
    """An activation computed in place, for the numpy path.

    ``forward(a, z, mask)`` writes ``z = f(a)``; ``backward(g, a, z, tmp,
    mask)`` multiplies ``g`` by ``f'(a)`` in place. ``tmp`` (float) and
    ``mask`` (bool) are scratch arrays of the shape of ``a``.
    """

    def __init__(self, name: str) -> None:
        from .network import LEAKY_SLOPE

        self.slope = LEAKY_SLOPE
        try:
            self.forward = getattr(self, f"_f_{name}")
            self.backward = getattr(self, f"_b_{name}")
        except AttributeError:
            raise ValueError(f"unknown activation {name!r}") from None

    @staticmethod
    def _f_relu(a, z, mask):
        np.maximum(a, 0.0, out=z)

    @staticmethod
    def _b_relu(g, a, z, tmp, mask):
        np.sign(z, out=tmp)  # 1 where a > 0, else 0 (z = max(a, 0) >= 0)
        g *= tmp

    @staticmethod
    def _f_tanh(a, z, mask):
        np.tanh(a, out=z)

    @staticmethod
    def _b_tanh(g, a, z, tmp, mask):
        np.multiply(z, z, out=tmp)
        np.subtract(1.0, tmp, out=tmp)
        g *= tmp

    @staticmethod
    def _f_sigmoid(a, z, mask):
        np.negative(a, out=z)
        np.exp(z, out=z)
        z += 1.0
        np.reciprocal(z, out=z)

    @staticmethod
    def _b_sigmoid(g, a, z, tmp, mask):
        np.subtract(1.0, z, out=tmp)
        tmp *= z
        g *= tmp

    @staticmethod
    def _f_softplus(a, z, mask):
        np.logaddexp(0.0, a, out=z)

    @staticmethod
    def _b_softplus(g, a, z, tmp, mask):
        np.negative(a, out=tmp)
        np.exp(tmp, out=tmp)
        tmp += 1.0
        g /= tmp  # times sigmoid(a)

    @staticmethod
    def _f_elu(a, z, mask):
        np.minimum(a, 0.0, out=z)
        np.expm1(z, out=z)
        np.greater(a, 0.0, out=mask)
        np.copyto(z, a, where=mask)

    @staticmethod
    def _b_elu(g, a, z, tmp, mask):
        np.add(z, 1.0, out=tmp)
        np.greater(a, 0.0, out=mask)
        np.copyto(tmp, 1.0, where=mask)
        g *= tmp

    def _f_leaky_relu(self, a, z, mask):
        np.multiply(a, self.slope, out=z)
        np.greater(a, 0.0, out=mask)
        np.copyto(z, a, where=mask)

    def _b_leaky_relu(self, g, a, z, tmp, mask):
        tmp.fill(self.slope)
        np.greater(a, 0.0, out=mask)
        np.copyto(tmp, 1.0, where=mask)
        g *= tmp

    @staticmethod
    def _f_identity(a, z, mask):
        np.copyto(z, a)

    @staticmethod
    def _b_identity(g, a, z, tmp, mask):
        pass


class _Workspace:
    """Preallocated arrays of one forward/backward pass over ``n`` samples, one column per sample.

    Layer ``k`` reads ``zin[k]`` (shape ``(n_{k-1} + 1, n)``: its input with
    a last row of ones; layer 0 reads the caller's batch) and writes
    ``a[k]`` (pre-activations) and ``z[k]``, which for a hidden layer is
    the leading rows of ``zin[k + 1]``: the next input is formed without a
    copy, and every array a product or an activation touches is contiguous.
    """

    def __init__(self, n: int, widths: list[int], K1: np.ndarray, weight: float) -> None:
        L = len(widths) - 1
        self.a = [np.empty((w, n)) for w in widths[1:]]
        self.zin = [None] + [np.ones((w + 1, n)) for w in widths[1:-1]]
        self.z = [self.zin[k + 1][:-1] for k in range(L - 1)] + [np.empty((widths[-1], n))]
        self.g = [np.empty((w, n)) for w in widths[1:]]
        self.tmp = [np.empty((w, n)) for w in widths[1:]]
        self.mask = [np.empty((w, n), dtype=bool) for w in widths[1:]]
        self.r = np.empty((K1.shape[1], n))
        # dL/dz_L = (2 weight / n) K_1 r: the factor folded into K_1 once.
        self.K1s = K1 * (2.0 * weight / max(n, 1))


class _NumpyModel:
    """The loss of the appendix and its gradient, in numpy, in place (tiny networks).

    ``params`` and ``grads`` are the blocks ``P_k = [W_k  b_k]`` (views of
    the flat parameter and gradient vectors, see :func:`_blocks`). The batch
    ``xa`` (shape ``(n, d + 1)``) carries a last column of ones and each
    layer's input a last row of ones, so one product gives
    ``a_k = P_k [z_{k-1}; 1]`` and one the gradient of both ``W_k`` and
    ``b_k``; ``uk`` (shape ``(n, m)``) is ``U + K_0``. One
    :class:`_Workspace` per number of samples is allocated on first use: a
    training step allocates nothing.
    """

    def __init__(self, activations, K, params, grads, weight) -> None:
        self.acts = [_Activation(a) for a in activations]
        self.K1T = np.ascontiguousarray(K[1:].T)
        self.K1 = np.ascontiguousarray(K[1:])
        self.P = params
        self.WT = [P[:, :-1].T for P in params]
        self.G = grads
        self.weight = weight
        self.widths = [params[0].shape[1] - 1] + [P.shape[0] for P in params]
        self._work: dict[int, _Workspace] = {}

    def _forward(self, xa, uk) -> _Workspace:
        n = xa.shape[0]
        w = self._work.get(n)
        if w is None:
            w = self._work[n] = _Workspace(n, self.widths, self.K1, self.weight)
        np.dot(self.P[0], xa.T, out=w.a[0])
        self.acts[0].forward(w.a[0], w.z[0], w.mask[0])
        for k in range(1, len(self.acts)):
            np.dot(self.P[k], w.zin[k], out=w.a[k])
            self.acts[k].forward(w.a[k], w.z[k], w.mask[k])
        np.dot(self.K1T, w.z[-1], out=w.r)
        w.r += uk.T
        return w

    def loss(self, xa, uk) -> float:
        r = self._forward(xa, uk).r
        return float(np.vdot(r, r)) / r.shape[1] if r.shape[1] else math.nan  # the mean of nothing, as torch

    def grads(self, xa, uk) -> None:
        """Gradients of ``weight`` times the loss on ``(xa, uk)``, written into the blocks ``grads``."""
        w = self._forward(xa, uk)
        g = w.g[-1]
        np.dot(w.K1s, w.r, out=g)
        for k in range(len(self.acts) - 1, 0, -1):
            self.acts[k].backward(g, w.a[k], w.z[k], w.tmp[k], w.mask[k])
            np.dot(g, w.zin[k].T, out=self.G[k])
            np.dot(self.WT[k], g, out=w.g[k - 1])
            g = w.g[k - 1]
        self.acts[0].backward(g, w.a[0], w.z[0], w.tmp[0], w.mask[0])
        np.dot(g, xa, out=self.G[0])


# --------------------------------------------------------------------------- stacked numpy path

def _stacked_blocks(v: np.ndarray, shapes) -> list[np.ndarray]:
    """:func:`_blocks` of each row of ``v`` (shape ``(B, P)``): views of shape ``(B, n_k, n_{k-1} + 1)``."""
    out, o = [], 0
    for n_out, n_in in shapes:
        out.append(v[:, o : o + n_out * (n_in + 1)].reshape(v.shape[0], n_out, n_in + 1))
        o += n_out * (n_in + 1)
    return out


class _StackedWorkspace:
    """:class:`_Workspace` for ``B`` networks: every array with a leading axis of length ``B``.

    Each network's slice has the layout of :class:`_Workspace`'s array (a
    hidden layer's ``z`` the leading rows of the next ``zin``), and the
    transposed views the products read are made once here.
    """

    def __init__(self, B: int, n: int, widths: list[int], K1: np.ndarray, weights: list[float]) -> None:
        L = len(widths) - 1
        self.a = [np.empty((B, w, n)) for w in widths[1:]]
        self.zin = [None] + [np.ones((B, w + 1, n)) for w in widths[1:-1]]
        self.zinT = [None] + [z.swapaxes(1, 2) for z in self.zin[1:]]
        self.z = [self.zin[k + 1][:, :-1] for k in range(L - 1)] + [np.empty((B, widths[-1], n))]
        self.g = [np.empty((B, w, n)) for w in widths[1:]]
        self.tmp = [np.empty((B, w, n)) for w in widths[1:]]
        self.mask = [np.empty((B, w, n), dtype=bool) for w in widths[1:]]
        self.r = np.empty((B, K1.shape[2], n))
        # (2 weight / n) K_1 of each network, its factor computed as _Workspace computes it.
        self.K1s = K1 * np.array([2.0 * weight / max(n, 1) for weight in weights])[:, None, None]


class _StackedModel:
    """:class:`_NumpyModel` for ``B`` networks of one shape at once, each network's arithmetic unchanged.

    Every array gains a leading axis of length ``B``; a product is one
    ``np.matmul`` over the stack, which calls BLAS once per network with the
    operands, layouts and transpositions of :class:`_NumpyModel`'s
    ``np.dot``, and the activations and the momentum updates are elementwise:
    network ``b`` of the stack computes the same bits as alone
    (``tests/controller/test_trainer_stacked.py`` checks it over every
    activation, batch size and split). The saving is numpy's fixed cost per
    call, paid once for ``B`` networks.

    A batch is ``(xa, xaT, uk, ukT)``: the samples ``(B, n, d + 1)``, their
    transposed view, ``u + K_0`` ``(B, n, m)`` and its transposed view.
    """

    def __init__(self, activations, K: np.ndarray, params, grads, weights) -> None:
        self.acts = [_Activation(a) for a in activations]
        self.forwards = [a.forward for a in self.acts]
        self.backwards = [a.backward for a in self.acts]
        self.K1T = np.ascontiguousarray(K[:, 1:].swapaxes(1, 2))
        self.K1 = np.ascontiguousarray(K[:, 1:])
        self.P = params
        self.WT = [P[:, :, :-1].swapaxes(1, 2) for P in params]
        # With one sample, np.dot's matrix-vector product copies a strided W_k^T to C order first, and
        # matmul on the view would call another BLAS kernel (other bits): such layers use a copy.
        self._copy_WT = [min(WT.shape[1:]) > 1 for WT in self.WT]
        self.G = grads
        self.weights = list(weights)
        self.B = K.shape[0]
        self.widths = [params[0].shape[2] - 1] + [P.shape[1] for P in params]
        self._work: dict[int, _StackedWorkspace] = {}

    def _forward(self, batch) -> _StackedWorkspace:
        xa, xaT, uk, ukT = batch
        n = xa.shape[1]
        w = self._work.get(n)
        if w is None:
            w = self._work[n] = _StackedWorkspace(self.B, n, self.widths, self.K1, self.weights)
        matmul, P, a, z, mask, fwd = np.matmul, self.P, w.a, w.z, w.mask, self.forwards
        matmul(P[0], xaT, out=a[0])
        fwd[0](a[0], z[0], mask[0])
        for k in range(1, len(fwd)):
            matmul(P[k], w.zin[k], out=a[k])
            fwd[k](a[k], z[k], mask[k])
        matmul(self.K1T, z[-1], out=w.r)
        w.r += ukT
        return w

    def loss(self, batch) -> np.ndarray:
        """The loss of each network, shape ``(B,)`` (``np.vdot`` of each residual: one BLAS dot per network)."""
        r = self._forward(batch).r
        n = r.shape[2]
        if not n:
            return np.full(self.B, math.nan)
        flat = r.reshape(self.B, 1, -1)
        return np.matmul(flat, flat.reshape(self.B, -1, 1))[:, 0, 0] / n

    def grads(self, batch) -> None:
        w = self._forward(batch)
        matmul, bwd, G = np.matmul, self.backwards, self.G
        g = w.g[-1]
        matmul(w.K1s, w.r, out=g)
        one = batch[0].shape[1] == 1
        for k in range(len(bwd) - 1, 0, -1):
            bwd[k](g, w.a[k], w.z[k], w.tmp[k], w.mask[k])
            matmul(g, w.zinT[k], out=G[k])
            WT = self.WT[k]
            matmul(np.ascontiguousarray(WT) if one and self._copy_WT[k] else WT, g, out=w.g[k - 1])
            g = w.g[k - 1]
        bwd[0](g, w.a[0], w.z[0], w.tmp[0], w.mask[0])
        matmul(g, batch[0], out=G[0])


def _stacked_batch(xa: np.ndarray, uk: np.ndarray) -> tuple:
    """``(xa, xaT, uk, ukT)`` for :class:`_StackedModel`."""
    return xa, xa.swapaxes(1, 2), uk, uk.swapaxes(1, 2)


# --------------------------------------------------------------------------- torch path

class _TorchModel:
    """The reference path: the same interface as :class:`_NumpyModel`, the loss written out, autograd."""

    def __init__(self, activations, K, params, grads, weight) -> None:
        import torch
        import torch.nn.functional as F

        from .network import LEAKY_SLOPE

        torch.set_num_threads(1)
        self.torch = torch
        acts = []
        for name in activations:
            fn_name = _TORCH_ACTIVATIONS[name]
            if fn_name is None:
                acts.append(lambda z: z)
            elif fn_name == "leaky_relu":
                acts.append(lambda z: F.leaky_relu(z, LEAKY_SLOPE))
            else:
                acts.append(getattr(torch, fn_name) if hasattr(torch, fn_name) else getattr(F, fn_name))
        self.acts = acts
        self.K1 = torch.from_numpy(np.ascontiguousarray(K[1:], dtype=float))
        # Separate W_k and b_k (views of the blocks): x W^T + b, as a torch model computes it.
        self.params = [v for P in params for v in (P[:, :-1], P[:, -1])]
        self.grad_views = [v for G in grads for v in (G[:, :-1], G[:, -1])]
        self.weight = weight

    def _loss(self, ps, xa, uk):
        t = self.torch
        z = t.from_numpy(xa[:, :-1])
        for k, act in enumerate(self.acts):
            z = act(z @ ps[2 * k].T + ps[2 * k + 1])
        return ((t.from_numpy(uk) + z @ self.K1) ** 2).sum(dim=1).mean()

    def loss(self, xa, uk):
        t = self.torch
        with t.no_grad():
            return float(self._loss([t.from_numpy(p) for p in self.params], xa, uk))

    def grads(self, xa, uk):
        t = self.torch
        ps = [t.from_numpy(p).requires_grad_(True) for p in self.params]
        gs = t.autograd.grad(self._loss(ps, xa, uk) * self.weight, ps)
        for o, g in zip(self.grad_views, gs):
            o[...] = g.numpy()


# --------------------------------------------------------------------------- floor

def smooth_floor(X: np.ndarray, U: np.ndarray, X_held: np.ndarray | None = None, U_held: np.ndarray | None = None,
                 clip: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[float | None, float | None, dict | None]:
    """One floor (see :func:`smooth_floors`)."""
    return smooth_floors(X, U, X_held, U_held, (clip,))[0]


def smooth_floors(X: np.ndarray, U: np.ndarray, X_held: np.ndarray | None, U_held: np.ndarray | None,
                  clips: tuple) -> list[tuple[float | None, float | None, dict | None]]:
    """The loss a flexible smooth fit of ``u(x)`` reaches: Gaussian kernel ridge regression.

    The kernel width and the ridge are chosen by leave-one-out
    cross-validation on ``(X, U)`` (closed form: the LOO residual is
    ``r_i / (1 - H_ii)``). Returns the leave-one-out loss at the chosen pair
    (the floor on the sample: an estimate of the best expected loss of a
    smooth function of ``x``, not an in-sample fit, which could reach 0),
    the loss of the fit on ``(X, U)`` at the held-out samples, and the
    chosen ``{"width", "ridge"}``. Inputs should be scaled alike (the caller
    passes scaled states). ``clip``: bounds ``(lo, hi)`` per label entry the
    predictions are clipped to (the range a frozen output layer can produce);
    one result per entry of ``clips`` (None: no clipping), each with its own
    choice of width and ridge, from one eigendecomposition per width.
    """
    n = X.shape[0]
    if n < 3:
        return [(None, None, None) for _ in clips]
    D = ((X[:, None, :] - X[None, :, :]) ** 2).sum(axis=2)
    med = float(np.median(D[np.triu_indices(n, 1)]))
    med = med if med > 0 else 1.0
    mu = U.mean(axis=0)
    Y = U - mu
    widths = np.sqrt(med) * np.array(FLOOR_WIDTHS)
    ridges = np.array(FLOOR_RIDGES)
    # Every (width, ridge) pair at once, in blocks of widths (one eigendecomposition per width): each value
    # is computed by the operations, in the order, of a loop over the pairs, so the floors are those of
    # that loop, bit for bit (tests/controller/test_trainer_stacked.py).
    errs = [[] for _ in clips]
    eig = []
    per_block = max(1, FLOOR_BLOCK_VALUES // (n * n))
    for w0 in range(0, widths.size, per_block):
        ws = widths[w0 : w0 + per_block]
        G = np.exp(-D[None] / (2.0 * ws * ws)[:, None, None])
        lam_G, V = np.linalg.eigh(G)
        lam_G = np.maximum(lam_G, 0.0)
        VY = np.swapaxes(V, 1, 2) @ Y
        f = lam_G[:, None, :] / (lam_G[:, None, :] + ridges[None, :, None])
        fit = V[:, None] @ (f[..., None] * VY[:, None])
        h = ((V * V)[:, None] @ f[..., None])[..., 0]
        loo = Y - (Y - fit) / np.maximum(1.0 - h, 1e-12)[..., None] + mu
        for c, clip in enumerate(clips):
            pred = loo if clip is None else np.clip(loo, clip[0], clip[1])
            errs[c].append(((pred - U) ** 2).sum(axis=-1).mean(axis=-1))
        eig += [(lam_G[k], V[k], VY[k]) for k in range(ws.size)]
    out = []
    for c, clip in enumerate(clips):
        # The first pair of the least error (a pair is taken when its error is below the best so far).
        e = np.concatenate(errs[c]).ravel()
        valid = e < np.inf
        if not valid.any():  # no pair gives a finite error: no floor (as for fewer than 3 samples)
            out.append((None, None, None))
            continue
        k = int(np.argmin(np.where(valid, e, np.inf)))
        iw, ir = divmod(k, ridges.size)
        w, ridge = widths[iw], FLOOR_RIDGES[ir]
        lam_G, V, VY = eig[iw]
        alpha = V @ (VY / (lam_G + ridge)[:, None])
        held = None
        if X_held is not None and X_held.shape[0]:
            Dh = ((X_held[:, None, :] - X[None, :, :]) ** 2).sum(axis=2)
            ph = np.exp(-Dh / (2.0 * w * w)) @ alpha + mu
            if clip is not None:
                ph = np.clip(ph, clip[0], clip[1])
            held = float(((ph - U_held) ** 2).sum(axis=1).mean())
        out.append((float(e[k]), held, {"width": float(w), "ridge": float(ridge)}))
    return out


#: The kernel widths (times the median pairwise distance) and ridges :func:`smooth_floors` chooses from.
FLOOR_WIDTHS = (0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5, 2.5, 5.0)
FLOOR_RIDGES = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
#: Entries of the kernel matrices decomposed at once (a bound on the floors' memory: 8 bytes each, a few copies).
FLOOR_BLOCK_VALUES = 1 << 18


def _reachable_labels(K: np.ndarray, last_activation: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Box of labels ``u = -K^T phi`` a frozen ``K`` can produce with a bounded last layer (None: unbounded).

    Per label entry (a box around the zonotope for several inputs, so the
    floor it gives is still a lower bound).
    """
    ranges = {"tanh": (-1.0, 1.0), "sigmoid": (0.0, 1.0)}
    if last_activation not in ranges:
        return None
    a, b = ranges[last_activation]
    K0, K1 = K[0], K[1:]
    lo_pred = K0 + np.minimum(a * K1, b * K1).sum(axis=0)
    hi_pred = K0 + np.maximum(a * K1, b * K1).sum(axis=0)
    return -hi_pred, -lo_pred


# --------------------------------------------------------------------------- training

@dataclass
class _Prepared:
    """One job made ready for its SGD loop (:func:`_prepare`): the split, the scaled samples, the flat parameters.

    ``train`` and ``held`` are ``(rows [x_s, 1], u + K_0)``; ``flat`` holds the blocks ``[W_k  b_k]``
    (``W_1`` times the input scale ``c``); ``rng`` has drawn the split only, the epochs' orders come next.
    """

    job: TrainingJob
    start: float
    rng: np.random.Generator
    X: np.ndarray
    U: np.ndarray
    Xh: np.ndarray | None
    Uh: np.ndarray | None
    Xs: np.ndarray
    Xhs: np.ndarray | None
    c: np.ndarray
    weight: float
    backend: str
    shapes: list
    flat: np.ndarray
    K: np.ndarray
    train: tuple
    held: tuple | None
    bs: int

    @property
    def has_held(self) -> bool:
        return self.held is not None

    @property
    def n(self) -> int:
        return self.Xs.shape[0]

    @property
    def full_batch(self) -> bool:
        """One mini-batch holds every sample: the epochs need no order (:func:`_sgd_epochs`)."""
        return len(range(0, self.n, self.bs)) == 1


def _prepare(job: TrainingJob) -> _Prepared:
    """Everything of :func:`train_hidden_layers` before its SGD loop (shared by the one-job and the stacked path)."""
    start = time.perf_counter()
    s = job.settings
    rng = np.random.default_rng(job.seed)
    X = np.asarray(job.X, dtype=float)
    U = np.asarray(job.U, dtype=float)
    if job.X_held is not None:
        Xh, Uh = np.asarray(job.X_held, dtype=float), np.asarray(job.U_held, dtype=float)
    elif s.holdout > 0 and X.shape[0] >= 10:
        n_h = max(1, int(round(s.holdout * X.shape[0])))
        perm = rng.permutation(X.shape[0])
        Xh, Uh = X[perm[:n_h]], U[perm[:n_h]]
        X, U = X[perm[n_h:]], U[perm[n_h:]]
    else:
        Xh = Uh = None
    has_held = Xh is not None and Xh.shape[0] > 0

    # Scaled coordinates: x_s = x / c (W_1 absorbs c), loss / var(u).
    d = X.shape[1]
    if s.scale:
        c = np.asarray(job.x_scale, dtype=float) if job.x_scale is not None else np.abs(X).max(axis=0)
        c = np.where(np.isfinite(c) & (c > 0), c, 1.0)
        # The labels' variance, or the output layer's gain |K_1|^2 when that is
        # larger (the loss's curvature in z_L is 2 K_1 K_1^T: divided by
        # max(var, |K_1|^2) it stays O(1) and SGD at lr 0.01 stable).
        var = float(((U - U.mean(axis=0)) ** 2).sum(axis=1).mean())
        var = max(var, float(np.sum(np.asarray(job.K, dtype=float)[1:] ** 2)))
        weight = 1.0 / var if np.isfinite(var) and var > 1e-300 else 1.0
    else:
        c, weight = np.ones(d), 1.0
    Xs = X / c
    Xhs = Xh / c if has_held else None

    neurons = sum(W.shape[0] for W, _ in job.weights)
    backend = s.backend if s.backend != "auto" else ("numpy" if neurons <= NUMPY_MAX_NEURONS else "torch")

    # All parameters (and their gradients) are views of one flat vector, layer
    # k as the block [W_k  b_k]: the momentum update is a few vector
    # operations, whatever the depth.
    shapes = [np.shape(W) for W, _ in job.weights]
    flat = np.concatenate([
        np.hstack([np.asarray(W, dtype=float) * (c[None, :] if k == 0 else 1.0), np.asarray(b, dtype=float)[:, None]]).ravel()
        for k, (W, b) in enumerate(job.weights)
    ])
    K = np.asarray(job.K, dtype=float)

    # The samples as rows [x_s, 1] and u + K_0: each epoch permutes them into
    # two buffers, whose fixed slices are the mini-batches.
    n = Xs.shape[0]
    train = np.hstack([Xs, np.ones((n, 1))]), U + K[0]
    held = (np.hstack([Xhs, np.ones((Xhs.shape[0], 1))]), Uh + K[0]) if has_held else None
    bs = max(1, min(s.batch_size, n))
    return _Prepared(job, start, rng, X, U, Xh, Uh, Xs, Xhs, c, weight, backend, shapes, flat, K, train, held, bs)


#: Epochs whose sample orders are drawn at once (:func:`_epoch_orders`).
ORDER_BLOCK = 64


def _epoch_orders(rng: np.random.Generator, n: int, epochs: int):
    """``rng.permutation(n)`` for each of ``epochs`` epochs, in turn, drawn :data:`ORDER_BLOCK` epochs at a time.

    ``rng.permuted`` shuffles the rows of a block one after the other with
    the draws of ``permutation`` (the same orders from the same generator,
    tested), for one call per block instead of one per epoch. The orders of
    a block past an early stop are drawn and never used: the generator is
    the training's own and draws nothing after its epochs.
    """
    left = epochs
    while left > 0:
        block = rng.permuted(np.tile(np.arange(n), (min(left, ORDER_BLOCK), 1)), axis=1)
        left -= block.shape[0]
        yield from block


def _sgd_epochs(p: _Prepared, model, flat: np.ndarray, gflat: np.ndarray, loss_before: float,
                held_before: float | None) -> tuple[int, bool]:
    """The SGD loop of one job: epochs of mini-batches, momentum, early stopping; ``flat`` ends as the result.

    Returns ``(epochs, diverged)``.
    """
    s = p.job.settings
    rng, n, bs, train = p.rng, p.n, p.bs, p.train
    shuffled = np.empty_like(train[0]), np.empty_like(train[1])
    batches = [(shuffled[0][st : st + bs], shuffled[1][st : st + bs]) for st in range(0, n, bs)]
    val_data = p.held if p.has_held else train
    lr, mom = s.lr, s.momentum
    buf = np.zeros_like(flat)
    step = np.empty_like(flat)
    best_flat, best_val, since = flat.copy(), (held_before if p.has_held else loss_before), 0
    epochs = 0
    diverged = False
    if len(batches) == 1:
        # Full batch: the order of the samples would change only the rounding.
        batches, shuffled = [train], None
    grads = model.grads
    orders = _epoch_orders(rng, n, s.epochs) if shuffled is not None else None
    for epoch in range(1, s.epochs + 1):
        if shuffled is not None:
            order = next(orders)
            np.take(train[0], order, axis=0, out=shuffled[0], mode="clip")
            np.take(train[1], order, axis=0, out=shuffled[1], mode="clip")
        for xa, uk in batches:
            grads(xa, uk)
            # SGD with momentum (torch.optim.SGD, dampening 0, no Nesterov).
            buf *= mom
            buf += gflat
            np.multiply(buf, lr, out=step)
            flat -= step
        epochs = epoch
        if s.patience is None:
            continue
        val = model.loss(*val_data)
        if not math.isfinite(val):
            diverged = True
            break
        if val < best_val:
            best_val, since = val, 0
            best_flat[:] = flat
        else:
            since += 1
            if since >= s.patience:
                break
    if s.patience is not None:
        flat[:] = best_flat
    return epochs, diverged


def _finish(p: _Prepared, flat: np.ndarray, loss_before: float, held_before: float | None, loss_after: float,
            held_after: float | None, epochs: int, diverged: bool, seconds: float) -> TrainingResult:
    """The result of one job from its trained flat parameters (shared by the one-job and the stacked path)."""
    job, s = p.job, p.job.settings
    params = _blocks(flat, p.shapes)
    c = p.c
    new = tuple(
        (P[:, :-1] / c[None, :] if k == 0 else P[:, :-1].copy(), P[:, -1].copy()) for k, P in enumerate(params)
    )
    if diverged or not all(np.all(np.isfinite(W)) and np.all(np.isfinite(b)) for W, b in new):
        # A diverged training must not reach the controller.
        new = job.weights
    floor_inputs = (p.Xs, p.U, p.Xhs, p.Uh, _reachable_labels(p.K, job.activations[-1]))
    floors = {} if s.defer_floors else _floors(floor_inputs)
    n_held = p.Xh.shape[0] if p.has_held else 0
    result = TrainingResult(new, loss_before, loss_after, seconds, held_loss_before=held_before,
                            held_loss_after=held_after, epochs=epochs, n_train=p.n, n_held=n_held,
                            backend=p.backend, **floors)
    if s.defer_floors:
        # Copies of the labels (the scaled states are new arrays): the floors must not follow a caller's later edits.
        result._floor_inputs = (p.Xs, p.U.copy(), p.Xhs, None if p.Uh is None else p.Uh.copy(), floor_inputs[4])
    return result


def train_hidden_layers(job: TrainingJob) -> TrainingResult:
    """Run one training of the hidden layers; returns the new weights.

    The split, the mini-batches and the early stopping are drawn from a
    numpy generator seeded with ``job.seed``, in float64, on one thread: the
    result is a function of the job alone, and the numpy and torch paths
    differ by rounding only. :func:`train_many` gives the same results, bit
    for bit, for many jobs at once.
    """
    return _train_one(_prepare(job))


def _train_one(p: _Prepared) -> TrainingResult:
    """:func:`train_hidden_layers` of a prepared job."""
    job = p.job
    flat = p.flat
    gflat = np.zeros_like(flat)
    model_type = _NumpyModel if p.backend == "numpy" else _TorchModel
    model = model_type(job.activations, p.K, _blocks(flat, p.shapes), _blocks(gflat, p.shapes), p.weight)
    loss_before = model.loss(*p.train)
    held_before = model.loss(*p.held) if p.has_held else None
    epochs, diverged = _sgd_epochs(p, model, flat, gflat, loss_before, held_before)
    loss_after = model.loss(*p.train)
    held_after = model.loss(*p.held) if p.has_held else None
    return _finish(p, flat, loss_before, held_before, loss_after, held_after, epochs, diverged,
                   time.perf_counter() - p.start)


def _group_key(p: _Prepared) -> tuple | None:
    """Jobs with one key train together in :func:`_train_stacked` (None: alone, by :func:`train_hidden_layers`)."""
    s = p.job.settings
    if p.backend != "numpy" or p.n == 0:
        return None
    return (tuple(p.job.activations), tuple(p.shapes), p.K.shape, p.n, p.held[0].shape[0] if p.has_held else -1, p.bs,
            s.epochs, s.patience, s.lr, s.momentum)


def train_many(jobs: list[TrainingJob]) -> list[TrainingResult]:
    """:func:`train_hidden_layers` of each job, bit for bit, the jobs of one shape trained in lockstep.

    Jobs whose networks, sample counts, batch size and optimiser settings
    agree (:func:`_group_key`) run their SGD loops together
    (:class:`_StackedModel`): one numpy call per operation for the whole
    group instead of one per job, each network's arithmetic unchanged (its
    own split, epochs' orders and early stopping). The others train one by
    one. Each result's ``seconds`` is its share of the wall time of the
    call (which no training here has alone).
    """
    start = time.perf_counter()
    results: list[TrainingResult | None] = [None] * len(jobs)
    groups: dict[tuple, list[tuple[int, _Prepared]]] = {}
    for i, job in enumerate(jobs):
        p = _prepare(job)
        key = _group_key(p)
        if key is None:
            results[i] = _train_one(p)
        else:
            groups.setdefault(key, []).append((i, p))
    for members in groups.values():
        if len(members) == 1:
            i, p = members[0]
            results[i] = _train_one(p)
            continue
        for (i, _), res in zip(members, _train_stacked([p for _, p in members])):
            results[i] = res
    share = (time.perf_counter() - start) / max(len(jobs), 1)
    for res in results:
        res.seconds = share
    return results  # type: ignore[return-value]


def _train_stacked(preps: list[_Prepared]) -> list[TrainingResult]:
    """The SGD loops of jobs of one :func:`_group_key`, in lockstep: :func:`_sgd_epochs` for each, stacked.

    The networks that stop early (patience, or a non-finite held-out loss)
    leave the stack; the others go on in a smaller one (their arrays copied,
    which changes no value).
    """
    p0 = preps[0]
    acts, shapes, B, has_held = p0.job.activations, p0.shapes, len(preps), p0.has_held
    train = _stacked_batch(np.stack([p.train[0] for p in preps]), np.stack([p.train[1] for p in preps]))
    held = _stacked_batch(np.stack([p.held[0] for p in preps]), np.stack([p.held[1] for p in preps])) if has_held else None
    K = np.stack([p.K for p in preps])
    weights = [p.weight for p in preps]

    def model_of(flat, rows):
        gflat = np.zeros_like(flat)
        model = _StackedModel(acts, K[rows], _stacked_blocks(flat, shapes), _stacked_blocks(gflat, shapes),
                              [weights[i] for i in rows])
        return model, gflat

    flat = np.stack([p.flat for p in preps])
    model, gflat = model_of(flat, np.arange(B))
    loss_before = model.loss(train)
    held_before = model.loss(held) if has_held else None
    final, epochs, diverged = _stacked_epochs(preps, model_of, model, flat, gflat, train, held,
                                              held_before if has_held else loss_before)
    model, _ = model_of(final, np.arange(B))
    loss_after = model.loss(train)
    held_after = model.loss(held) if has_held else None
    return [_finish(p, final[i].copy(), float(loss_before[i]), float(held_before[i]) if has_held else None,
                    float(loss_after[i]), float(held_after[i]) if has_held else None, int(epochs[i]),
                    bool(diverged[i]), 0.0)
            for i, p in enumerate(preps)]


def _stacked_epochs(preps, model_of, model, flat, gflat, train, held, first_val):
    """The epochs of :func:`_train_stacked`: returns the final flat parameters, the epochs and the divergence
    of each network (:func:`_sgd_epochs`'s, network by network)."""
    s = preps[0].job.settings
    n, bs, B = preps[0].n, preps[0].bs, len(preps)
    lr, mom, patience = s.lr, s.momentum, s.patience
    full = preps[0].full_batch
    final = np.empty_like(flat)
    epochs = np.zeros(B, dtype=int)
    diverged = np.zeros(B, dtype=bool)
    rows = np.arange(B)  # the networks still training, as indices into preps
    x, u = train[0], train[2]
    val = held if held is not None else train
    buf = np.zeros_like(flat)
    step = np.empty_like(flat)
    best_flat = flat.copy()
    best_val = first_val.copy()
    since = np.zeros(B, dtype=int)
    d1 = x.shape[2]

    def mini_batches(x, u):
        if full:
            return None, [_stacked_batch(x, u)]
        shuffled = np.empty_like(x), np.empty_like(u)
        return shuffled, [_stacked_batch(shuffled[0][:, st : st + bs], shuffled[1][:, st : st + bs])
                          for st in range(0, n, bs)]

    shuffled, batches = mini_batches(x, u)
    orders = None  # the epochs' orders of the networks still training, a block of ORDER_BLOCK epochs
    for epoch in range(1, s.epochs + 1):
        if shuffled is not None:
            e = (epoch - 1) % ORDER_BLOCK
            if e == 0:  # each network's generator draws its next block (the orders _epoch_orders gives)
                tile = np.tile(np.arange(n), (min(s.epochs - epoch + 1, ORDER_BLOCK), 1))
                orders = np.stack([preps[i].rng.permuted(tile, axis=1) for i in rows])
            # The samples of each network in its order: one take over the stack (row i of network b is
            # row b n + order[b, i] of the stacked samples).
            at = orders[:, e] + (n * np.arange(rows.size))[:, None]
            np.take(x.reshape(-1, d1), at.ravel(), axis=0, out=shuffled[0].reshape(-1, d1))
            np.take(u.reshape(-1, u.shape[2]), at.ravel(), axis=0, out=shuffled[1].reshape(-1, u.shape[2]))
        for batch in batches:
            model.grads(batch)
            buf *= mom
            buf += gflat
            np.multiply(buf, lr, out=step)
            flat -= step
        epochs[rows] = epoch
        if patience is None:
            continue
        loss = model.loss(val)
        bad = ~np.isfinite(loss)
        better = ~bad & (loss < best_val)
        best_val[better] = loss[better]
        since[better] = 0
        best_flat[better] = flat[better]
        worse = ~bad & ~better
        since[worse] += 1
        stop = bad | (worse & (since >= patience))
        if not stop.any():
            continue
        diverged[rows[bad]] = True
        final[rows[stop]] = best_flat[stop]
        keep = ~stop
        rows = rows[keep]
        if not rows.size:
            break
        x, u = x[keep], u[keep]
        val = _stacked_batch(val[0][keep], val[2][keep])
        flat, buf, best_flat, best_val, since = flat[keep], buf[keep], best_flat[keep], best_val[keep], since[keep]
        if orders is not None:
            orders = orders[keep]
        step = np.empty_like(flat)
        model, gflat = model_of(flat, rows)
        shuffled, batches = mini_batches(x, u)
    if rows.size:
        final[rows] = best_flat if patience is not None else flat
    return final, epochs, diverged


def _floors(inputs: tuple) -> dict[str, float | None]:
    """The four floors of a training from ``(X_s, U, X_held_s, U_held, reachable box)`` (:func:`smooth_floors`)."""
    Xs, U, Xhs, Uh, reach = inputs
    (floor, held_floor, _), (r_floor, r_held, _) = smooth_floors(Xs, U, Xhs, Uh, (None, reach))
    return {"loss_floor": floor, "held_loss_floor": held_floor,
            "loss_floor_reachable": r_floor, "held_loss_floor_reachable": r_held}


@dataclass
class TrainingEvent:
    """One retraining: when it started, when (if) its weights were applied."""

    t_start: int
    t_applied: int | None = None
    loss_before: float | None = None
    loss_after: float | None = None
    seconds: float | None = None
    status: str = "running"  # running | applied | skipped_busy | trainer_died | discarded
    loss_floor: float | None = None
    held_loss_before: float | None = None
    held_loss_after: float | None = None
    held_loss_floor: float | None = None
    loss_floor_reachable: float | None = None
    held_loss_floor_reachable: float | None = None
    epochs: int | None = None
    n_train: int | None = None
    n_held: int | None = None

    #: What a finished training contributes (the fields of :class:`TrainingResult` the event keeps).
    RECORDED = ("loss_before", "loss_after", "loss_floor", "loss_floor_reachable", "held_loss_before",
                "held_loss_after", "held_loss_floor", "held_loss_floor_reachable", "epochs", "n_train", "n_held",
                "seconds")
    FIELDS = ("t_start", "t_applied", *RECORDED, "status")

    #: A deferred training's floor inputs until :meth:`fill_floors` (not a field, not in :meth:`to_dict`).
    _floor_inputs = None

    def record(self, result: TrainingResult) -> None:
        """Copy a finished training's losses, epochs and wall time into the event.

        The floors of a training with ``defer_floors`` stay None until
        :meth:`fill_floors`; the event keeps a reference to their inputs
        (numpy arrays: the event still pickles, with them).
        """
        for k in self.RECORDED:
            setattr(self, k, getattr(result, k))
        self._floor_inputs = result._floor_inputs

    def fill_floors(self) -> None:
        """Compute deferred floors (the values the training would have given, bit for bit), then drop their inputs.

        Does nothing for an event without deferred floors (skipped, died, or
        floors computed at training).
        """
        inputs, self._floor_inputs = self._floor_inputs, None
        if inputs is not None:
            for k, v in _floors(inputs).items():
                setattr(self, k, v)

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.FIELDS}


def fill_floors(events) -> float:
    """:meth:`TrainingEvent.fill_floors` for each of ``events``; returns the seconds spent."""
    start = time.perf_counter()
    for event in events:
        event.fill_floors()
    return time.perf_counter() - start


class DeterministicTrainer:
    """Trains at submission; the result becomes available ``delay`` steps later."""

    mode = "deterministic"

    def __init__(self, delay: int = 10) -> None:
        self.delay = int(delay)
        self._pending: tuple[int, TrainingResult, TrainingEvent] | None = None

    @property
    def busy(self) -> bool:
        return self._pending is not None

    def submit(self, t: int, job: TrainingJob, event: TrainingEvent) -> None:
        result = train_hidden_layers(job)
        event.record(result)
        self._pending = (t + self.delay, result, event)

    def poll(self, t: int) -> tuple[TrainingResult, TrainingEvent] | None:
        if self._pending is not None and t >= self._pending[0]:
            _, result, event = self._pending
            self._pending = None
            return result, event
        return None

    def close(self) -> None:
        self._pending = None


class TrainingPool:
    """Trainings of many closed loops, held until one of them needs its result, then trained together.

    Each loop gets a :class:`PooledTrainer` (:meth:`trainer`), which
    behaves as a :class:`DeterministicTrainer`: training starts at ``T_k``,
    its result is applied ``delay`` steps later. The pool trains every
    pending job at the first poll that needs one of them (or at a close),
    by :func:`train_many`: loops stepped side by side (one step of each, in
    turn) submit their trainings at the same steps and have them trained in
    lockstep. Each result is that of :func:`train_hidden_layers` of its
    job, bit for bit, whichever jobs share its call: the trajectories do not
    depend on how the loops are grouped.

    ``seconds`` is the wall time spent training so far (a loop's step that
    triggered the pool's trainings excludes it: each event's ``seconds`` is
    its share).
    """

    def __init__(self) -> None:
        self._pending: list[tuple[TrainingJob, TrainingEvent, list]] = []
        self.seconds = 0.0
        self.calls = 0

    def trainer(self, delay: int = 10) -> "PooledTrainer":
        return PooledTrainer(self, delay)

    def _add(self, job: TrainingJob, event: TrainingEvent) -> list:
        slot: list = [None]
        self._pending.append((job, event, slot))
        return slot

    def flush(self) -> None:
        """Train every pending job now (their events recorded, their results in their trainers' slots)."""
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        start = time.perf_counter()
        for (_, event, slot), result in zip(pending, train_many([job for job, _, _ in pending])):
            event.record(result)
            slot[0] = result
        self.seconds += time.perf_counter() - start
        self.calls += 1


class PooledTrainer:
    """A :class:`DeterministicTrainer` whose trainings a :class:`TrainingPool` runs, with those of other loops."""

    mode = "deterministic"

    def __init__(self, pool: TrainingPool, delay: int = 10) -> None:
        self.pool = pool
        self.delay = int(delay)
        self._pending: tuple[int, list, TrainingEvent] | None = None

    @property
    def busy(self) -> bool:
        return self._pending is not None

    def submit(self, t: int, job: TrainingJob, event: TrainingEvent) -> None:
        self._pending = (t + self.delay, self.pool._add(job, event), event)

    def poll(self, t: int) -> tuple[TrainingResult, TrainingEvent] | None:
        if self._pending is not None and t >= self._pending[0]:
            _, slot, event = self._pending
            if slot[0] is None:
                self.pool.flush()
            self._pending = None
            return slot[0], event
        return None

    def close(self) -> None:
        """Drop the pending result; a job not trained yet is trained first (its event records its losses, as
        a :class:`DeterministicTrainer`'s does at submission)."""
        if self._pending is not None and self._pending[1][0] is None:
            self.pool.flush()
        self._pending = None


#: How often an idle background trainer checks that the process that started it is still alive (seconds).
ORPHAN_POLL_S = 0.5


def _die_with_parent() -> None:
    """Linux: have the kernel kill this process when its parent dies (``PR_SET_PDEATHSIG``), even by SIGKILL."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # pragma: no cover - no prctl: the poll below still ends an idle orphan
        pass


def _background_worker(requests, results, parent: int | None = None) -> None:  # pragma: no cover - a child process
    """Train the jobs of ``requests`` until ``None`` arrives, or until the parent ``parent`` is gone.

    A parent killed without closing the trainer (``kill -9``) leaves no orphan: the kernel kills this process
    with it (Linux), and elsewhere an idle worker sees its parent process change and exits.
    """
    _die_with_parent()
    if parent is not None and os.getppid() != parent:
        return
    while True:
        try:
            item = requests.get(timeout=ORPHAN_POLL_S)
        except queue.Empty:
            if parent is not None and os.getppid() != parent:
                return
            continue
        if item is None:
            return
        job_id, job = item
        # The floors are computed here, off the loop's machine time.
        job = dataclasses.replace(job, settings=dataclasses.replace(job.settings, defer_floors=False))
        results.put((job_id, train_hidden_layers(job)))


class BackgroundTrainer:
    """A separate process that trains while the control loop runs.

    ``submit`` returns at once; ``poll`` never blocks. One job is in flight
    at a time: a retraining instant that finds the trainer busy is skipped
    (and recorded as such).
    """

    mode = "background"

    def __init__(self, start_method: str = "spawn") -> None:
        ctx = mp.get_context(start_method)
        self._requests = ctx.Queue()
        self._results = ctx.Queue()
        self.process = ctx.Process(target=_background_worker, args=(self._requests, self._results, os.getpid()),
                                   daemon=True)
        with main_module_hidden():  # the child must not run the caller's __main__ again (controller.processes)
            self.process.start()
        self._job_id = 0
        self._inflight: tuple[int, TrainingEvent] | None = None
        self.died = False

    @property
    def busy(self) -> bool:
        return self._inflight is not None

    def submit(self, t: int, job: TrainingJob, event: TrainingEvent) -> None:
        if self.died:
            event.status = "trainer_died"
            return
        self._job_id += 1
        self._inflight = (self._job_id, event)
        self._requests.put((self._job_id, job))

    def poll(self, t: int) -> tuple[TrainingResult, TrainingEvent] | None:
        if self._inflight is None:
            return None
        try:
            job_id, result = self._results.get_nowait()
        except queue.Empty:
            if not self.process.is_alive():
                self.died = True
                _, event = self._inflight
                event.status = "trainer_died"
                self._inflight = None
            return None
        _, event = self._inflight
        self._inflight = None
        event.record(result)
        return result, event

    def wait(self, timeout: float = 60.0) -> None:
        """Block until the job in flight finishes (for tests and shutdown)."""
        deadline = time.monotonic() + timeout
        while self._inflight is not None and time.monotonic() < deadline:
            if not self.process.is_alive():
                return
            time.sleep(0.005)
            if not self._results.empty():
                return

    def close(self) -> None:
        if self.process.is_alive():
            try:
                self._requests.put(None)
            except Exception:  # pragma: no cover
                pass
            self.process.join(timeout=2.0)
            if self.process.is_alive():
                self.process.terminate()
                self.process.join(timeout=2.0)
