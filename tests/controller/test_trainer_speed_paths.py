"""The trainer's fast paths: deferred loss floors, full-batch training, the in-place numpy model."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from controller.trainer import (BackgroundTrainer, TrainingEvent, fill_floors, smooth_floors, train_hidden_layers,
                                _reachable_labels)

from .test_trainer import _job
from .test_training_fast import NETS, _random_job

FLOORS = ("loss_floor", "loss_floor_reachable", "held_loss_floor", "held_loss_floor_reachable")


def _deferred(job):
    return dataclasses.replace(job, settings=dataclasses.replace(job.settings, defer_floors=True))


@pytest.mark.parametrize("seed", range(3))
def test_deferred_floors_are_the_floors_of_the_training_bit_for_bit(seed):
    job = _job(epochs=30, seed=seed)
    now = train_hidden_layers(job)
    later = train_hidden_layers(_deferred(job))
    # Deferring changes nothing of the training itself.
    for (W, b), (W2, b2) in zip(now.weights, later.weights):
        assert np.array_equal(W, W2) and np.array_equal(b, b2)
    assert all(getattr(later, k) is None for k in FLOORS)
    assert all(getattr(now, k) is not None for k in FLOORS)

    ev = TrainingEvent(t_start=50)
    ev.record(later)
    d = ev.to_dict()
    assert all(d[k] is None for k in FLOORS) and d["loss_after"] == now.loss_after
    assert list(d) == list(TrainingEvent.FIELDS)
    # An event travels between processes before or after its floors are filled.
    copy = pickle.loads(pickle.dumps(ev))
    assert fill_floors([ev, copy, TrainingEvent(t_start=100)]) >= 0.0
    for e in (ev, copy):
        assert all(getattr(e, k) == getattr(now, k) for k in FLOORS)
        assert e._floor_inputs is None
        pickle.dumps(e)
    ev.fill_floors()  # a second time: nothing left to do, nothing changes
    assert all(getattr(ev, k) == getattr(now, k) for k in FLOORS)


def test_deferred_floors_are_the_smooth_floors_of_the_scaled_samples():
    """Against smooth_floors called by hand on the scaled split (independent of the trainer's bookkeeping)."""
    job = _job(epochs=5, seed=7, holdout=0.0)
    rng = np.random.default_rng(11)
    Xh = rng.uniform(-0.5, 0.5, (15, 2))
    job = dataclasses.replace(_deferred(job), X_held=Xh, U_held=0.2 * np.sin(3 * Xh[:, :1]))
    ev = TrainingEvent(t_start=0)
    ev.record(train_hidden_layers(job))
    ev.fill_floors()
    c = np.abs(job.X).max(axis=0)
    reach = _reachable_labels(job.K, job.activations[-1])
    (f, hf, _), (rf, rh, _) = smooth_floors(job.X / c, job.U, Xh / c, job.U_held, (None, reach))
    assert (ev.loss_floor, ev.held_loss_floor, ev.loss_floor_reachable, ev.held_loss_floor_reachable) == (f, hf, rf, rh)


def test_background_trainer_computes_deferred_floors_in_its_process():
    tr = BackgroundTrainer()
    try:
        ev = TrainingEvent(t_start=0)
        tr.submit(0, _deferred(_job(epochs=5)), ev)
        tr.wait(60)
        got = None
        for t in range(2000):
            got = tr.poll(t)
            if got is not None:
                break
            tr.wait(0.05)
        assert got is not None and got[1] is ev
        assert all(getattr(ev, k) is not None for k in FLOORS)
        ev.fill_floors()  # nothing deferred: a no-op
        assert all(getattr(ev, k) == getattr(got[0], k) for k in FLOORS)
    finally:
        tr.close()


@pytest.mark.parametrize("net", range(len(NETS)))
def test_full_batch_numpy_path_equals_torch_path_to_rounding(net):
    layers, acts = NETS[net]
    job = _random_job(700 + net, layers, acts, patience=None, backend="numpy")
    job = dataclasses.replace(job, settings=dataclasses.replace(job.settings, batch_size=10_000))
    fast = train_hidden_layers(job)
    ref = train_hidden_layers(dataclasses.replace(job, settings=dataclasses.replace(job.settings, backend="torch")))
    assert (fast.backend, ref.backend) == ("numpy", "torch")
    for (Wf, bf), (Wr, br), (W0, _) in zip(fast.weights, ref.weights, job.weights):
        np.testing.assert_allclose(Wf, Wr, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(bf, br, rtol=1e-9, atol=1e-11)
    assert any(not np.allclose(W, W0) for (W, _), (W0, _) in zip(fast.weights, job.weights))
    assert fast.loss_after == pytest.approx(ref.loss_after, rel=1e-9)


def test_training_is_a_function_of_the_job_with_a_last_partial_batch():
    """Batches of 7 over 20 training samples: the last, shorter batch has its own workspace."""
    job = _random_job(3, [2, 5, 5, 3], ["relu", "relu", "tanh"], backend="numpy")
    job = dataclasses.replace(job, settings=dataclasses.replace(job.settings, batch_size=7))
    assert job.X.shape[0] == 25  # 20 trained on, 5 held out
    a, b = train_hidden_layers(job), train_hidden_layers(job)
    for (Wa, ba), (Wb, bb) in zip(a.weights, b.weights):
        assert np.array_equal(Wa, Wb) and np.array_equal(ba, bb)
    ref = train_hidden_layers(dataclasses.replace(job, settings=dataclasses.replace(job.settings, backend="torch")))
    for (Wa, _), (Wr, _) in zip(a.weights, ref.weights):
        np.testing.assert_allclose(Wa, Wr, rtol=1e-9, atol=1e-11)
