"""The design config (YAML, DESIGN section 6): schema, loading, one-line errors.

Numbers may be written as safe expressions (``pi/6``); they are evaluated by
:mod:`deepmpc_verify.expressions`, never by ``eval``. Unknown keys are
errors, with the nearest valid key suggested. Every error is a single
:class:`ConfigError` line that names the field path.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import re
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, field_validator, model_validator

from .expressions import ExpressionError, evaluate_number, parse

MAX_CONFIG_BYTES = 1_000_000
MAX_YAML_NODES = 100_000


class ConfigError(ValueError):
    """A bad config or argument: one line naming the field and what is wrong."""


# --------------------------------------------------------------------------- field types


def _number(v: Any) -> float:
    if isinstance(v, bool):
        raise ValueError(f"expected a number, got {v!r}")
    if isinstance(v, (int, float)):
        v = float(v)
        if not np.isfinite(v):
            raise ValueError("must be a finite number")
        return v
    if isinstance(v, str):
        try:
            return evaluate_number(v)
        except ExpressionError as exc:
            raise ValueError(str(exc)) from None
    raise ValueError(f"expected a number or an expression, got {type(v).__name__}")


Num = Annotated[float, BeforeValidator(_number)]
Vector = list[Num]
Matrix = list[list[Num]]
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


def _as_array(v: Any, what: str) -> np.ndarray:
    if isinstance(v, list) and v and isinstance(v[0], list):
        lengths = {len(r) if isinstance(r, list) else -1 for r in v}
        if len(lengths) != 1 or -1 in lengths:
            raise ValueError(f"{what}: rows have different lengths")
    return np.asarray(v, dtype=float)


def _matrix(v: Any, rows: int, cols: int, what: str) -> np.ndarray:
    M = _as_array(v, what)
    if M.shape != (rows, cols):
        raise ValueError(f"{what}: must be {rows} x {cols}, got shape {'x'.join(map(str, M.shape)) or 'scalar'}")
    return M


def _weight(v: Any, n: int, what: str) -> np.ndarray:
    """``Q``/``R`` as a matrix, or a list (its diagonal), or a scalar (times I)."""
    M = _as_array(v, what)
    if M.ndim == 0:
        M = float(M) * np.eye(n)
    elif M.ndim == 1:
        if M.size != n:
            raise ValueError(f"{what}: as a diagonal needs {n} entries, got {M.size}")
        M = np.diag(M)
    elif M.shape != (n, n):
        raise ValueError(f"{what}: must be {n} x {n}, got shape {'x'.join(map(str, M.shape))}")
    return M


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


# --------------------------------------------------------------------------- sections


Expr = Annotated[str, BeforeValidator(lambda v: str(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)]


class System(Strict):
    """The prior ``f``, ``g`` of ``e:system``: linear (``A``, ``B``) or expressions (``f``, ``g``).

    With ``time: continuous`` the model is ``dx/dt = f(x) + g(x) u`` and is
    discretised by forward Euler with step ``dt`` (``x+ = x + dt f(x) +
    dt g(x) u``), which keeps it control-affine.
    """

    dt: Num | None = Field(None, gt=0, description="Sampling time (s): plots, pacing, continuous-time models.")
    time: Literal["discrete", "continuous"] = Field("discrete", description="Whether A, B or f, g are discrete or continuous time.")
    states: list[str] = Field(description="State names (identifiers).", max_length=64)
    inputs: list[str] = Field(description="Input names (identifiers).", max_length=16)
    A: Matrix | None = Field(None, description="d x d state matrix of a linear prior f(x) = A x.")
    B: Matrix | None = Field(None, description="d x m input matrix of a linear prior (g(x) = B).")
    f: list[Expr] | None = Field(None, description="d expressions of the states: the nonlinear prior f(x).")
    g: list[list[Expr]] | None = Field(None, description="d rows of m expressions of the states: g(x).")

    @model_validator(mode="after")
    def _one_model(self) -> "System":
        linear = self.A is not None or self.B is not None
        nonlinear = self.f is not None or self.g is not None
        if linear and nonlinear:
            raise ValueError("give either A and B (linear prior) or f and g (nonlinear prior), not both")
        if linear and (self.A is None or self.B is None):
            raise ValueError("a linear prior needs both A and B")
        if nonlinear and (self.f is None or self.g is None):
            raise ValueError("a nonlinear prior needs both f and g")
        if not linear and not nonlinear:
            raise ValueError("needs a prior: A and B, or f and g")
        if self.time == "continuous" and self.dt is None:
            raise ValueError("time: continuous needs dt (the Euler step)")
        return self

    @property
    def nonlinear(self) -> bool:
        return self.f is not None

    @field_validator("states", "inputs")
    @classmethod
    def _names(cls, v: list[str]) -> list[str]:
        if not v:
            raise ValueError("must list at least one name")
        for name in v:
            if not isinstance(name, str) or not _NAME.match(name):
                raise ValueError(f"{name!r} is not a valid name (letters, digits, _; starting with a letter)")
        if len(set(v)) != len(v):
            raise ValueError("names must be distinct")
        return v


class Constraints(Strict):
    x_min: Vector
    x_max: Vector
    u_max: Num | Vector = Field(description="Scalar or one value per input: U = {|u_i| <= u_max_i}.")


class WingRockModel(Strict):
    """The paper's Section 4 uncertainty."""

    kind: Literal["wing_rock_paper"]
    V0: Vector
    amplitude: Num = 4.0
    switch_period: int = Field(50, ge=1)
    noise_bound: Num = Field(0.1523, ge=0)
    saturation: Num = Field(0.1523 / 5, gt=0)
    noise_std: Num | None = Field(None, ge=0, description="Std of the truncated normal noise; default noise_bound/3.")

    @field_validator("V0")
    @classmethod
    def _six(cls, v):
        if len(v) != 6:
            raise ValueError(f"needs 6 coefficients, got {len(v)}")
        return v


