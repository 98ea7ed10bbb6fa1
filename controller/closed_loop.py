"""Closed-loop simulation of one controller on the true plant (``e:system``)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .controllers import DeepMPCController
from .system import LinearPrior
from .trainer import fill_floors
from .uncertainty import Uncertainty


@dataclass
class Trajectory:
    """One run. Arrays indexed by time ``t = 0 .. T-1`` (``x`` has ``T + 1`` rows).

    Attributes
    ----------
    x : (T+1, d) states.
    u, u_a, u_m, h : (T, m) applied input, adaptive input, MPC input, true ``h(x_t)``.
    h_det : (T, m) ``h`` without its noise term.
    x_ref, u_ref : (T, d), (T, m) the governor's reference.
    V : (T,) ``V_m(x_t)``.
    K_norms : (T, m) ``|K_t^(i)|`` per column (before the update at ``t``).
    predicted_next : (T, d) ``x_{t+1|t} = f_bar(x_t, u^m_t)``.
    terminal : (T, d) ``x_{t+N|t}``.
    phi : (T, n_L + 1) features ``phi_j(x_t)`` used at ``t`` (ones (T, 1) for tube MPC).
    step_us : (T,) wall time of one controller step (``act`` + ``learn``).
    events : retraining events (``t_start``, ``t_applied`` on the learning's clock, which runs on across
        episodes; ``episode`` the episode it started in).

    With several episodes the arrays are those of the last one (or of the
    one that diverged); ``episode_rms_tracking`` has every episode's RMS
    tracking error.
    """

    x: np.ndarray
    u: np.ndarray
    u_a: np.ndarray
    u_m: np.ndarray
    h: np.ndarray
    h_det: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    V: np.ndarray
    K_norms: np.ndarray
    predicted_next: np.ndarray
    terminal: np.ndarray
    mpc_inputs: np.ndarray
    phi: np.ndarray
    step_us: np.ndarray
    events: list = field(default_factory=list)
    qp_fallbacks: int = 0
    #: The step at which the state became non-finite or left every sensible bound
    #: (the run stops there; later entries are NaN), or None.
    diverged_at: int | None = None
    #: Wall time of the whole run in seconds (controller set-up, steps, training), set by the Monte Carlo worker.
    run_s: float | None = None
    #: Episodes simulated (the arrays are of the last one); RMS tracking error of each (inf: diverged).
    episodes: int = 1
    episode_rms_tracking: list = field(default_factory=list)
    #: Seconds spent on diagnostics after the timed run (the training events' loss floors), set by the worker.
    diagnostics_s: float | None = None

    def rms_state(self) -> float:
        """RMS over steps of ``|x_t|_2`` (``t = 0 .. T``); infinite for a diverged run."""
        if self.diverged_at is not None:
            return float("inf")
        return float(np.sqrt(np.mean(np.sum(self.x**2, axis=1))))


def simulate(
    prior: LinearPrior,
    uncertainty: Uncertainty,
    controller: DeepMPCController,
    x0: np.ndarray,
    steps: int,
    rng: np.random.Generator,
    pace_s: float = 0.0,
    episodes: int = 1,
) -> Trajectory:
    """Run ``episodes`` episodes of ``steps`` steps from ``x0``; ``rng`` draws the noise of ``h``.

    ``pace_s > 0`` paces the loop in wall-clock time (one step per
    ``pace_s`` seconds, as on the real plant), which is what lets a
    background trainer work while the loop runs. Each episode starts again
    at ``x0`` and time 0 with fresh noise; the controller keeps what it
    learned (:meth:`~controller.controllers.DeepMPCController.new_episode`).
    A diverged episode ends the run.
    """
    d, m = prior.d, prior.m
    N = controller.mpc.N
    T = int(steps)
    x = np.zeros((T + 1, d))
    u = np.zeros((T, m))
    u_a = np.zeros((T, m))
    u_m = np.zeros((T, m))
    h = np.zeros((T, m))
    h_det = np.zeros((T, m))
    K_norms = np.zeros((T, m))
    seqs = np.zeros((T, N, m))
    n_phi = controller.learning.network.n_features if controller.learning else 1
    phi = np.ones((T, n_phi))
    step_us = np.zeros(T)
    ref = controller.mpc.reference
    x_ref = ref.states(0, T)
    u_ref = ref.inputs(0, T)
    clock = time.perf_counter
    learning = controller.learning is not None
    act, learn, step = controller.act, controller.learn, prior.step
    limit = 1e9
    episode_rms, episode_of_event = [], []
    for episode in range(int(episodes)):
        if episode:
            controller.new_episode(T)
        uncertainty.reset(rng, T)
        x[0] = x0
        start = clock()
        diverged_at = None
        for t in range(T):
            if pace_s > 0:
                wait = start + t * pace_s - clock()
                if wait > 0:
                    time.sleep(wait)
            xt = x[t]
            K_norms[t] = controller.K_norms()
            t0 = clock()
            ut = act(t, xt)
            t1 = clock()
            ht = uncertainty(t, xt)
            x_next = step(xt, ut, ht)
            t2 = clock()
            learn(t, xt, x_next)
            t3 = clock()
            step_us[t] = 1e6 * ((t1 - t0) + (t3 - t2))
            x[t + 1] = x_next
            if not (np.abs(x_next).max() < limit):  # also catches NaN
                diverged_at = t + 1
            u[t], u_a[t], u_m[t], h[t] = ut, controller.u_a, controller.u_m, ht
            h_det[t] = uncertainty.deterministic(t, xt)
            seqs[t] = controller.inputs.reshape(N, m)
            if learning:
                phi[t] = controller.last_features
            if diverged_at is not None:
                for a in (x[t + 2:], u[t + 1:], u_a[t + 1:], u_m[t + 1:], h[t + 1:], h_det[t + 1:], seqs[t + 1:], phi[t + 1:], K_norms[t + 1:]):
                    a[...] = np.nan
                break
        episode_of_event += [episode] * (len(controller.events) - len(episode_of_event))
        episode_rms.append(float("inf") if diverged_at is not None
                           else float(np.sqrt(np.mean(np.sum((x[:T] - x_ref) ** 2, axis=1)))))
        if diverged_at is not None:
            break
    # Values and predictions of the whole (last) episode at once (not in the loop).
    with np.errstate(invalid="ignore", over="ignore"):
        V, predicted = controller.mpc.evaluate(np.arange(T), x[:T], seqs.reshape(T, N * m))
    pred = predicted[:, 1]
    term = predicted[:, -1]
    # Diagnostics of the run, not work of the controller: the training events' loss floors (deferred).
    diagnostics_s = fill_floors(controller.events)
    controller.close()
    return Trajectory(
        x=x, u=u, u_a=u_a, u_m=u_m, h=h, h_det=h_det, x_ref=x_ref, u_ref=u_ref, V=V,
        K_norms=K_norms, predicted_next=pred, terminal=term, mpc_inputs=seqs, phi=phi, step_us=step_us,
        events=[e.to_dict() | ({"episode": k} if episodes > 1 else {}) for e, k in zip(controller.events, episode_of_event)],
        qp_fallbacks=controller.mpc.fallbacks, diverged_at=diverged_at,
        episodes=len(episode_rms), episode_rms_tracking=episode_rms, diagnostics_s=diagnostics_s,
    )
