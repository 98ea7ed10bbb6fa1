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
(``|K^T phi|`` is bounded by ``|K|`` with a tanh last layer).

Measured on the paper's config (wing-rock.yaml, deep, 4 runs, 28
retrainings): the median retraining closes 3.8 % of the gap to
``loss_floor`` with the config's defaults (100 epochs, full batch), 27 % with
``batch_size: 10, epochs: 500`` (the paper's lr and momentum in both; a
larger lr or more epochs do not raise it). Reaching ``loss_floor_reachable``
would close only 34 % (defaults) or 49 % of that gap in the median: the
frozen output layer, not the optimiser, caps what the hidden layers can learn.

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

import multiprocessing as mp
import queue
import time
from dataclasses import dataclass

import numpy as np

from .network import Weights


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
    :data:`NUMPY_MAX_NEURONS` hidden neurons).
    """

    lr: float = 0.01
    momentum: float = 0.9
    epochs: int = 100
    batch_size: int = 10
    holdout: float = 0.2
    patience: int | None = 50
    scale: bool = True
    backend: str = "auto"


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


# --------------------------------------------------------------------------- numpy path

def _np_act(name):
    """(activation, derivative from pre-activation a and output z)."""
    if name == "relu":
        return (lambda a: np.maximum(a, 0.0)), (lambda a, z: (a > 0.0).astype(float))
    if name == "tanh":
        return np.tanh, (lambda a, z: 1.0 - z * z)
    if name == "sigmoid":
        return (lambda a: 1.0 / (1.0 + np.exp(-a))), (lambda a, z: z * (1.0 - z))
    if name == "softplus":
        return (lambda a: np.logaddexp(0.0, a)), (lambda a, z: 1.0 / (1.0 + np.exp(-a)))
    if name == "elu":
        return (lambda a: np.where(a > 0.0, a, np.expm1(np.minimum(a, 0.0)))), \
            (lambda a, z: np.where(a > 0.0, 1.0, z + 1.0))
    if name == "leaky_relu":
        from .network import LEAKY_SLOPE
        return (lambda a: np.where(a > 0.0, a, LEAKY_SLOPE * a)), (lambda a, z: np.where(a > 0.0, 1.0, LEAKY_SLOPE))
    if name == "identity":
        return (lambda a: a), (lambda a, z: np.ones_like(a))
    raise ValueError(f"unknown activation {name!r}")


class _NumpyModel:
    def __init__(self, activations, K):
        self.acts = [_np_act(a) for a in activations]
        self.K0, self.K1 = K[0], K[1:]

    def loss(self, params, X, U):
        z = X
        for k, (f, _) in enumerate(self.acts):
            z = f(z @ params[2 * k].T + params[2 * k + 1])
        r = U + self.K0 + z @ self.K1
        return float((r * r).sum(axis=1).mean())

    def grads(self, params, X, U, weight, out):
        """Gradients of ``weight`` times the loss on ``(X, U)``, written into the arrays ``out``."""
        zs, pre = [X], []
        z = X
        for k, (f, _) in enumerate(self.acts):
            a = z @ params[2 * k].T
            a += params[2 * k + 1]
            z = f(a)
            pre.append(a)
            zs.append(z)
        r = z @ self.K1
        r += U
        r += self.K0
        g = r @ self.K1.T
        g *= 2.0 * weight / X.shape[0]  # dL/dz_L
        for k in range(len(self.acts) - 1, -1, -1):
            g *= self.acts[k][1](pre[k], zs[k + 1])
            np.matmul(g.T, zs[k], out=out[2 * k])
            np.sum(g, axis=0, out=out[2 * k + 1])
            if k:
                g = g @ params[2 * k]


# --------------------------------------------------------------------------- torch path

class _TorchModel:
    def __init__(self, activations, K):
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
        self.K = torch.from_numpy(np.ascontiguousarray(K, dtype=float))

    def _loss(self, ps, X, U):
        z = X
        for k, act in enumerate(self.acts):
            z = act(z @ ps[2 * k].T + ps[2 * k + 1])
        return ((U + self.K[0] + z @ self.K[1:]) ** 2).sum(dim=1).mean()

    def loss(self, params, X, U):
        t = self.torch
        with t.no_grad():
            return float(self._loss([t.from_numpy(p) for p in params], t.from_numpy(X), t.from_numpy(U)))

    def grads(self, params, X, U, weight, out):
        t = self.torch
        ps = [t.from_numpy(p).requires_grad_(True) for p in params]
        gs = t.autograd.grad(self._loss(ps, t.from_numpy(X), t.from_numpy(U)) * weight, ps)
        for o, g in zip(out, gs):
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
    best = [(np.inf, None, None, None) for _ in clips]
    for w in np.sqrt(med) * np.array([0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5, 2.5, 5.0]):
        G = np.exp(-D / (2.0 * w * w))
        lam_G, V = np.linalg.eigh(G)
        lam_G = np.maximum(lam_G, 0.0)
        VY = V.T @ Y
        for ridge in (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0):
            f = lam_G / (lam_G + ridge)
            fit = V @ (f[:, None] * VY)
            h = (V * V) @ f
            loo = Y - (Y - fit) / np.maximum(1.0 - h, 1e-12)[:, None] + mu
            for c, clip in enumerate(clips):
                pred = loo if clip is None else np.clip(loo, clip[0], clip[1])
                err = float(((pred - U) ** 2).sum(axis=1).mean())
                if err < best[c][0]:
                    best[c] = (err, w, ridge, V @ (VY / (lam_G + ridge)[:, None]))
    out = []
    for (err, w, ridge, alpha), clip in zip(best, clips):
        held = None
        if X_held is not None and X_held.shape[0]:
            Dh = ((X_held[:, None, :] - X[None, :, :]) ** 2).sum(axis=2)
            ph = np.exp(-Dh / (2.0 * w * w)) @ alpha + mu
            if clip is not None:
                ph = np.clip(ph, clip[0], clip[1])
            held = float(((ph - U_held) ** 2).sum(axis=1).mean())
        out.append((err, held, {"width": float(w), "ridge": float(ridge)}))
    return out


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

def train_hidden_layers(job: TrainingJob) -> TrainingResult:
    """Run one training of the hidden layers; returns the new weights.

    The split, the mini-batches and the early stopping are drawn from a
    numpy generator seeded with ``job.seed``, in float64, on one thread: the
    result is a function of the job alone, and the numpy and torch paths
    differ by rounding only.
    """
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
    model = _NumpyModel(job.activations, job.K) if backend == "numpy" else _TorchModel(job.activations, job.K)

    # All parameters (and their gradients) are views of one flat vector: the
    # momentum update is three vector operations, whatever the depth.
    init = []
    for k, (W, b) in enumerate(job.weights):
        W = np.array(W, dtype=float)
        if k == 0:
            W = W * c[None, :]
        init += [W, np.array(b, dtype=float)]
    flat = np.concatenate([p.ravel() for p in init])
    gflat = np.zeros_like(flat)

    def views(v):
        out, o = [], 0
        for p in init:
            out.append(v[o : o + p.size].reshape(p.shape))
            o += p.size
        return out

    params, gviews = views(flat), views(gflat)

    loss_before = model.loss(params, Xs, U)
    held_before = model.loss(params, Xhs, Uh) if has_held else None
    lr, mom = s.lr, s.momentum
    buf = np.zeros_like(flat)
    n = Xs.shape[0]
    bs = max(1, min(s.batch_size, n))
    best_flat, best_val, since = flat.copy(), (held_before if has_held else loss_before), 0
    best_epoch, epochs = 0, 0
    diverged = False
    for epoch in range(1, s.epochs + 1):
        order = rng.permutation(n)
        for st in range(0, n, bs):
            idx = order[st : st + bs]
            model.grads(params, Xs[idx], U[idx], weight, gviews)
            # SGD with momentum (torch.optim.SGD, dampening 0, no Nesterov).
            buf *= mom
            buf += gflat
            flat -= lr * buf
        epochs = epoch
        if s.patience is None:
            continue
        val = model.loss(params, Xhs, Uh) if has_held else model.loss(params, Xs, U)
        if not np.isfinite(val):
            diverged = True
            break
        if val < best_val:
            best_val, best_epoch, since = val, epoch, 0
            best_flat[:] = flat
        else:
            since += 1
            if since >= s.patience:
                break
    if s.patience is not None:
        flat[:] = best_flat
    loss_after = model.loss(params, Xs, U)
    held_after = model.loss(params, Xhs, Uh) if has_held else None
    reach = _reachable_labels(job.K, job.activations[-1])
    floors = smooth_floors(Xs, U, Xhs, Uh, (None, reach))
    (floor, held_floor, _), (r_floor, r_held, _) = floors[0], floors[1]

    new = tuple(
        (params[2 * k] / c[None, :] if k == 0 else params[2 * k].copy(), params[2 * k + 1].copy())
        for k in range(len(job.weights))
    )
    if diverged or not all(np.all(np.isfinite(W)) and np.all(np.isfinite(b)) for W, b in new):
        # A diverged training must not reach the controller.
        new = job.weights
    return TrainingResult(new, loss_before, loss_after, time.perf_counter() - start, loss_floor=floor,
                          held_loss_before=held_before, held_loss_after=held_after, held_loss_floor=held_floor,
                          loss_floor_reachable=r_floor, held_loss_floor_reachable=r_held,
                          epochs=epochs, n_train=n, n_held=Xh.shape[0] if has_held else 0, backend=backend)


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

    def record(self, result: TrainingResult) -> None:
        """Copy a finished training's losses, epochs and wall time into the event."""
        for k in self.RECORDED:
            setattr(self, k, getattr(result, k))

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.FIELDS}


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


def _background_worker(requests, results) -> None:  # pragma: no cover - runs in a child process
    while True:
        item = requests.get()
        if item is None:
            return
        job_id, job = item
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
        self.process = ctx.Process(target=_background_worker, args=(self._requests, self._results), daemon=True)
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