class ExpressionModel(Strict):
    """``h_i(x) = expression_i + noise``, expressions of the state names."""

    kind: Literal["expression"]
    h: list[str | Num]
    noise_bound: Num = Field(0.0, ge=0)
    noise_std: Num | None = Field(None, ge=0)


class Uncertainty(Strict):
    bound: Literal["auto"] | Num | Vector = "auto"
    model: Annotated[Union[WingRockModel, ExpressionModel], Field(discriminator="kind")]


class Governor(Strict):
    horizon: int | None = Field(None, ge=1, le=5000, description="Governor horizon N_g (default: the MPC horizon).")
    Q: Num | Vector | Matrix | None = None
    R: Num | Vector | Matrix | None = None


class Margins(Strict):
    x_margin: Vector
    u_margin: Vector


class MPC(Strict):
    horizon: int = Field(ge=1, le=500)
    Q: Num | Vector | Matrix
    R: Num | Vector | Matrix
    terminal: Literal["dare", "lmi"] = "dare"
    governor: Governor = Governor()
    tightening: Literal["rpi", "none"] | Margins = "rpi"
    disturbance_set: Literal["matched", "ball"] = "matched"
    solver: Literal["daqp", "osqp"] = "daqp"
    rpi_eps: Num = Field(1e-3, gt=0, description="Accuracy of the outer mRPI approximation.")


class Adaptive(Strict):
    theta: Num
    W_bar: Num | Vector

    @field_validator("theta")
    @classmethod
    def _theta(cls, v):
        if not 0.0 < v < 1.0:
            raise ValueError(f"must satisfy 0 < theta < 1, got {v}")
        return v


class Buffer(Strict):
    p_max: int = Field(100, ge=1, le=1_000_000)
    p0: int = Field(50, ge=1, le=1_000_000)
    selection: Literal["svd", "fifo"] = "svd"
    svd_on: Literal["pair", "label"] = "pair"

    @model_validator(mode="after")
    def _sizes(self):
        if self.p0 > self.p_max:
            raise ValueError(f"p0 = {self.p0} exceeds p_max = {self.p_max}")
        return self


LayerSize = Annotated[int, Field(ge=1, le=4096)]


class Network(Strict):
    layers: list[LayerSize]
    activations: list[str]
    shallow_layers: list[LayerSize] = [2, 3]
    shallow_activations: list[str] = ["tanh"]
    lr: Num = Field(0.01, gt=0)
    momentum: Num = Field(0.9, ge=0, lt=1)
    epochs: int = Field(100, ge=1, le=1_000_000, description="Passes over the p0 samples of one training.")
    batch_size: int | None = Field(None, ge=1, description="Mini-batch size; default p0 (the appendix's loss over D_k).")
    buffer: Buffer = Buffer()
    retrain_every: int = Field(50, ge=1)
    training_delay: int = Field(10, ge=0)
    trainer: Literal["deterministic", "background"] = "deterministic"
    labels: Literal["adaptive", "measured"] = "adaptive"


