"""From a validated config to controllers: ingredients, reference, networks.

Everything here is a pure function of the config and a run index, so a
Monte Carlo worker (a local process or a Dask worker) rebuilds exactly the
same controller from ``(config, controller, run)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from certificates.bounds import UncertaintyBound, sigma_bound, uncertainty_bound
from certificates.design import DesignError, Ingredients
from certificates.memo import cached
from certificates.priors import Prior
from certificates.terminal import TerminalDesignError
from controller.adaptive import AdaptiveLaw
from controller.buffer import ExperienceBuffer
from controller.controllers import DeepMPCController, LearningParts
from controller.governor import GovernorInfeasible, Reference
from controller.network import FeatureNetwork, init_weights
from controller.tracking_mpc import TrackingMPC
from controller.trainer import BackgroundTrainer, DeterministicTrainer, TrainingSettings
from controller.uncertainty import (
    ExpressionUncertainty,
    ScaledUncertainty,
    WingRockPaper,
)

from .config import CONTROLLERS, Config, Design, Margins
from .expressions import state_function



class DesignFailure(RuntimeError):
    """A valid config whose design fails (infeasible governor, empty U', ...): exit 1."""


def make_uncertainty(cfg: Config, dz: Design):
    """The true ``h`` the plant sees: the config's model, times ``uncertainty.scale`` when it is not 1.

    The scale wraps the model (:class:`~controller.uncertainty.ScaledUncertainty`),
    so it acts the same on every kind of model, noise included.
    """
    inner = _unscaled_uncertainty(cfg, dz)
    return inner if dz.scale == 1.0 else ScaledUncertainty(inner, dz.scale)


def _unscaled_uncertainty(cfg: Config, dz: Design):
    model = cfg.uncertainty.model
    if model.kind == "wing_rock_paper":
        return WingRockPaper(
            V0=np.asarray(model.V0),
            amplitude=model.amplitude,
            switch_period=model.switch_period,
            noise_bound=model.noise_bound,
            saturation=model.saturation,
            noise_std=model.noise_std,
        )
    fns = [state_function(str(text), dz.states) for text in model.h]
    return ExpressionUncertainty(functions=fns, noise_bound=model.noise_bound, noise_std=model.noise_std)


def switch_instants(cfg: Config, steps: int) -> list[int]:
    """Instants where the paper's ``v_t`` switches (vertical lines in the figure)."""
    model = cfg.uncertainty.model
    if model.kind != "wing_rock_paper":
        return []
    return list(range(model.switch_period, steps, model.switch_period))


def network_spec(cfg: Config, name: str) -> tuple[list[int], list[str]]:
    net = cfg.network
    if name in ("deep", "deep_frozen"):
        return list(net.layers), list(net.activations)
    return list(net.shallow_layers), list(net.shallow_activations)


def network_stream(name: str) -> int:
    """The stream of a controller's initial weights: deep_frozen draws deep's (run r of both starts
    from the same network), the others their own."""
    return CONTROLLERS.index("deep" if name == "deep_frozen" else name)


@dataclass
class Plan:
    """Everything shared by the runs of one config (computed once per process)."""

    cfg: Config
    dz: Design
    prior: Prior
    h_bound: UncertaintyBound
    ingredients: dict[str, Ingredients]
    references: dict[str, Reference]
    #: Per controller, why the governor runs on X, U' although a tube fits.
    governor_notes: dict[str, str]
    #: Per controller, the sets the governor used (from x0).
    governor_sets: dict[str, GovernorSets]
    #: The config text the Monte Carlo workers rebuild this plan from (set by the ``design`` stage).
    text: str = field(default="", repr=False)
    #: References and sets of runs that start elsewhere than x0, computed on demand.
    _run_refs: dict = field(default_factory=dict, repr=False)
    #: Per controller, the tracking MPC of the runs that start at x0, set up once per process
    #: (each run gets a :meth:`~controller.tracking_mpc.TrackingMPC.clone`); not pickled.
    _mpcs: dict = field(default_factory=dict, repr=False)

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_mpcs"] = {}
        return state

    def initial_state(self, run: int) -> np.ndarray:
        """The initial state of a run (``monte_carlo.initial_state``); run 0 starts at ``x0``."""
        mode = self.cfg.monte_carlo.initial_state
        if run == 0 or mode == "x0":
            return self.dz.x0
        key = ("x0", run)
        if key not in self._run_refs:
            self._run_refs[key] = sample_initial_state(self, run, mode)
        return self._run_refs[key]

    def reference(self, name: str, run: int) -> Reference:
        return self._run(name, run)[0]

    def sets(self, name: str, run: int) -> "GovernorSets":
        return self._run(name, run)[1]

    def _run(self, name: str, run: int):
        x0 = self.initial_state(run)
        if x0 is self.dz.x0:
            return self.references[name], self.governor_sets[name]
        key = (name, run)
        if key not in self._run_refs:
            ref, used, _ = reference_for(self.dz, self.ingredients[name], x0)
            self._run_refs[key] = (ref, used)
        return self._run_refs[key]


def _h_bound(cfg: Config, dz: Design) -> UncertaintyBound:
    """The bound of ``sup |h|`` on X: of the unscaled model, then times ``uncertainty.scale`` (rounded up).

    That is what :func:`~certificates.bounds.uncertainty_bound` does with the
    scaled model of :func:`make_uncertainty`; the unscaled bound does not
    depend on the scale, so the frontier computes it once
    (:func:`certificates.memo.cached`, keyed by the model's settings, the
    state names and X).
    """
    given = None if cfg.uncertainty.bound == "auto" else cfg.uncertainty.bound
    key = (cfg.uncertainty.model.model_dump(mode="json"), list(dz.states), dz.x_min, dz.x_max, given)
    inner = cached("unscaled_h_bound", key,
                   lambda: uncertainty_bound(_unscaled_uncertainty(cfg, dz), dz.x_min, dz.x_max, given=given))
    return inner if dz.scale == 1.0 else inner.scaled(dz.scale)


def make_ingredients(cfg: Config, dz: Design, name: str, h_bound: np.ndarray) -> Ingredients:
    prior = dz.prior
    if name == "tube":
        bounds = prior.disturbance_bounds(dz.u_max, None, None, h_bound, dz.x_min, dz.x_max)
    else:
        layers, acts = network_spec(cfg, name)
        try:
            sigma = sigma_bound(acts, layers[-1])
        except ValueError as exc:
            raise DesignFailure(f"{name}: {exc}") from None
        bounds = prior.disturbance_bounds(dz.u_max, dz.W_bar, sigma, h_bound, dz.x_min, dz.x_max)
    tight = cfg.mpc.tightening
    tight_arg = tight.model_dump() if isinstance(tight, Margins) else tight
    try:
        return prior.ingredients(name, dz.Q, dz.R, dz.x_min, dz.x_max, bounds, terminal=cfg.mpc.terminal,
                                 tightening=tight_arg, disturbance_set=cfg.mpc.disturbance_set,
                                 rpi_eps=cfg.mpc.rpi_eps, state_names=dz.states, input_names=dz.inputs)
    except DesignError as exc:
        raise DesignFailure(str(exc)) from None
    except TerminalDesignError as exc:
        raise DesignFailure(f"{name}: no terminal ingredients: {exc}") from None
    except ValueError as exc:  # e.g. an unstable A + B K for the tube
        raise DesignFailure(f"{name}: {exc}") from None


def _sets_text(lo, hi, u_r) -> str:
    box = ", ".join(f"[{a:.4g}, {b:.4g}]" for a, b in zip(lo, hi))
    return f"X_r = {box}, |u_r| <= {', '.join(f'{v:.4g}' for v in u_r)}"


@dataclass(frozen=True)
class GovernorSets:
    """The sets the governor actually used: ``X_r`` box ``[lo, hi]`` and ``|u_r| <= u_r``."""

    lo: np.ndarray
    hi: np.ndarray
    u_r: np.ndarray
    tightened: bool


def reference_for(dz: Design, ing: Ingredients, x0: np.ndarray) -> tuple[Reference, GovernorSets, str | None]:
    """The governor's reference, the sets it used, and why it fell back to ``X``, ``U'`` (or None).

    With the tightened sets first; if that is infeasible from ``x0`` (the
    start may lie outside ``X_r``), with the untightened ``X``, ``U'``, as
    DESIGN section 4 prescribes when no tube fits. Infeasible with both:
    :class:`DesignFailure`.
    """
    F, g, u_r = ing.governor_sets()

    def governor(F_, g_, u_):
        return dz.prior.governor(dz.Q_gov, dz.R_gov, x0, dz.N_gov, F_, g_, u_)

    try:
        ref = governor(F, g, u_r)
        return ref, GovernorSets(ing.X_r_lo, ing.X_r_hi, ing.U_r, ing.tightening_feasible), None
    except GovernorInfeasible as exc:
        first = f"{exc} under {_sets_text(ing.X_r_lo, ing.X_r_hi, ing.U_r)}"
    Fx = np.vstack([np.eye(dz.d), -np.eye(dz.d)])
    gx = np.concatenate([dz.x_max, -dz.x_min])
    try:
        ref = governor(Fx, gx, ing.u_prime)
    except GovernorInfeasible as exc:
        raise DesignFailure(
            f"{ing.name}: {exc} even under X and U' (|u| <= {', '.join(f'{v:.4g}' for v in ing.u_prime)}); "
            f"raise mpc.governor.horizon (now {dz.N_gov}) or start closer to 0"
        ) from None
    used = GovernorSets(dz.x_min.copy(), dz.x_max.copy(), ing.u_prime.copy(), False)
    if ing.tightening_feasible:
        return ref, used, f"{ing.name}: {first}; the governor uses X and U' instead and the tube claims are not certified"
    return ref, used, None


def make_plan(cfg: Config, controllers: list[str] | tuple[str, ...] | None = None) -> Plan:
    dz = Design(cfg)
    prior = dz.prior
    hb = _h_bound(cfg, dz)
    names = list(controllers or cfg.simulation.controllers)
    ingredients = {n: make_ingredients(cfg, dz, n, hb.sound) for n in names}
    refs, notes, used = {}, {}, {}
    for n in names:
        refs[n], used[n], note = reference_for(dz, ingredients[n], dz.x0)
        if note:
            notes[n] = note
    return Plan(cfg=cfg, dz=dz, prior=prior, h_bound=hb, ingredients=ingredients, references=refs,
                governor_notes=notes, governor_sets=used)


def sample_initial_state(plan: Plan, run: int, mode: str) -> np.ndarray:
    """A seeded start for ``run``: uniform in the box common to the governors' sets (``X_r``),
    or in the invariant tube ``X_c(0)`` of the certified controller (``tube``), such that every
    controller's governor is feasible from it. Falls back to ``x0`` after 50 tries."""
    from certificates.verified import level_in_box, level_in_ellipsoid
    from controller.governor import Reference as _Ref

    dz = plan.dz
    rng = np.random.default_rng([int(plan.cfg.seed), int(run), 7])
    lo = np.max([s.lo for s in plan.governor_sets.values()], axis=0)
    hi = np.min([s.hi for s in plan.governor_sets.values()], axis=0)
    if mode == "tube":
        name = next((n for n in ("deep", "shallow", "tube") if n in plan.ingredients), next(iter(plan.ingredients)))
        ing = plan.ingredients[name]
        # The proven outer bound {x^T P x <= c} of X_c(0) the certificate uses (V_m >= x^T P x) and its proven level c.
        try:
            P = dz.prior.value_ellipsoid(dz.Q, dz.R, ing.terminal.Q_f, dz.N)
            c = min(level_in_box(P, dz.x_min, dz.x_max), level_in_ellipsoid(P, ing.terminal.Q_f, ing.terminal.alpha))
        except (ArithmeticError, ValueError):  # no proven outer bound: the runs start at x0
            return dz.x0
        mpc = dz.prior.tracking_mpc(dz.Q, dz.R, ing.terminal.Q_f, dz.N, dz.u_max, ing.u_prime, _Ref.zero(dz.d, dz.m))
    for _ in range(50):
        if mode == "X_r":
            x = rng.uniform(lo, hi)
        else:
            a = rng.standard_normal(dz.d)
            a /= np.linalg.norm(a)
            x = a * np.sqrt(c / float(a @ P @ a)) * rng.uniform() ** (1.0 / dz.d)
            if mpc.solve(0, x, np.zeros(dz.m)).value > c:
                continue
        try:
            for n, ing in plan.ingredients.items():
                reference_for(dz, ing, x)
        except DesignFailure:
            continue
        return x
    return dz.x0


def run_seeds(seed: int, run: int) -> dict[str, int]:
    """Independent seeds of one run: noise (shared by all controllers), network, training."""
    ss = np.random.SeedSequence([int(seed), int(run)])
    noise, net, train = ss.spawn(3)
    return {
        "noise": int(noise.generate_state(1)[0]),
        "network": int(net.generate_state(1)[0]),
        "training": int(train.generate_state(1)[0]),
    }


#: Share the set-up of the tracking MPC between the runs that start at x0 (a clone per run).
#: The results are the same either way (tested); off, every run builds its own.
MPC_CACHE = True


def make_mpc(plan: Plan, name: str, run: int = 0) -> TrackingMPC:
    """The tracking MPC of controller ``name`` in ``run`` (its ``Q_f``, ``U'`` and reference).

    The condensed QP of a linear prior depends on the run only through the
    reference; runs that share the reference of ``x0`` get a clone (its own
    solver workspaces) of one MPC built once per plan and process.
    """
    cfg, dz = plan.cfg, plan.dz
    ing = plan.ingredients[name]
    ref = plan.reference(name, run)

    def build():
        return dz.prior.tracking_mpc(dz.Q, dz.R, ing.terminal.Q_f, dz.N, dz.u_max, ing.u_prime, ref,
                                     solver=cfg.mpc.solver)

    if not MPC_CACHE or ref is not plan.references.get(name):
        return build()
    proto = plan._mpcs.get(name)
    if proto is None:
        proto = build()
        if not isinstance(proto, TrackingMPC):  # another prior's MPC: built per run as before
            return proto
        plan._mpcs[name] = proto
    return proto.clone()


def make_controller(plan: Plan, name: str, run: int, trainer_mode: str | None = None) -> DeepMPCController:
    cfg, dz = plan.cfg, plan.dz
    mpc = make_mpc(plan, name, run)
    if name == "tube":
        return DeepMPCController(name, plan.prior.model, mpc)
    seeds = run_seeds(cfg.seed, run)
    layers, acts = network_spec(cfg, name)
    # Deep and shallow draw their initial weights from their own streams.
    net_rng = np.random.default_rng([seeds["network"], network_stream(name)])
    net = FeatureNetwork(init_weights(layers, net_rng), tuple(acts))
    n = cfg.network
    mode = trainer_mode or n.trainer
    trainer = BackgroundTrainer() if mode == "background" else DeterministicTrainer(n.training_delay)
    learning = LearningParts(
        network=net,
        adaptive=AdaptiveLaw(net.n_features, dz.m, dz.theta, dz.W_bar),
        buffer=ExperienceBuffer(dz.d, dz.m, n.buffer.p_max, n.buffer.p0, n.buffer.selection, n.buffer.svd_on),
        trainer=trainer,
        # The loss floors are a diagnostic for the report: computed after the timed run (closed_loop.simulate).
        settings=TrainingSettings(lr=n.lr, momentum=n.momentum, epochs=n.epochs, batch_size=n.batch_size or n.buffer.p0,
                                  defer_floors=True),
        retrain_every=n.retrain_every,
        seed=seeds["training"] % (2**31) + CONTROLLERS.index(name),
        labels=n.labels,
        retrain=name != "deep_frozen",
    )
    return DeepMPCController(name, plan.prior.model, mpc, learning)
