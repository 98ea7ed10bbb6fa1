"""The three controllers of the paper's experiment.

``tube``
    tube MPC (Mayne et al.), no learning: ``u^a = 0`` and ``U' = U``.
``shallow``
    Deep MPC with one hidden layer of 3 neurons (the paper's baseline).
``deep``
    Deep MPC: the tracking MPC (``e:MPC``), the adaptive output layer
    (``e:update_law``, ``e:projection``) on the features of a network whose
    hidden layers are retrained from the experience buffer.
``deep_frozen``
    Deep MPC without retraining (``retrain=False``): the adaptive output
    layer on the random initial features of the deep network, the ablation
    that says what the training of the hidden layers adds.

A controller can run several episodes (:meth:`DeepMPCController.new_episode`):
the reference and the plant's time start again at 0, while what it has
learned (network, adaptive weights, buffer, a training in flight) carries
over, on a time that keeps counting (``t_start`` of the training events).

One step of a controller (``act`` then ``learn``) is what the paper's main
machine does at time ``t``: features, adaptive input, MPC solve, then the
adaptive update from the measured successor, buffer bookkeeping and the
retraining schedule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .adaptive import AdaptiveLaw
from .buffer import ExperienceBuffer
from .network import FeatureNetwork
from .system import LinearPrior
from .trainer import DeterministicTrainer, BackgroundTrainer, TrainingEvent, TrainingJob, TrainingSettings
from .tracking_mpc import TrackingMPC


@dataclass
class LearningParts:
    """What distinguishes deep and shallow MPC from tube MPC."""

    network: FeatureNetwork
    adaptive: AdaptiveLaw
    buffer: ExperienceBuffer
    trainer: DeterministicTrainer | BackgroundTrainer
    settings: TrainingSettings
    retrain_every: int
    seed: int
    labels: str = "adaptive"  # adaptive: (x_t, u^a_t) as the paper; measured: (x_t, -h(x_t))
    #: False: the hidden layers keep their initial weights (no buffer, no training).
    retrain: bool = True


class DeepMPCController:
    """A tube, shallow or deep MPC controller (``learning=None`` is tube MPC)."""

    def __init__(self, name: str, prior: LinearPrior, mpc: TrackingMPC, learning: LearningParts | None = None) -> None:
        self.name = name
        self.prior = prior
        self.mpc = mpc
        self.learning = learning
        self.events: list[TrainingEvent] = []
        self._rng = np.random.default_rng(learning.seed if learning else 0)
        self._n_trainings = 0
        #: Steps of the episodes before the current one (the learning's clock runs on across episodes).
        self._t_offset = 0
        m = prior.m
        self._phi: np.ndarray | None = None
        self._zero_u = np.zeros(m)
        #: The last step's adaptive input and MPC input (see :attr:`inputs` for the sequence).
        self._m = m
        self.u_a = self._zero_u
        self._v = np.zeros(mpc.N * m)
        self.u_m = self._v[:m]
        self._solve = mpc.solve_applied
        # A linear prior has a constant g^+: precompute it (and g^+ A) for the loop.
        self._linear = isinstance(prior, LinearPrior)
        if self._linear:
            self._Bp = np.ascontiguousarray(prior.g_pinv(None))
            self._BpA = self._Bp @ prior.A

    def act(self, t: int, x: np.ndarray) -> np.ndarray:
        """Features, adaptive input, MPC solve; returns ``u = u^a + u^m`` (``e:total_conrol``)."""
        L = self.learning
        if L is None:
            u_a = self._zero_u
        else:
            self._phi = phi = L.network.features_inplace(x)
            u_a = L.adaptive.control(phi)
        v = self._solve(t, x, u_a)
        u = v[: self._m]
        self.u_a, self._v = u_a, v
        self.u_m = u - u_a
        return u

    def learn(self, t: int, x: np.ndarray, x_next: np.ndarray) -> None:
        """Adaptive update from the measured ``x_{t+1}``, buffer, retraining schedule."""
        L = self.learning
        if L is None:
            return
        # u_tilde = g(x_t)^+ (x_{t+1} - f_bar(x_t, u^m_t)) = u^a_t + h(x_t)   (g^+ g = I)
        if self._linear:
            u_tilde = self._Bp.dot(x_next) - self._BpA.dot(x) - self.u_m
        else:
            u_tilde = self.prior.matched_residual(x, x_next, self.u_m)
        # Labels: the paper's (x_t, u^a_t), or the measured -h(x_t) = u^a_t - u_tilde_t.
        label = self.u_a if L.labels == "adaptive" else self.u_a - u_tilde
        L.adaptive.update(self._phi, u_tilde)
        if not L.retrain:
            return
        L.buffer.push(x, label)

        t = t + self._t_offset
        if t > 0 and t % L.retrain_every == 0 and L.buffer.size >= L.buffer.p0:
            self._start_training(t)

        # New hidden layers take effect from the next step on (phi_j -> phi_{j+1}).
        if L.trainer.busy:
            arrived = L.trainer.poll(t + 1)
            if arrived is not None:
                result, event = arrived
                L.network = L.network.copy_with(result.weights)
                event.t_applied = t + 1
                event.status = "applied"

    def new_episode(self, steps: int) -> None:
        """Start another episode after one of ``steps`` steps: the plant's time starts again at 0, the
        learning's clock (retraining schedule, training delay) goes on from ``t_offset + steps``."""
        self._t_offset += int(steps)

    def _start_training(self, t: int) -> None:
        L = self.learning
        event = TrainingEvent(t_start=t)
        self.events.append(event)
        if L.trainer.busy:
            event.status = "skipped_busy"
            return
        X, U = L.buffer.sample(self._rng)
        self._n_trainings += 1
        job = TrainingJob(
            weights=L.network.weights,
            activations=L.network.activations,
            K=L.adaptive.K.copy(),
            X=X,
            U=U,
            settings=L.settings,
            seed=L.seed * 1000 + self._n_trainings,
        )
        L.trainer.submit(t, job, event)

    @property
    def inputs(self) -> np.ndarray:
        """The last MPC input sequence ``(u_{t|t}, ..., u_{t+N-1|t})``, stacked ``(N m,)``."""
        z = self._v.copy()
        z[: self._m] = self.u_m
        return z

    @property
    def last_features(self) -> np.ndarray | None:
        """``phi_j(x_t)`` of the last ``act``."""
        return self._phi

    def K_norms(self) -> np.ndarray:
        if self.learning is None:
            return np.zeros(self.prior.m)
        return self.learning.adaptive.column_norms()

    def close(self) -> None:
        if self.learning is not None:
            self.learning.trainer.close()
            for ev in self.events:
                if ev.status == "running":
                    ev.status = "discarded"