Controller = Literal["tube", "shallow", "deep"]


class Simulation(Strict):
    x0: Vector
    steps: int = Field(ge=1, le=1_000_000)
    controllers: list[Controller] = ["tube", "shallow", "deep"]
    realtime_factor: Num | None = Field(
        None, gt=0,
        description="Pace the loop at dt / realtime_factor seconds per step (the plant's real time for 1). "
                    "Default: 1 with the background trainer (it trains while the loop runs), none otherwise.",
    )


class MonteCarlo(Strict):
    runs: int = Field(20, ge=1, le=1_000_000)
    initial_state: Literal["x0", "X_r", "tube"] = Field(
        "x0",
        description="Run 0 starts at simulation.x0; later runs at x0 (x0), at a state drawn uniformly from the "
                    "governors' sets (X_r), or drawn from the invariant tube X_c(0) of the certified controller (tube).",
    )


class Config(Strict):
    """A Deep MPC design (DESIGN section 6)."""

    name: str = "design"
    seed: int = 0
    system: System
    constraints: Constraints
    uncertainty: Uncertainty
    mpc: MPC
    adaptive: Adaptive
    network: Network
    simulation: Simulation
    monte_carlo: MonteCarlo = MonteCarlo()

    @model_validator(mode="after")
    def _cross(self) -> "Config":
        d, m = len(self.system.states), len(self.system.inputs)
        _check_len(self.constraints.x_min, d, "constraints.x_min")
        _check_len(self.constraints.x_max, d, "constraints.x_max")
        _check_len(self.simulation.x0, d, "simulation.x0")
        if isinstance(self.constraints.u_max, list):
            _check_len(self.constraints.u_max, m, "constraints.u_max")
        if isinstance(self.adaptive.W_bar, list):
            _check_len(self.adaptive.W_bar, m, "adaptive.W_bar")
        return self


def _check_len(v: list, n: int, path: str) -> None:
    if len(v) != n:
        raise ValueError(f"{path}: needs {n} entries, got {len(v)}")


# --------------------------------------------------------------------------- numeric view


class Design:
    """The config as numpy arrays, with the defaults resolved.

    Attributes are the mathematical objects of DESIGN section 3: ``A``,
    ``B``, ``Q``, ``R``, ``x_min``, ``x_max``, ``u_max`` (m,), ``W_bar`` (m,),
    governor weights and horizon, ``x0``.
    """

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        s = cfg.system
        self.states, self.inputs = list(s.states), list(s.inputs)
        self.d, self.m = len(self.states), len(self.inputs)
        from certificates.priors import prior_for
        from controller.system import LinearPrior, NonlinearPrior

        if s.nonlinear:
            f, g = nonlinear_model(cfg)
            model = NonlinearPrior(f, g, self.states)
        else:
            A, B = np.asarray(s.A, float), np.asarray(s.B, float)
            if s.time == "continuous":
                A, B = np.eye(self.d) + s.dt * A, s.dt * B
            model = LinearPrior(A, B)
        #: The prior (:class:`certificates.priors.Prior`); ``prior.model`` is what the closed loop simulates.
        self.prior = prior_for(model)
        # A, B: the prior's matrices, or the linearisation at the origin (terminal ingredients, tube, governor guess).
        self.A, self.B = self.prior.A, self.prior.B
        c = cfg.constraints
        self.x_min = np.asarray(c.x_min, float)
        self.x_max = np.asarray(c.x_max, float)
        self.u_max = np.broadcast_to(np.asarray(c.u_max, float), (self.m,)).copy()
        self.Q = _weight(cfg.mpc.Q, self.d, "mpc.Q")
        self.R = _weight(cfg.mpc.R, self.m, "mpc.R")
        gov = cfg.mpc.governor
        self.Q_gov = self.Q if gov.Q is None else _weight(gov.Q, self.d, "mpc.governor.Q")
        self.R_gov = self.R if gov.R is None else _weight(gov.R, self.m, "mpc.governor.R")
        self.N = cfg.mpc.horizon
        self.N_gov = gov.horizon or cfg.mpc.horizon
        self.W_bar = np.broadcast_to(np.asarray(cfg.adaptive.W_bar, float), (self.m,)).copy()
        self.theta = cfg.adaptive.theta
        self.x0 = np.asarray(cfg.simulation.x0, float)
        self.dt = s.dt


