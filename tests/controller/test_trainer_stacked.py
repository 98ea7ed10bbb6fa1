"""Many trainings at once (train_many, TrainingPool): the results of train_hidden_layers, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.network import init_weights
from controller.trainer import (DeterministicTrainer, TrainingEvent, TrainingJob, TrainingPool, TrainingSettings,
                                _epoch_orders, train_hidden_layers, train_many)

NETS = [
    ([2, 5, 5, 3], ("relu", "relu", "tanh")),
    ([2, 3], ("tanh",)),
    ([3, 4, 2], ("sigmoid", "tanh")),
    ([2, 6, 4, 3], ("softplus", "elu", "sigmoid")),
    ([4, 5, 3], ("leaky_relu", "identity")),
    ([1, 1], ("tanh",)),
    ([2, 1, 4], ("relu", "tanh")),  # a hidden layer of one neuron: W_2^T is a row
    ([3, 2, 1], ("tanh", "sigmoid")),
]


def _job(seed, layers, acts, m=1, n=50, batch_size=10, **settings) -> TrainingJob:
    rng = np.random.default_rng(seed)
    d = layers[0]
    weights = init_weights(layers, rng)
    K = rng.standard_normal((layers[-1] + 1, m)) * rng.uniform(0.05, 1.0)
    X = rng.uniform(-1.0, 1.0, (n, d)) * rng.uniform(0.1, 3.0, d)
    U = 0.1 * np.sin(2.0 * X[:, :m]) + 0.02 * rng.standard_normal((n, m))
    s = TrainingSettings(lr=settings.pop("lr", 0.01), momentum=0.9, epochs=settings.pop("epochs", 40),
                         batch_size=batch_size, defer_floors=settings.pop("defer_floors", True), **settings)
    return TrainingJob(weights, tuple(acts), K, X, U, s, seed)


def _assert_same(a, b):
    for (Wa, ba), (Wb, bb) in zip(a.weights, b.weights, strict=True):
        assert Wa.tobytes() == Wb.tobytes() and ba.tobytes() == bb.tobytes()
    for k in ("loss_before", "loss_after", "held_loss_before", "held_loss_after", "epochs", "n_train", "n_held",
              "backend", "loss_floor", "loss_floor_reachable", "held_loss_floor", "held_loss_floor_reachable"):
        va, vb = getattr(a, k), getattr(b, k)
        assert va == vb or (va != va and vb != vb), k  # NaN equals NaN here


# Sample counts and batch sizes: full batch, a last batch of one sample, batches of one, a short last batch.
SIZES = [(50, 10), (50, 7), (50, 1), (50, 50), (12, 5)]
SETTINGS = [{}, {"patience": None}, {"scale": False}, {"holdout": 0.0}, {"patience": 3}]


@pytest.mark.parametrize("net", range(len(NETS)))
@pytest.mark.parametrize("m", [1, 2])
def test_train_many_is_train_hidden_layers_bit_for_bit(net, m):
    layers, acts = NETS[net]
    for n, bs in SIZES:
        for k, extra in enumerate(SETTINGS):
            jobs = [_job(1000 * net + 100 * k + 10 * j + m + n, layers, acts, m, n, bs, **extra) for j in range(4)]
            for got, job in zip(train_many(jobs), jobs, strict=True):
                _assert_same(got, train_hidden_layers(job))


def test_train_many_mixes_shapes_backends_and_divergence():
    """Jobs of several shapes in one call, a torch job, held-out samples of the caller's, input scales, a job
    that diverges (a large lr), floors computed at training: each result is the one of its job alone."""
    jobs = [_job(1, *NETS[0]), _job(2, *NETS[1]), _job(3, *NETS[0]), _job(4, *NETS[0], backend="torch"),
            _job(5, *NETS[1], defer_floors=False), _job(6, *NETS[1], defer_floors=False),
            # Unbounded outputs and a huge step: non-finite losses, at different epochs, in one stack.
            _job(7, *NETS[4], lr=1e8, epochs=60), _job(8, *NETS[4], lr=1e8, epochs=60, patience=None),
            _job(11, *NETS[4], lr=1e8, epochs=60), _job(12, *NETS[4], lr=1e8, epochs=60, patience=None),
            _job(13, *NETS[4], lr=1e3, epochs=60)]
    rng = np.random.default_rng(0)
    Xh = rng.uniform(-1, 1, (15, 2))
    held = [dataclasses.replace(_job(10 + k, *NETS[0]), X_held=Xh, U_held=0.1 * np.sin(Xh[:, :1]),
                                x_scale=np.array([0.5, 1.0])) for k in range(3)]
    jobs += held
    with np.errstate(over="ignore", invalid="ignore"):
        results = train_many(jobs)
        assert results[3].backend == "torch"
        for k in (6, 7, 8, 9):
            assert results[k].weights is jobs[k].weights  # diverged: the old weights are kept
        for got, job in zip(results, jobs, strict=True):
            _assert_same(got, train_hidden_layers(job))
    assert all(r.seconds >= 0 for r in results)


def test_epoch_orders_are_the_permutations_drawn_one_by_one():
    for n, epochs in ((40, 200), (7, 3), (1, 70), (2, 130)):
        a, b = np.random.default_rng(n), np.random.default_rng(n)
        want = [a.permutation(n) for _ in range(epochs)]
        got = list(_epoch_orders(b, n, epochs))
        assert len(got) == epochs and all(np.array_equal(w, g) for w, g in zip(want, got))


def test_pooled_trainers_behave_as_deterministic_trainers():
    """Three loops' trainers in one pool: the same delays, results and events as DeterministicTrainer, the
    jobs trained together at the first poll that needs one, or at a close."""
    pool = TrainingPool()
    trainers = [pool.trainer(delay=10) for _ in range(3)]
    jobs = [_job(k, *NETS[0]) for k in range(3)]
    events = [TrainingEvent(t_start=50) for _ in range(3)]
    for tr, job, ev in zip(trainers, jobs, events):
        tr.submit(50, job, ev)
        assert tr.busy
    assert pool.calls == 0 and all(ev.loss_after is None for ev in events)
    assert all(tr.poll(t) is None for tr in trainers for t in range(50, 60))
    got = trainers[1].poll(60)
    assert pool.calls == 1 and all(ev.loss_after is not None for ev in events)  # all three trained at once
    assert got[1] is events[1] and not trainers[1].busy
    ref = DeterministicTrainer(delay=10)
    ev_ref = TrainingEvent(t_start=50)
    ref.submit(50, jobs[1], ev_ref)
    _assert_same(got[0], ref.poll(60)[0])
    assert {k: v for k, v in events[1].to_dict().items() if k != "seconds"} == \
        {k: v for k, v in ev_ref.to_dict().items() if k != "seconds"}
    # A trainer closed with its job still untrained trains it first: its event records the losses.
    late = pool.trainer(delay=10)
    ev = TrainingEvent(t_start=390)
    late.submit(390, _job(9, *NETS[1]), ev)
    late.close()
    assert not late.busy and ev.loss_after is not None and pool.calls == 2
    assert pool.seconds > 0
