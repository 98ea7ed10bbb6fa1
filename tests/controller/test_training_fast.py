"""The numpy training path for tiny networks against the torch reference path."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.network import FeatureNetwork, init_weights
from controller.trainer import TrainingEvent, TrainingJob, TrainingSettings, smooth_floor, train_hidden_layers


def _random_job(seed, layers, acts, **settings):
    rng = np.random.default_rng(seed)
    d, m = layers[0], int(rng.integers(1, 3))
    weights = init_weights(layers, rng)
    K = rng.standard_normal((layers[-1] + 1, m)) * rng.uniform(0.05, 1.0)
    X = rng.uniform(-1.0, 1.0, (int(rng.integers(20, 80)), d)) * rng.uniform(0.1, 3.0, d)
    U = 0.1 * np.sin(2.0 * X[:, :m]) + 0.02 * rng.standard_normal((X.shape[0], m))
    s = TrainingSettings(lr=0.01, momentum=0.9, epochs=30, batch_size=int(rng.integers(1, 20)), **settings)
    return TrainingJob(weights, tuple(acts), K, X, U, s, seed)


NETS = [
    ([2, 5, 5, 3], ["relu", "relu", "tanh"]),
    ([2, 3], ["tanh"]),
    ([3, 4, 2], ["sigmoid", "tanh"]),
    ([2, 6, 4, 3], ["softplus", "elu", "sigmoid"]),
    ([4, 5, 3], ["leaky_relu", "identity"]),
]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("net", range(len(NETS)))
@pytest.mark.parametrize("scale,patience", [(True, None), (False, None), (True, 5)])
def test_numpy_path_equals_torch_path_to_rounding(seed, net, scale, patience):
    layers, acts = NETS[net]
    job = _random_job(100 * net + seed, layers, acts, scale=scale, patience=patience, backend="numpy")
    fast = train_hidden_layers(job)
    ref = train_hidden_layers(dataclasses.replace(job, settings=dataclasses.replace(job.settings, backend="torch")))
    assert fast.backend == "numpy" and ref.backend == "torch"
    assert fast.epochs == ref.epochs
    for (Wf, bf), (Wr, br) in zip(fast.weights, ref.weights):
        np.testing.assert_allclose(Wf, Wr, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(bf, br, rtol=1e-9, atol=1e-11)
    for k in ("loss_before", "loss_after", "held_loss_before", "held_loss_after"):
        assert getattr(fast, k) == pytest.approx(getattr(ref, k), rel=1e-9)
    # The weights moved: the comparison is not between two copies of the initial ones
    # (early stopping may keep the initial weights when no epoch improves the held-out loss).
    assert patience is not None or any(not np.allclose(W, W0) for (W, _), (W0, _) in zip(fast.weights, job.weights))


def test_auto_backend_is_numpy_for_the_paper_network():
    job = _random_job(0, [2, 5, 5, 3], ["relu", "relu", "tanh"])
    assert train_hidden_layers(job).backend == "numpy"


def test_losses_are_the_appendix_loss_on_the_training_and_held_out_parts():
    job = _random_job(1, [2, 5, 5, 3], ["relu", "relu", "tanh"], holdout=0.0)
    held = _random_job(2, [2, 5, 5, 3], ["relu", "relu", "tanh"])
    job = dataclasses.replace(job, X_held=held.X, U_held=held.U[:, : job.U.shape[1]] if held.U.shape[1] >= job.U.shape[1]
                              else np.repeat(held.U, job.U.shape[1], axis=1))
    res = train_hidden_layers(job)

    def loss(w, X, U):
        phi = FeatureNetwork(w, job.activations).features(X)
        return float(np.mean(np.sum((U + phi @ job.K) ** 2, axis=1)))

    assert res.n_train == job.X.shape[0] and res.n_held == job.X_held.shape[0]
    assert res.loss_before == pytest.approx(loss(job.weights, job.X, job.U), rel=1e-10)
    assert res.loss_after == pytest.approx(loss(res.weights, job.X, job.U), rel=1e-10)
    assert res.held_loss_before == pytest.approx(loss(job.weights, job.X_held, job.U_held), rel=1e-10)
    assert res.held_loss_after == pytest.approx(loss(res.weights, job.X_held, job.U_held), rel=1e-10)
    # Early stopping keeps the best held-out epoch: never worse than the start there.
    assert res.held_loss_after <= res.held_loss_before
    ev = TrainingEvent(t_start=0)
    ev.record(res)
    d = ev.to_dict()
    for k in ("loss_before", "loss_after", "loss_floor", "held_loss_before", "held_loss_after", "held_loss_floor",
              "epochs", "seconds"):
        assert d[k] is not None


def test_smooth_floor_finds_a_smooth_function_and_the_noise_level():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (400, 2))
    noise = 0.05
    U = np.sin(3 * X[:, :1]) + noise * rng.standard_normal((400, 1))
    floor, held, k = smooth_floor(X[:300], U[:300], X[300:], U[300:])
    # Near the noise variance 0.0025, far below the label variance (about 0.5).
    assert noise**2 * 0.8 < floor < noise**2 * 2.5
    assert noise**2 * 0.8 < held < noise**2 * 2.5
    assert k["width"] > 0 and k["ridge"] > 0