def nonlinear_model(cfg: Config):
    """``(f, g)`` as checked expressions of the discrete-time prior (Euler for continuous time)."""
    from .expressions import Bin, Const, StateFunction, Var, parse

    s = cfg.system
    d, m = len(s.states), len(s.inputs)
    if len(s.f) != d:
        raise ConfigError(f"system.f: needs {d} expressions (one per state), got {len(s.f)}")
    if len(s.g) != d or any(len(row) != m for row in s.g):
        bad = next((i for i, row in enumerate(s.g) if len(row) != m), None)
        where = f"system.g[{bad}]: needs {m} expressions" if bad is not None else f"system.g: needs {d} rows"
        raise ConfigError(f"{where} (g is d x m = {d} x {m})")
    f_nodes, g_nodes = [], []
    for i, text in enumerate(s.f):
        try:
            f_nodes.append(parse(text, s.states))
        except ExpressionError as exc:
            raise ConfigError(f"system.f[{i}]: {exc}") from None
    for i, row in enumerate(s.g):
        g_nodes.append([])
        for j, text in enumerate(row):
            try:
                g_nodes[-1].append(parse(text, s.states))
            except ExpressionError as exc:
                raise ConfigError(f"system.g[{i}][{j}]: {exc}") from None
    if s.time == "continuous":
        dt = Const(float(s.dt))
        f_nodes = [Bin("+", Var(n), Bin("*", dt, e)) for n, e in zip(s.states, f_nodes)]
        g_nodes = [[Bin("*", dt, e) for e in row] for row in g_nodes]
    f = [StateFunction(e, tuple(s.states), str(t)) for e, t in zip(f_nodes, s.f)]
    g = [[StateFunction(e, tuple(s.states), str(t)) for e, t in zip(row, trow)] for row, trow in zip(g_nodes, s.g)]
    return f, g


