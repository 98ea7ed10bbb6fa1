"""Closed-loop simulation of one controller on the true plant (``e:system``)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .buffer import flush_many
from .controllers import DeepMPCController
from .system import LinearPrior
from .trainer import TrainingPool, fill_floors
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
    return _simulate([_Loop(prior, uncertainty, controller, x0, steps, rng)], int(steps), int(episodes), pace_s)[0]


def simulate_many(
    prior: LinearPrior,
    uncertainties: list[Uncertainty],
    controllers: list[DeepMPCController],
    x0s: list[np.ndarray],
    steps: int,
    rngs: list[np.random.Generator],
    episodes: int = 1,
    pool: TrainingPool | None = None,
) -> list[Trajectory]:
    """:func:`simulate` of several runs side by side: step ``t`` of every run, then step ``t + 1``.

    Each run has its own controller, uncertainty, start and noise
    generator, and computes exactly what :func:`simulate` computes for it
    alone: nothing is shared between the runs but the order in which their
    steps are taken. With controllers whose trainers belong to ``pool``
    (:class:`~controller.trainer.TrainingPool`), the runs' trainings, which
    start at the same steps, are trained together (the same results as
    alone, bit for bit), and so are the loss floors after the loops.

    The time the pool trains is left out of the step that triggered it
    (``step_us``); each run's ``run_s`` is the wall time of its own steps,
    the bookkeeping of its loop and its share of the trainings.
    """
    loops = [_Loop(prior, unc, ctrl, x0, steps, rng, pool)
             for unc, ctrl, x0, rng in zip(uncertainties, controllers, x0s, rngs)]
    return _simulate(loops, int(steps), int(episodes), 0.0)


class _Loop:
    """The state of one run of the closed loop: its arrays, controller, uncertainty and clock."""

    def __init__(self, prior, uncertainty, controller, x0, steps: int, rng, pool: TrainingPool | None = None) -> None:
        d, m = prior.d, prior.m
        N = controller.mpc.N
        T = int(steps)
        self.prior, self.uncertainty, self.controller, self.x0, self.rng, self.pool = prior, uncertainty, controller, x0, rng, pool
        self.T, self.N, self.m = T, N, m
        self.x = np.zeros((T + 1, d))
        self.u = np.zeros((T, m))
        self.u_a = np.zeros((T, m))
        self.u_m = np.zeros((T, m))
        self.h = np.zeros((T, m))
        self.h_det = np.zeros((T, m))
        self.K_norms = np.zeros((T, m))
        self.seqs = np.zeros((T, N, m))
        n_phi = controller.learning.network.n_features if controller.learning else 1
        self.phi = np.ones((T, n_phi))
        self.step_us = np.zeros(T)
        ref = controller.mpc.reference
        self.x_ref = ref.states(0, T)
        self.u_ref = ref.inputs(0, T)
        self.learning = controller.learning is not None
        self.episode_rms: list[float] = []
        self.episode_of_event: list[int] = []
        self.diverged_at: int | None = None
        self.busy_s = 0.0  # wall time of this run's own work (steps, bookkeeping), the pool's trainings left out
        self.start = 0.0

    def begin(self, episode: int) -> None:
        t0 = time.perf_counter()
        if episode:
            self.controller.new_episode(self.T)
        self.uncertainty.reset(self.rng, self.T)
        self.x[0] = self.x0
        self.diverged_at = None
        self.start = time.perf_counter()
        self.busy_s += self.start - t0

    def step(self, t: int, pace_s: float = 0.0) -> bool:
        """Step ``t``; False once the state left every sensible bound (later entries are NaN)."""
        clock = time.perf_counter
        if pace_s > 0:
            wait = self.start + t * pace_s - clock()
            if wait > 0:
                time.sleep(wait)
        t_in = clock()
        controller, pool = self.controller, self.pool
        x = self.x
        xt = x[t]
        self.K_norms[t] = controller.K_norms()
        t0 = clock()
        ut = controller.act(t, xt)
        t1 = clock()
        ht = self.uncertainty(t, xt)
        x_next = self.prior.step(xt, ut, ht)
        trained = pool.seconds if pool is not None else 0.0
        t2 = clock()
        controller.learn(t, xt, x_next)
        t3 = clock()
        trained = (pool.seconds - trained) if pool is not None else 0.0
        self.step_us[t] = 1e6 * max((t1 - t0) + (t3 - t2) - trained, 0.0)
        x[t + 1] = x_next
        limit = DIVERGENCE_LIMIT
        # max |x_i| < limit, entry by entry in Python floats (also catches NaN; a third of np.abs(x).max()'s time).
        diverged = not all(-limit < v < limit for v in x_next.tolist())
        self.u[t], self.u_a[t], self.u_m[t], self.h[t] = ut, controller.u_a, controller.u_m, ht
        self.h_det[t] = self.uncertainty.deterministic(t, xt)
        self.seqs[t] = controller.inputs.reshape(self.N, self.m)
        if self.learning:
            self.phi[t] = controller.last_features
        if diverged:
            self.diverged_at = t + 1
            for a in (x[t + 2:], self.u[t + 1:], self.u_a[t + 1:], self.u_m[t + 1:], self.h[t + 1:],
                      self.h_det[t + 1:], self.seqs[t + 1:], self.phi[t + 1:], self.K_norms[t + 1:]):
                a[...] = np.nan
        self.busy_s += clock() - t_in - trained
        return not diverged

    def end(self, episode: int) -> None:
        events = self.controller.events
        self.episode_of_event += [episode] * (len(events) - len(self.episode_of_event))
        if self.diverged_at is not None:
            self.episode_rms.append(float("inf"))
        else:
            err = self.x[: self.T] - self.x_ref
            self.episode_rms.append(float(np.sqrt(np.mean(np.sum(err ** 2, axis=1)))))

    def close(self) -> None:
        """Values and predictions of the whole (last) episode at once (not in the loop); the controller closed."""
        t0 = time.perf_counter()
        T, N, m = self.T, self.N, self.m
        with np.errstate(invalid="ignore", over="ignore"):
            self.V, self.predicted = self.controller.mpc.evaluate(np.arange(T), self.x[:T], self.seqs.reshape(T, N * m))
        trained = self.pool.seconds if self.pool is not None else 0.0
        self.controller.close()  # a training still pending is trained now (its event records its losses)
        trained = (self.pool.seconds - trained) if self.pool is not None else 0.0
        self.busy_s += time.perf_counter() - t0 - trained

    def trajectory(self, episodes: int, diagnostics_s: float) -> Trajectory:
        controller = self.controller
        tr = Trajectory(
            x=self.x, u=self.u, u_a=self.u_a, u_m=self.u_m, h=self.h, h_det=self.h_det, x_ref=self.x_ref,
            u_ref=self.u_ref, V=self.V, K_norms=self.K_norms, predicted_next=self.predicted[:, 1],
            terminal=self.predicted[:, -1], mpc_inputs=self.seqs, phi=self.phi, step_us=self.step_us,
            events=[e.to_dict() | ({"episode": k} if episodes > 1 else {})
                    for e, k in zip(controller.events, self.episode_of_event)],
            qp_fallbacks=controller.mpc.fallbacks, diverged_at=self.diverged_at,
            episodes=len(self.episode_rms), episode_rms_tracking=self.episode_rms, diagnostics_s=diagnostics_s,
        )
        if self.pool is not None:
            tr.run_s = self.busy_s + sum(e.seconds or 0.0 for e in controller.events)
        return tr


#: A state beyond this (or not finite) ends the run as diverged.
DIVERGENCE_LIMIT = 1e9


def _simulate(loops: list[_Loop], T: int, episodes: int, pace_s: float) -> list[Trajectory]:
    if pace_s > 0 and len(loops) > 1:
        raise ValueError("a paced loop runs alone")
    live = list(loops)
    # Loops side by side queue their buffers' pairs at the same steps: the queues are offered together before
    # the steps at which the controllers retrain (flush_many; the same buffers as each loop's own flush).
    learning = [loop.controller.learning for loop in loops]
    every = min((L.retrain_every for L in learning if L is not None and L.retrain), default=0) if len(loops) > 1 else 0
    for episode in range(episodes):
        for loop in live:
            loop.begin(episode)
        running = list(live)
        for t in range(T):
            if every and t % every == 0:
                start = time.perf_counter()
                buffers = [loop.controller.learning.buffer for loop in running
                           if loop.controller.learning is not None and loop.controller.learning.retrain]
                flush_many(buffers)
                share = (time.perf_counter() - start) / max(len(buffers), 1)
                for loop in running:
                    loop.busy_s += share
            running = [loop for loop in running if loop.step(t, pace_s)]
            if not running:
                break
        for loop in live:
            loop.end(episode)
        live = [loop for loop in live if loop.diverged_at is None]
        if not live:
            break
    for loop in loops:
        loop.close()
    # Diagnostics of the runs, not work of the controllers: the training events' loss floors (deferred), of all
    # the runs at once; each run is given the share of its events.
    counts = [sum(e._floor_inputs is not None for e in loop.controller.events) for loop in loops]
    seconds = fill_floors([e for loop in loops for e in loop.controller.events])
    total = sum(counts)
    return [loop.trajectory(episodes, seconds * k / total if total else seconds / len(loops))
            for loop, k in zip(loops, counts)]
