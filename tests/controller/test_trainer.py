"""Training of the hidden layers: loss of the appendix, both modes."""

from __future__ import annotations

import time

import numpy as np
import pytest

from controller.network import FeatureNetwork, init_weights
from controller.trainer import BackgroundTrainer, DeterministicTrainer, TrainingEvent, TrainingJob, TrainingSettings, train_hidden_layers


def _job(epochs=100, seed=0, **settings):
    rng = np.random.default_rng(seed)
    weights = init_weights([2, 5, 5, 3], rng)
    acts = ("relu", "relu", "tanh")
    K = rng.standard_normal((4, 1)) * 0.3
    X = rng.uniform(-0.5, 0.5, (50, 2))
    # Labels the current features cannot reproduce: training has something to learn.
    U = 0.2 * np.sin(3 * X[:, :1]) + 0.1 * X[:, 1:]
    return TrainingJob(weights, acts, K, X, U, TrainingSettings(lr=0.01, momentum=0.9, epochs=epochs, batch_size=10, **settings), seed)


def _loss(weights, acts, K, X, U):
    """The appendix loss recomputed in numpy (independent of torch)."""
    phi = FeatureNetwork(weights, acts).features(X)
    return float(np.mean(np.sum((U + phi @ K) ** 2, axis=1)))


def test_training_lowers_the_appendix_loss_and_keeps_the_output_layer():
    job = _job(holdout=0.0)
    res = train_hidden_layers(job)
    assert res.loss_before == pytest.approx(_loss(job.weights, job.activations, job.K, job.X, job.U), rel=1e-10)
    assert res.loss_after == pytest.approx(_loss(res.weights, job.activations, job.K, job.X, job.U), rel=1e-10)
    assert res.loss_after < 0.8 * res.loss_before
    assert [W.shape for W, _ in res.weights] == [W.shape for W, _ in job.weights]


def test_training_is_reproducible():
    a = train_hidden_layers(_job(epochs=20, seed=3))
    b = train_hidden_layers(_job(epochs=20, seed=3))
    for (Wa, ba), (Wb, bb) in zip(a.weights, b.weights):
        assert np.array_equal(Wa, Wb) and np.array_equal(ba, bb)


def test_deterministic_trainer_applies_after_the_delay():
    tr = DeterministicTrainer(delay=10)
    ev = TrainingEvent(t_start=50)
    tr.submit(50, _job(epochs=2), ev)
    assert tr.busy
    assert all(tr.poll(t) is None for t in range(50, 60))
    got = tr.poll(60)
    assert got is not None and got[1] is ev and not tr.busy


def test_background_trainer_never_blocks_and_its_weights_arrive():
    """A deliberately slow training while the loop keeps polling: polls return at once."""
    tr = BackgroundTrainer()
    try:
        ev = TrainingEvent(t_start=0)
        tr.submit(0, _job(epochs=600, patience=None, backend="torch"), ev)  # about a second of work in the child
        polls, longest = 0, 0.0
        loop_start = time.perf_counter()
        while time.perf_counter() - loop_start < 120:
            t0 = time.perf_counter()
            got = tr.poll(polls)
            longest = max(longest, time.perf_counter() - t0)
            if got is not None:
                break
            polls += 1
            time.sleep(0.002)  # stand-in for the rest of a control period
        assert got is not None and got[1] is ev
        assert not tr.died
        assert ev.loss_after is not None and ev.loss_after < ev.loss_before
        # The loop went on while the child trained (hundreds of steps), and no
        # poll waited for the training (a blocking poll would take ~1 s).
        assert polls > 50
        assert longest < 0.2
        new_weights = got[0].weights
        assert any(not np.array_equal(W, W0) for (W, _), (W0, _) in zip(new_weights, _job().weights))
    finally:
        tr.close()
    assert not tr.process.is_alive()


def test_background_trainer_survives_a_killed_process():
    tr = BackgroundTrainer()
    try:
        ev = TrainingEvent(t_start=0)
        tr.submit(0, _job(epochs=100000, patience=None, backend="torch"), ev)
        time.sleep(0.5)
        tr.process.kill()
        tr.process.join(5)
        deadline = time.perf_counter() + 5
        while tr.poll(1) is None and not tr.died and time.perf_counter() < deadline:
            time.sleep(0.01)
        assert tr.died and ev.status == "trainer_died" and not tr.busy
    finally:
        tr.close()


def test_written_out_momentum_sgd_equals_torch_optim_sgd():
    """The trainer's SGD update against torch.optim.SGD on the same batches (independent implementation)."""
    import torch

    # The unscaled, unsplit, never stopped training is the appendix's SGD itself.
    job = _job(epochs=5, seed=4, holdout=0.0, patience=None, scale=False, backend="torch")
    res = train_hidden_layers(job)
    params = []
    for W, b in job.weights:
        params += [torch.tensor(W, dtype=torch.float64, requires_grad=True), torch.tensor(b, dtype=torch.float64, requires_grad=True)]
    opt = torch.optim.SGD(params, lr=job.settings.lr, momentum=job.settings.momentum)
    X, U, K = (torch.tensor(a, dtype=torch.float64) for a in (job.X, job.U, job.K))
    acts = [torch.relu, torch.relu, torch.tanh]

    def loss_of(xb, ub):
        z = xb
        for k, act in enumerate(acts):
            z = act(z @ params[2 * k].T + params[2 * k + 1])
        return ((ub + K[0] + z @ K[1:]) ** 2).sum(1).mean()

    rng = np.random.default_rng(job.seed)
    for _ in range(job.settings.epochs):
        order = torch.from_numpy(rng.permutation(len(job.X)))
        for s in range(0, len(job.X), job.settings.batch_size):
            idx = order[s:s + job.settings.batch_size]
            opt.zero_grad()
            loss_of(X[idx], U[idx]).backward()
            opt.step()
    for k, (W, b) in enumerate(res.weights):
        assert np.allclose(W, params[2 * k].detach().numpy(), atol=1e-14)
        assert np.allclose(b, params[2 * k + 1].detach().numpy(), atol=1e-14)