def _check_nonlinear(cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """The discrete nonlinear prior: parsable, the origin an equilibrium, g of full rank; its linearisation."""
    from controller.system import NonlinearPrior

    s = cfg.system
    d, m = len(s.states), len(s.inputs)
    f, g = nonlinear_model(cfg)
    prior = NonlinearPrior(f, g, s.states)
    zero = np.zeros(d)
    with np.errstate(all="ignore"):
        f0 = prior.f(zero)
        A, B = prior.linearize(zero)
    if not (np.all(np.isfinite(f0)) and np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ConfigError("system.f: f, its Jacobian or g is not finite at the origin")
    _check_exact_equilibrium(prior)
    x_min, x_max = np.asarray(cfg.constraints.x_min, float), np.asarray(cfg.constraints.x_max, float)
    if x_min.size == d and x_max.size == d:
        n = max(2, int(round(4000 ** (1 / d))))
        grid = np.stack(np.meshgrid(*[np.linspace(a, b, n) for a, b in zip(x_min, x_max)], indexing="ij"), -1).reshape(-1, d)
        for x in grid[:: max(1, len(grid) // 2000)]:
            G = prior.g(x)
            if not np.all(np.isfinite(G)) or np.linalg.matrix_rank(G) < m:
                raise ConfigError(f"system.g: rank g(x) < {m} at x = {np.round(x, 6).tolist()} in X (g must have full column rank on X)")
    return A, B


def _show(v) -> str:
    """A sympy value for a message: a number as its nearest double, else its text."""
    try:
        return f"{float(v):.6g}"
    except (TypeError, ValueError):
        return str(v)


def _check_exact_equilibrium(prior) -> None:
    """``f(0) = 0`` in exact arithmetic: the terminal decrease proof needs it (a float residue of 1e-10 breaks it)."""
    import sympy as sp

    f_sym, _, syms = prior.sympy()
    zero = {s: sp.Integer(0) for s in syms}
    for i, e in enumerate(f_sym):
        v = e.xreplace(zero)
        if v == 0:
            continue
        try:
            exact_zero = sp.simplify(v) == 0
        except Exception:  # noqa: BLE001 - sympy may fail on odd expressions: then it is not proven
            exact_zero = False
        if not exact_zero:
            raise ConfigError(
                f"system.f[{i}]: the origin must be an equilibrium of the prior exactly (f(0) = 0 in exact "
                f"arithmetic, which the terminal decrease proof needs), but f[{i}](0) = {_show(v)}")


def _check_expressions_on_X(cfg: Config, x_min: np.ndarray, x_max: np.ndarray) -> None:
    """Every expression real and finite on X; f and g also continuous (their Lipschitz bounds need it).

    Proven by interval arithmetic over cells of X
    (:func:`deepmpc_verify.expressions.expression_problems`); the first
    problem found is the error, naming the field.  ``h`` may be
    discontinuous (Coulomb friction), but must be real and finite on X: its
    bound over X is part of the certificate and the simulator evaluates it.
    """
    from .expressions import expression_problems

    states = cfg.system.states
    checks = []
    if cfg.system.nonlinear:
        f, g = nonlinear_model(cfg)
        checks += [(f"system.f[{i}]", fn.node, True) for i, fn in enumerate(f)]
        checks += [(f"system.g[{i}][{j}]", fn.node, True) for i, row in enumerate(g) for j, fn in enumerate(row)]
    model = cfg.uncertainty.model
    if model.kind == "expression":
        checks += [(f"uncertainty.model.h[{i}]", parse(text, states), False) for i, text in enumerate(model.h)]
    for path, node, continuous in checks:
        problems = expression_problems(node, states, x_min, x_max, need_continuous=continuous)
        if problems:
            raise ConfigError(f"{path}: {problems[0]}")


def _check_numbers(cfg: Config) -> None:
    """Semantic checks that need the numbers (shapes are checked by the schema)."""
    d, m = len(cfg.system.states), len(cfg.system.inputs)
    if cfg.system.nonlinear:
        if cfg.mpc.terminal == "lmi":
            raise ConfigError("mpc.terminal: lmi needs a linear prior; a nonlinear prior uses the DARE on its linearisation (terminal: dare)")
        A, B = _check_nonlinear(cfg)
    else:
        try:
            A = _matrix(cfg.system.A, d, d, "system.A")
            B = _matrix(cfg.system.B, d, m, "system.B")
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if cfg.system.time == "continuous":
            A, B = np.eye(d) + cfg.system.dt * A, cfg.system.dt * B
    if np.linalg.matrix_rank(B) < m:
        raise ConfigError(f"system.B: must have full column rank {m} (rank g(x) = m), got rank {np.linalg.matrix_rank(B)}")
    lam = _unstabilisable_mode(A, B)
    if lam is not None:
        raise ConfigError(f"system: (A, B) is not stabilisable (the mode with eigenvalue {_fmt_complex(lam)} is not reachable from the inputs)")
    try:
        dz = Design(cfg)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    for path, M in (("mpc.Q", dz.Q), ("mpc.governor.Q", dz.Q_gov)):
        _psd(M, path, strict=False)
    for path, M in (("mpc.R", dz.R), ("mpc.governor.R", dz.R_gov)):
        _psd(M, path, strict=True)
    w, V = np.linalg.eigh(0.5 * (dz.Q + dz.Q.T))
    Qh = (V * np.sqrt(np.maximum(w, 0.0))) @ V.T
    lam = _unstabilisable_mode(A.T, Qh.T)
    if lam is not None:
        raise ConfigError(f"mpc.Q: (Q^(1/2), A) is not detectable (the mode with eigenvalue {_fmt_complex(lam)} is not seen by the cost), so no stabilising terminal cost exists")
    if np.any(dz.x_min >= dz.x_max):
        i = int(np.argmax(dz.x_min >= dz.x_max))
        raise ConfigError(f"constraints.x_min[{i}]: must be below x_max[{i}] ({dz.x_min[i]:g} >= {dz.x_max[i]:g})")
    if np.any(dz.u_max <= 0):
        raise ConfigError(f"constraints.u_max: must be positive, got {dz.u_max.tolist()}")
    if np.any(dz.W_bar <= 0):
        raise ConfigError(f"adaptive.W_bar: every W_bar_i must be positive, got {dz.W_bar.tolist()}")
    outside = (dz.x0 < dz.x_min) | (dz.x0 > dz.x_max)
    if np.any(outside):
        i = int(np.argmax(outside))
        raise ConfigError(
            f"simulation.x0[{i}]: {dz.x0[i]:g} lies outside X = [{dz.x_min[i]:g}, {dz.x_max[i]:g}]"
        )
    net = cfg.network
    from controller.network import ACTIVATIONS, BOUNDED_ACTIVATIONS

    for path, layers, acts in (
        ("network", net.layers, net.activations),
        ("network.shallow", net.shallow_layers, net.shallow_activations),
    ):
        lkey = "network.layers" if path == "network" else "network.shallow_layers"
        akey = "network.activations" if path == "network" else "network.shallow_activations"
        if len(layers) < 2 or any(n < 1 for n in layers):
            raise ConfigError(f"{lkey}: needs the input size and at least one hidden layer of positive sizes")
        if layers[0] != dz.d:
            raise ConfigError(f"{lkey}: first layer must equal the number of states ({dz.d}), got {layers[0]}")
        if len(acts) != len(layers) - 1:
            raise ConfigError(f"{akey}: needs one activation per hidden layer ({len(layers) - 1}), got {len(acts)}")
        for a in acts:
            if a not in ACTIVATIONS:
                near = difflib.get_close_matches(a, list(ACTIVATIONS), n=1)
                hint = f" (did you mean {near[0]!r}?)" if near else f" (known: {', '.join(ACTIVATIONS)})"
                raise ConfigError(f"{akey}: unknown activation {a!r}{hint}")
        if acts[-1] not in BOUNDED_ACTIVATIONS:
            raise ConfigError(
                f"{akey}: the last hidden layer needs a bounded activation ({', '.join(sorted(BOUNDED_ACTIVATIONS))}), "
                f"got {acts[-1]!r}: |phi| <= sigma must hold for every retrained network (Assumption 2)"
            )
    model = cfg.uncertainty.model
    if model.kind == "wing_rock_paper" and (dz.d != 2 or dz.m != 1):
        raise ConfigError("uncertainty.model.kind: wing_rock_paper needs 2 states and 1 input")
    if model.kind == "expression":
        if len(model.h) != dz.m:
            raise ConfigError(f"uncertainty.model.h: needs {dz.m} expressions (one per input), got {len(model.h)}")
        for i, text in enumerate(model.h):
            try:
                parse(text, dz.states)
            except ExpressionError as exc:
                raise ConfigError(f"uncertainty.model.h[{i}]: {exc}") from None
    bound = cfg.uncertainty.bound
    if isinstance(bound, list) and len(bound) != dz.m:
        raise ConfigError(f"uncertainty.bound: needs {dz.m} entries, got {len(bound)}")
    if not isinstance(bound, str) and np.any(np.asarray(bound) < 0):
        raise ConfigError("uncertainty.bound: must be non-negative")
    tight = cfg.mpc.tightening
    if isinstance(tight, Margins):
        if len(tight.x_margin) != dz.d:
            raise ConfigError(f"mpc.tightening.x_margin: needs {dz.d} entries, got {len(tight.x_margin)}")
        if len(tight.u_margin) != dz.m:
            raise ConfigError(f"mpc.tightening.u_margin: needs {dz.m} entries, got {len(tight.u_margin)}")
        if any(v < 0 for v in tight.x_margin + tight.u_margin):
            raise ConfigError("mpc.tightening: margins must be non-negative")
    # Last: every expression is parsed (above) before its values on X are proven.
    _check_expressions_on_X(cfg, dz.x_min, dz.x_max)


def _unstabilisable_mode(A: np.ndarray, B: np.ndarray, tol: float = 1e-9) -> complex | None:
    """An eigenvalue ``|lam| >= 1`` of ``A`` with ``rank [A - lam I, B] < d`` (PBH test), or None."""
    d = A.shape[0]
    scale = max(1.0, float(np.abs(A).max()), float(np.abs(B).max()) if B.size else 1.0)
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1.0 - 1e-12:
            M = np.hstack([A - lam * np.eye(d), B])
            sv = np.linalg.svd(M, compute_uv=False)
            if sv.size < d or sv[d - 1] <= tol * scale:
                return complex(lam)
    return None


def _fmt_complex(z: complex) -> str:
    return f"{z.real:.6g}" if abs(z.imag) < 1e-12 else f"{z.real:.6g}{z.imag:+.6g}j"


def _psd(M: np.ndarray, path: str, strict: bool) -> None:
    if not np.allclose(M, M.T, rtol=0, atol=1e-12 * max(1.0, np.abs(M).max())):
        raise ConfigError(f"{path}: must be symmetric")
    lam = float(np.linalg.eigvalsh(0.5 * (M + M.T)).min())
    if strict and lam <= 0:
        raise ConfigError(f"{path}: must be symmetric positive definite (eigenvalue {lam:.6g})")
    if not strict and lam < -1e-12:
        raise ConfigError(f"{path}: must be symmetric positive semi-definite (eigenvalue {lam:.6g})")


# --------------------------------------------------------------------------- loading


class _BoundedLoader(yaml.SafeLoader):
    """A safe loader that refuses alias bombs (billion laughs) quickly."""

    def compose_document(self):
        node = super().compose_document()
        _count_nodes(node)
        return node


def _count_nodes(root) -> None:
    seen = 0
    stack = [root]
    # Aliases share nodes: counting every visit bounds the expanded size.
    while stack:
        node = stack.pop()
        seen += 1
        if seen > MAX_YAML_NODES:
            raise ConfigError(f"config: YAML expands to more than {MAX_YAML_NODES} nodes (alias bomb?)")
        if isinstance(node, yaml.SequenceNode):
            stack.extend(node.value)
        elif isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                stack.append(k)
                stack.append(v)


def _format_loc(loc: tuple) -> str:
    parts: list[str] = []
    for p in loc:
        if isinstance(p, int):
            parts.append(f"[{p}]")
        elif p in ("wing_rock_paper", "expression") and parts and parts[-1].endswith("model"):
            continue
        elif isinstance(p, str) and (p.startswith("function-") or p in ("list[float]", "float", "str", "Margins", "literal['rpi','none']")):
            continue
        else:
            parts.append(("." if parts else "") + str(p))
    return "".join(parts) or "config"


def _model_for(loc: tuple):
    """The pydantic model that owns the field at ``loc`` (for key suggestions)."""
    model: Any = Config
    for p in loc[:-1]:
        if isinstance(p, int) or model is None:
            continue
        field = getattr(model, "model_fields", {}).get(p)
        if field is None:
            continue
        ann = field.annotation
        nxt = None
        for cand in _candidates(ann):
            if isinstance(cand, type) and issubclass(cand, BaseModel):
                nxt = cand
                break
        model = nxt
    return model


def _candidates(ann):
    import typing

    args = typing.get_args(ann)
    if not args:
        return [ann]
    out = []
    for a in args:
        out.extend(_candidates(a))
    return out


def _first_error(exc: ValidationError) -> str:
    errs = exc.errors(include_url=False)
    # Prefer unknown-key errors: they explain the others.
    errs.sort(key=lambda e: 0 if e["type"] == "extra_forbidden" else 1)
    e = errs[0]
    loc = tuple(e["loc"])
    path = _format_loc(loc)
    if e["type"] == "extra_forbidden":
        model = _model_for(loc)
        known = list(getattr(model, "model_fields", {}).keys()) if model else []
        near = difflib.get_close_matches(str(loc[-1]), known, n=1, cutoff=0.5)
        hint = f" (did you mean {near[0]!r}?)" if near else (f" (valid keys: {', '.join(known)})" if known else "")
        return f"{path}: unknown key{hint}"
    if e["type"] == "missing":
        return f"{path}: required key is missing"
    msg = e["msg"]
    msg = re.sub(r"^Value error, ", "", msg)
    msg = re.sub(r"^Assertion failed, ", "", msg)
    return f"{path}: {msg}"


def load_config_text(text: str, source: str = "config") -> Config:
    """Parse and validate YAML text; raises :class:`ConfigError` (one line)."""
    if len(text.encode("utf-8", errors="replace")) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{source}: larger than {MAX_CONFIG_BYTES} bytes")
    try:
        data = yaml.load(text, Loader=_BoundedLoader)
    except ConfigError:
        raise
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{source}: not valid YAML{where}: {problem}") from None
    except RecursionError:
        raise ConfigError(f"{source}: YAML nested too deeply") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of sections at the top level")
    try:
        cfg = Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_first_error(exc)) from None
    except (ValueError, TypeError) as exc:  # pragma: no cover - defensive
        raise ConfigError(f"config: {str(exc).splitlines()[0]}") from None
    _check_numbers(cfg)
    return cfg


def load_config(source: str | Path | dict | Config) -> Config:
    """A validated config from a YAML file, a mapping of sections, or a config.

    In a mapping, a discrete-time ``control.StateSpace`` may stand for the
    linear prior (``system: {plant: ss, states: [...], inputs: [...]}``,
    or ``system: ss``); its ``A``, ``B`` and ``dt`` are used (``C``, ``D`` are
    not: the controller measures the state). Raises :class:`ConfigError`.
    """
    return load_config_source(source)[0]


def load_config_source(source: str | Path | dict | Config) -> tuple[Config, str]:
    """``(config, text)``: the validated config and the YAML text it is (re)built from."""
    if isinstance(source, Config):
        return source, config_text(source)
    if isinstance(source, dict):
        text = _mapping_text(source)
        return load_config_text(text, source="config"), text
    if not isinstance(source, (str, Path)):
        raise ConfigError(f"config: expected a path, a mapping or a Config, got {type(source).__name__}")
    p = Path(source)
    if not p.exists():
        raise ConfigError(f"{source}: no such file")
    if not p.is_file():
        raise ConfigError(f"{source}: not a file")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{source}: not UTF-8 text") from None
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read ({exc.strerror})") from None
    return load_config_text(text, source=str(source)), text


def config_text(cfg: Config) -> str:
    """YAML text of a validated config (every value explicit); it validates back to the same config."""
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)


def _mapping_text(data: dict) -> str:
    """A mapping of config sections as YAML (plain values only; a StateSpace plant becomes ``A``, ``B``)."""
    data = dict(data)
    if "system" in data:
        data["system"] = _system_from_plant(data["system"])
    try:
        return yaml.safe_dump(_plain(data), sort_keys=False)
    except yaml.YAMLError as exc:
        raise ConfigError(f"config: a value is not plain data (numbers, strings, lists, mappings): "
                          f"{str(exc).splitlines()[0]}") from None


def _plain(v: Any) -> Any:
    """numpy arrays and scalars as lists, Python numbers and strings (anything else is left for YAML to refuse)."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    if isinstance(v, np.str_):
        return str(v)
    return v


def _is_statespace(v: Any) -> bool:
    try:
        import control
    except ImportError:  # pragma: no cover - a dependency
        return False
    return isinstance(v, control.StateSpace)


def _system_from_plant(system: Any) -> Any:
    """``system`` with a ``control.StateSpace`` plant replaced by its ``A``, ``B``, ``dt`` and names."""
    if _is_statespace(system):
        system = {"plant": system}
    if not isinstance(system, dict) or "plant" not in system:
        return system
    out = dict(system)
    ss = out.pop("plant")
    if not _is_statespace(ss):
        raise ConfigError(f"system.plant: expected a control.StateSpace, got {type(ss).__name__}")
    for key in ("A", "B", "f", "g"):
        if key in out:
            raise ConfigError(f"system.{key}: give either system.plant or the matrices, not both")
    dt = ss.dt
    if dt is None or dt is False or (dt is not True and float(dt) == 0):
        raise ConfigError("system.plant: a continuous-time StateSpace; discretise it (control.c2d) or give A, B "
                          "with time: continuous and dt")
    if out.get("time", "discrete") != "discrete":
        raise ConfigError("system.time: a discrete-time plant (system.plant) needs time: discrete")
    out["A"], out["B"] = np.asarray(ss.A, float).tolist(), np.asarray(ss.B, float).tolist()
    if dt is not True and "dt" not in out:
        out["dt"] = float(dt)
    for key, labels, letter in (("states", ss.state_labels, "x"), ("inputs", ss.input_labels, "u")):
        if key not in out:
            ok = all(isinstance(n, str) and _NAME.match(n) for n in labels)
            out[key] = list(labels) if ok else [f"{letter}{i + 1}" for i in range(len(labels))]
    return out


def config_sha256(cfg: Config) -> str:
    """Hash of the validated config (canonical JSON of its values)."""
    blob = json.dumps(cfg.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def json_schema() -> dict:
    return Config.model_json_schema()
