"""The design config (YAML, DESIGN section 6): schema, loading, one-line errors.

Numbers may be written as safe expressions (``pi/6``); they are evaluated by
:mod:`deepmpc_verify.expressions`, never by ``eval``. Unknown keys are
errors, with the nearest valid key suggested. Every error is a single
:class:`ConfigError` line that names the field path; pydantic's errors are
translated by their type into that line, with what the field expects read
from the schema (:func:`_first_error`). A config path that does not exist
and is named like a shipped example gets the command that writes it
(:func:`missing_config_hint`).

Limits
------
What the schema admits is what the tool can do in bounded time and memory;
everything else is refused at validation, before any work, naming the limit.

* Numbers: every number (a literal or an evaluated expression) is finite
  with ``|v| <= MAX_MAGNITUDE`` (1e12); booleans are not numbers. An integer
  literal of more than ``MAX_INT_CHARS`` (40) characters is refused by the
  YAML loader before it is converted (no huge-int arithmetic); expressions
  compute in floats only (``10**10**10`` overflows at once and is refused).
* Integers (``steps``, ``horizon``, ``runs``, ``epochs``, layer sizes, ...)
  are integers, not booleans, strings or floats, each with an upper bound
  (the fields below); ``seed`` lies in ``[0, 2**64)``.
* Names (states, inputs) are whole identifiers (``fullmatch``: a trailing
  newline is not part of a name), not Python keywords nor names of the
  expression language; ``name`` is one line of printable text.
* YAML: plain scalars, lists and mappings only (no ``!!set``, ``!!omap``,
  ``!!pairs``, ``!!binary``, ``!!timestamp``, ``!!python/...`` or custom tags;
  dates are plain strings); a key given twice in one mapping is refused with
  both lines; so are YAML 1.1's octal (``010``) and base-60 (``1:30``) numbers; at most ``MAX_YAML_NODES`` nodes (aliases expanded); at most
  ``MAX_CONFIG_BYTES`` bytes (a file is never read past that).
* Sizes, measured on this tool (one core; a d-state chain, ``certify`` minus
  the Monte Carlo):

  ====================================== ============ ===========================================
  limit                                  value        why
  ====================================== ============ ===========================================
  states, linear prior                   20           d = 20: 20 s, 0.5 GB; d = 24: 6.4 GB (2^d corners of X)
  states, nonlinear prior                10           d = 10: 43 s, 0.7 GB; d = 12 fails in the proof, d = 16 > 5 min, 3.5 GB
  inputs                                 8            d = m = 8: 75 s; m = 12 > 5 min (2^m corners of U)
  ``mpc.horizon`` N; N m + d             250; 256     N m + d = 251: 10 s, 0.55 GB; 502: 66 s, 3.1 GB
  ``mpc.governor.horizon`` N_g; N_g(d+m) 2000; 6000   N_g (d + m) = 6000: 23 s, 0.3 GB
  hidden layer width; neurons; layers    64; 100; 8   LipSDP: 99 neurons 70 s, 1.5 GB; 131: 225 s, 4.1 GB
  ``network.epochs``                     200000       and per training: epochs ceil(p0 / batch) <= 2e5 SGD steps
                                                      (about 80 s), epochs p0 <= 1e7 samples
  SGD steps of the whole Monte Carlo     3e7          deterministic trainer: about 30 min on one core (numpy path
                                                      of tiny networks, about 60 us a step; torch is slower)
  ``buffer.p_max``, ``batch_size``       10000
  ``simulation.steps``, ``runs``         100000 each  and steps x runs x controllers <= 1e7 closed-loop steps
  ``realtime_factor``                    [1e-3, 1e6]  and the pace dt / factor <= 60 s per step, a day in all
  ``system.dt``                          [1e-6, 1e6]
  ``uncertainty.scale``                  (0, 1e6]     multiplies h, its bounds and W_bar (``frontier``)
  ====================================== ============ ===========================================

:func:`work_estimate` gives these sizes of a config.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
import re
import shlex
import stat
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, Literal, Union, get_args

import numpy as np
import yaml
from pydantic import (BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, WithJsonSchema, field_validator,
                      model_serializer, model_validator)
from pydantic_core import PydanticKnownError

from .expressions import CONSTANTS, FUNCTIONS, IDENTIFIER, ExpressionError, evaluate_number, is_identifier, parse

MAX_CONFIG_BYTES = 1_000_000
MAX_YAML_NODES = 100_000
#: An integer literal in the YAML longer than this is refused before it is converted (2**64 has 20 digits).
MAX_INT_CHARS = 40

#: Every number of a config is finite with ``|v| <= MAX_MAGNITUDE``.
MAX_MAGNITUDE = 1e12
#: ``seed`` lies in ``[0, SEED_LIMIT)`` (numpy's SeedSequence takes any such int).
SEED_LIMIT = 2**64
MAX_LINEAR_STATES = 20
MAX_NONLINEAR_STATES = 10
MAX_INPUTS = 8
MAX_HORIZON = 250
#: ``N m + d``: the order of the proof's largest matrices (the condensed MPC).
MAX_MPC_SIZE = 256
MAX_GOVERNOR_HORIZON = 2000
#: ``N_g (d + m)``: the variables of the governor's QP.
MAX_GOVERNOR_SIZE = 6000
MAX_LAYER_WIDTH = 64
MAX_HIDDEN_LAYERS = 8
#: Hidden neurons of one network in total (LipSDP's matrix has d + this order).
MAX_NEURONS = 256
MAX_EPOCHS = 200_000
MAX_BUFFER = 10_000
MAX_STEPS = 100_000
MAX_RUNS = 100_000
#: SGD steps (mini-batches) of one training, and samples it processes.
MAX_SGD_STEPS_PER_TRAINING = 200_000
MAX_SAMPLES_PER_TRAINING = 10_000_000
#: SGD steps over all trainings of the Monte Carlo with the deterministic trainer (the loop waits for each;
#: the background trainer trains while the loop runs and skips an instant that finds it busy).
MAX_SGD_STEPS = 30_000_000
#: Closed-loop steps of the Monte Carlo: steps x runs x controllers.
MAX_SIMULATED_STEPS = 10_000_000
REALTIME_FACTOR_RANGE = (1e-3, 1e6)
#: Pacing sleeps dt / realtime_factor per step: at most this many seconds, and MAX_PACED_S over the Monte Carlo.
MAX_PACE_S = 60.0
MAX_PACED_S = 86_400.0
DT_RANGE = (1e-6, 1e6)
MAX_NAME_LENGTH = 200
#: ``uncertainty.scale`` lies in ``(0, MAX_SCALE]``.
MAX_SCALE = 1e6
#: The projection radii the adaptive law accepts (``controller/adaptive.py``: its rounding margin is proven there),
#: for ``adaptive.W_bar`` and for it times ``uncertainty.scale``.
W_BAR_RANGE = (2.0 ** -300, 2.0 ** 300)


def one_line(text: str) -> str:
    """``text`` as one printable line: control characters and line separators escaped (``\\n``, ``\\x1b``)."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)


def _count(n: int, one: str, many: str | None = None) -> str:
    """``1 entry``, ``2 entries``: a count with its noun in the right number."""
    return f"{n} {one if n == 1 else (many or one + 's')}"


class ConfigError(ValueError):
    """A bad config or argument: one line naming the field and what is wrong.

    The message is made one line here, for every raiser: user text echoed
    into it (a key, a name, a path) cannot start a second line on stderr.
    """

    def __init__(self, message: object = "", *args: object) -> None:
        super().__init__(one_line(str(message)), *args)


# --------------------------------------------------------------------------- field types


def _out_of_range(v: float | int) -> str:
    shown = f"{v:.6g}" if isinstance(v, float) else (str(v) if len(str(v)) <= 24 else f"an integer of {len(str(abs(v)))} digits")
    return f"{shown} is out of range: numbers must be finite with |v| <= {MAX_MAGNITUDE:g}"


def _number(v: Any) -> float:
    if isinstance(v, bool) or v is None or isinstance(v, (list, tuple, dict)):
        # A value of the wrong type: pydantic's float_type, which the error translator words (expected a number, ...).
        raise PydanticKnownError("float_type")
    if isinstance(v, int):
        if abs(v) > MAX_MAGNITUDE:  # compared as ints: no float() of a huge int
            raise ValueError(_out_of_range(v))
        return float(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError("must be a finite number")
    elif isinstance(v, str):
        try:
            v = evaluate_number(v)
        except ExpressionError as exc:
            raise ValueError(str(exc)) from None
    else:
        raise PydanticKnownError("float_type")
    if abs(v) > MAX_MAGNITUDE:
        raise ValueError(_out_of_range(v))
    return v


def _integer(v: Any) -> int:
    """Integers only: not booleans (``steps: true`` is not 1), strings or floats (pydantic's int_type otherwise)."""
    if isinstance(v, bool) or not isinstance(v, int):
        raise PydanticKnownError("int_type")
    return v


Num = Annotated[float, BeforeValidator(_number), WithJsonSchema({
    "anyOf": [{"type": "number", "minimum": -MAX_MAGNITUDE, "maximum": MAX_MAGNITUDE}, {"type": "string"}],
    "description": f"A finite number with |v| <= {MAX_MAGNITUDE:g}, or a constant expression of one (pi/6).",
})]
Int = Annotated[int, BeforeValidator(_integer)]
Vector = list[Num]
Matrix = list[list[Num]]
#: A state or input name: a whole identifier (checked with ``fullmatch``, by :func:`is_identifier`).
_NAME = IDENTIFIER
#: Names of the expression language: not state names (``e`` would shadow Euler's number).
_RESERVED = frozenset(CONSTANTS) | frozenset(FUNCTIONS)


def _valid_name(name: Any, reserved: bool = False) -> bool:
    """A whole identifier, not a Python keyword (and, with ``reserved``, not a name of the expression language)."""
    return is_identifier(name) and not (reserved and name in _RESERVED)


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


def _weight(v: Any, n: int, what: str, per: str = "state") -> np.ndarray:
    """``Q``/``R`` as a matrix, or a list (its diagonal, one entry ``per`` state or input), or a scalar (times I)."""
    M = _as_array(v, what)
    if M.ndim == 0:
        M = float(M) * np.eye(n)
    elif M.ndim == 1:
        if M.size != n:
            raise ValueError(f"{what}: as a diagonal needs {_count(n, 'entry', 'entries')} (one per {per}), got {M.size}")
        M = np.diag(M)
    elif M.shape != (n, n):
        raise ValueError(f"{what}: must be {n} x {n}, got shape {'x'.join(map(str, M.shape))}")
    return M


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


def _doc(meaning: str, default: str | None = None, unit: str | None = None) -> str:
    """A field's description in the JSON Schema: what it means, then ``Unit: ...`` and ``Default: ...`` (or ``Required.``).

    :func:`schema_table` splits it back into the columns of docs/CONFIG.md; every key
    of the schema has one (``tests/deepmpc_verify/test_config.py`` walks the schema).
    """
    text = meaning.rstrip()
    if not text.endswith("."):
        text += "."
    if unit:
        text += f" Unit: {unit}."
    text += f" Default: {default}." if default is not None else " Required."
    return text


# --------------------------------------------------------------------------- sections


Expr = Annotated[str, BeforeValidator(lambda v: str(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)]


class System(Strict):
    """The known part of the plant, x+ = f(x) + g(x) (u + h(x)): linear (A, B) or expressions (f, g).

    With ``time: continuous`` the model is ``dx/dt = f(x) + g(x) u`` and is
    discretised by forward Euler with step ``dt`` (``x+ = x + dt f(x) +
    dt g(x) u``), which keeps it control-affine.
    """

    dt: Num | None = Field(None, description=_doc(
        f"Sampling time, in [{DT_RANGE[0]:g}, {DT_RANGE[1]:g}]: the Euler step of a continuous-time model, the time "
        "axis of the figures and the pace of simulation.realtime_factor", "none (required with time: continuous; "
        "the figures then count steps)", "s"))
    time: Literal["discrete", "continuous"] = Field("discrete", description=_doc(
        "discrete: A, B (or f, g) give x+ directly; continuous: they give dx/dt, discretised by forward Euler with "
        "step dt", "discrete"))
    states: list[str] = Field(description=_doc(
        f"State names: identifiers, distinct, not names of the expression language (pi, e, sin, ...); their number d "
        f"is the state dimension, at most {MAX_LINEAR_STATES} ({MAX_NONLINEAR_STATES} for a nonlinear prior)"))
    inputs: list[str] = Field(description=_doc(
        f"Input names: identifiers, distinct; their number m is the input dimension, at most {MAX_INPUTS}"))
    A: Matrix | None = Field(None, description=_doc(
        "d x d state matrix of a linear prior f(x) = A x (give A and B, or f and g)", "none (a nonlinear prior)"))
    B: Matrix | None = Field(None, description=_doc(
        "d x m input matrix of a linear prior, g(x) = B, of full column rank m", "none (a nonlinear prior)"))
    f: list[Expr] | None = Field(None, description=_doc(
        "d expressions of the state names: the nonlinear prior f(x); f(0) = 0 exactly, continuous on X",
        "none (a linear prior)"), max_length=MAX_LINEAR_STATES)
    g: list[list[Expr]] | None = Field(None, description=_doc(
        "d rows of m expressions of the state names: g(x), continuous and of full column rank on X",
        "none (a linear prior)"), max_length=MAX_LINEAR_STATES)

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

    @field_validator("dt")
    @classmethod
    def _dt(cls, v):
        if v is not None and not DT_RANGE[0] <= v <= DT_RANGE[1]:
            raise ValueError(f"must lie in [{DT_RANGE[0]:g}, {DT_RANGE[1]:g}] seconds, got {v:g}")
        return v

    @field_validator("states", "inputs")
    @classmethod
    def _names(cls, v: list[str], info) -> list[str]:
        if not v:
            raise ValueError("must list at least one name")
        limit = MAX_LINEAR_STATES if info.field_name == "states" else MAX_INPUTS
        if len(v) > limit:
            more = f" ({MAX_NONLINEAR_STATES} with a nonlinear prior)" if info.field_name == "states" else ""
            raise ValueError(f"at most {limit} {info.field_name}{more}, got {len(v)}")
        for name in v:
            if not _valid_name(name):
                raise ValueError(f"{name!r} is not a valid name (letters, digits, _; starting with a letter; "
                                 "not a Python keyword)")
            if info.field_name == "states" and name in _RESERVED:
                raise ValueError(f"{name!r} is a name of the expression language (a constant or a function), "
                                 "not a state name")
        if len(set(v)) != len(v):
            raise ValueError("names must be distinct")
        return v


class Constraints(Strict):
    """The state box X = {x_min <= x <= x_max} and the input box U = {|u_i| <= u_max_i}."""

    x_min: Vector = Field(description=_doc("Lower bound of each state in X, one per state, below 0 (X contains the origin) and below x_max",
                                           unit="the state's own"))
    x_max: Vector = Field(description=_doc("Upper bound of each state in X, one per state, above 0", unit="the state's own"))
    u_max: Num | Vector = Field(description=_doc("Input bound, positive: one value for every input or one per input; "
                                                 "U = {|u_i| <= u_max_i}", unit="the input's own"))


class WingRockModel(Strict):
    """The paper's Section 4 uncertainty (2 states, 1 input): h(x_t) = v_t V0^T sat(varsigma'(x_t)) + omega_t."""

    kind: Literal["wing_rock_paper"] = Field(description=_doc(
        "wing_rock_paper: the paper's Section 4 model, h(x_t) = v_t V0^T sat([1, x1, x2, |x1| x2, |x2| x2, x1^3]) "
        "+ omega_t (2 states, 1 input)"))
    V0: Vector = Field(description=_doc("The 6 coefficients V0 of the basis [1, x1, x2, |x1| x2, |x2| x2, x1^3]",
                                        unit="the input's"))
    amplitude: Num = Field(4.0, description=_doc(
        "v_t on even switch periods (0 on odd ones): the size of the deterministic part", "4", "1 (a factor)"))
    switch_period: Int = Field(50, ge=1, le=MAX_STEPS, description=_doc(
        "Steps between switches of v_t between amplitude and 0", "50", "steps"))
    noise_bound: Num = Field(0.1523, ge=0, description=_doc(
        "Bound omega_bar of the truncated normal noise omega_t, |omega_t| <= omega_bar", "0.1523", "the input's"))
    saturation: Num = Field(0.1523 / 5, gt=0, description=_doc(
        "Threshold of the saturation sat of each basis term (the paper's omega_bar / 5)", "0.03046 (0.1523/5)",
        "the basis term's"))
    noise_std: Num | None = Field(None, ge=0, description=_doc(
        "Standard deviation of the noise before truncation to [-noise_bound, noise_bound]", "noise_bound / 3",
        "the input's"))

    @field_validator("V0")
    @classmethod
    def _six(cls, v):
        if len(v) != 6:
            raise ValueError(f"needs 6 coefficients, got {len(v)}")
        return v


class ExpressionModel(Strict):
    """``h_i(x) = expression_i + noise``, expressions of the state names."""

    kind: Literal["expression"] = Field(description=_doc(
        "expression: h_i(x) = the i-th expression of h + omega_i, bounded noise omega_i"))
    h: list[str | Num] = Field(max_length=MAX_INPUTS, description=_doc(
        "m expressions of the state names (or numbers), one per input: real and finite on X; seen by the simulator "
        "only", unit="the input's"))
    noise_bound: Num = Field(0.0, ge=0, description=_doc(
        "Bound of the truncated normal noise, |omega_i| <= noise_bound", "0 (no noise)", "the input's"))
    noise_std: Num | None = Field(None, ge=0, description=_doc(
        "Standard deviation of the noise before truncation to [-noise_bound, noise_bound]", "noise_bound / 3",
        "the input's"))


class Uncertainty(Strict):
    """The matched uncertainty ``h``: its model, the bound on ``sup |h|`` the certificate uses, and a scale.

    ``scale`` s multiplies the whole uncertainty: the simulated ``h`` (its
    deterministic part and its noise, hence the noise bound and deviation),
    the stated ``bound`` when it is a number, the computed sound bound of
    ``bound: auto`` (rounded up) and ``adaptive.W_bar`` (the adaptive input
    must cancel an ``h`` s times as large). ``deepmpc-verify frontier``
    searches the largest s each condition is certified at. Left out, it is 1
    and the config (and its hash) is exactly what it was without the key.
    """

    bound: Literal["auto"] | Num | Vector = Field("auto", description=_doc(
        "sup |h_i(x)| over X that the certificate uses: auto (proven from the model over X: interval arithmetic for "
        "an expression, the model's own bound for wing_rock_paper), or a number or one per input, which is then an "
        "assumption, not a proof, and is labelled so", "auto", "the input's"))
    model: Annotated[Union[WingRockModel, ExpressionModel], Field(discriminator="kind")] = Field(
        description=_doc("The true h, seen by the simulator only (the controller learns it); kind selects the model"))
    scale: Num = Field(1.0, description=_doc(
        f"Multiplies h (with its noise), a stated bound and adaptive.W_bar together; 0 < scale <= {MAX_SCALE:g}; "
        "deepmpc-verify frontier searches the largest certified one", "1 (then left out of the config's hash)",
        "1 (a factor)"), json_schema_extra={"exclusiveMinimum": 0, "maximum": MAX_SCALE})

    @field_validator("scale")
    @classmethod
    def _scale(cls, v: float) -> float:
        if not 0.0 < v <= MAX_SCALE:
            raise ValueError(f"must satisfy 0 < scale <= {MAX_SCALE:g}, got {v:g}")
        return v

    @model_serializer(mode="wrap")
    def _dump(self, handler) -> dict:
        # A scale that was not written is not part of the config: its text and hash stay as without the key.
        data = handler(self)
        if "scale" not in self.model_fields_set and isinstance(data, dict):
            data.pop("scale", None)
        return data


class Governor(Strict):
    """The reference governor: the reference trajectory from x0 to the origin that the tracking MPC follows."""

    horizon: Int | None = Field(None, ge=1, le=MAX_GOVERNOR_HORIZON, description=_doc(
        f"Governor horizon N_g, ending at x_N = 0 (a long one is needed from far away); N_g (d + m) <= "
        f"{MAX_GOVERNOR_SIZE}", "mpc.horizon", "steps"))
    Q: Num | Vector | Matrix | None = Field(None, description=_doc(
        "State weight of the governor's cost: a d x d matrix, its diagonal, or a scalar times I", "mpc.Q"))
    R: Num | Vector | Matrix | None = Field(None, description=_doc(
        "Input weight of the governor's cost: an m x m matrix, its diagonal, or a scalar times I", "mpc.R"))


class Margins(Strict):
    """Stated constraint margins instead of a derived tube (an assumption: nothing proves they suffice)."""

    x_margin: Vector = Field(description=_doc("Margin subtracted from each side of X, one per state",
                                              unit="the state's own"))
    u_margin: Vector = Field(description=_doc("Margin subtracted from u_max, one per input", unit="the input's own"))


class MPC(Strict):
    """The tracking MPC: horizon, weights, terminal ingredients, tube and QP solver."""

    horizon: Int = Field(ge=1, le=MAX_HORIZON, description=_doc(
        f"MPC horizon N; N m + d <= {MAX_MPC_SIZE}", unit="steps"))
    Q: Num | Vector | Matrix = Field(description=_doc(
        "State weight: a d x d symmetric positive semi-definite matrix, its diagonal, or a scalar times I; "
        "(Q^(1/2), A) detectable"))
    R: Num | Vector | Matrix = Field(description=_doc(
        "Input weight: an m x m symmetric positive definite matrix, its diagonal, or a scalar times I"))
    terminal: Literal["dare", "lmi"] = Field("dare", description=_doc(
        "Terminal cost and set: dare (discrete Riccati equation, Q_f = (1 + 1e-6) P) or lmi (the largest-volume "
        "ellipsoidal terminal set, an SDP; linear priors only)", "dare"))
    governor: Governor = Field(Governor(), description=_doc("The reference governor's horizon and weights",
                                                            "every key at its default"))
    tightening: Literal["rpi", "none"] | Margins = Field("rpi", description=_doc(
        "Constraint tightening for the tube: rpi (derived from an outer approximation of the minimal robust "
        "positively invariant set), none, or stated margins {x_margin, u_margin}", "rpi"))
    disturbance_set: Literal["matched", "ball"] = Field("matched", description=_doc(
        "Set of the disturbance the tube is built for: matched ({B v : |v_i| <= bound_i}, sound for a constant g) "
        "or ball (the paper's Euclidean ball W')", "matched"))
    solver: Literal["daqp", "osqp"] = Field("daqp", description=_doc(
        "QP solver of the tracking MPC (osqp is the fallback when it fails)", "daqp"))
    rpi_eps: Num = Field(1e-3, gt=0, description=_doc(
        "Accuracy epsilon of the outer approximation of the minimal RPI set", "0.001", "1 (relative)"))


class Adaptive(Strict):
    """The adaptive law of the output layer: u^a = -W^T phi(x), W projected on |W_i| <= W_bar_i."""

    theta: Num = Field(description=_doc("Learning rate of the adaptive law, 0 < theta < 1", unit="1"))
    W_bar: Num | Vector = Field(description=_doc(
        "Projection radius W_bar_i of each column of the output weights: one value for every input or one per "
        "input, positive; times uncertainty.scale", unit="the input's"))

    @field_validator("theta")
    @classmethod
    def _theta(cls, v):
        if not 0.0 < v < 1.0:
            raise ValueError(f"must satisfy 0 < theta < 1, got {v}")
        return v


class Buffer(Strict):
    """The experience buffer the hidden layers are trained from."""

    p_max: Int = Field(100, ge=1, le=MAX_BUFFER, description=_doc("Capacity of the buffer", "100", "samples"))
    p0: Int = Field(50, ge=1, le=MAX_BUFFER, description=_doc(
        "Samples drawn from the buffer for one training, at most p_max", "50", "samples"))
    selection: Literal["svd", "fifo"] = Field("svd", description=_doc(
        "Which sample a full buffer drops: svd (keep a new one only if it raises the smallest singular value of the "
        "data matrix) or fifo (the oldest)", "svd"))
    svd_on: Literal["pair", "label"] = Field("pair", description=_doc(
        "The data vector of the svd selection: pair ([x; u^a]) or label (u^a, the paper's literal reading)", "pair"))

    @model_validator(mode="after")
    def _sizes(self):
        if self.p0 > self.p_max:
            raise ValueError(f"p0 = {self.p0} exceeds p_max = {self.p_max}")
        return self


LayerSize = Annotated[Int, Field(ge=1, le=MAX_LAYER_WIDTH),
                      WithJsonSchema({"type": "integer", "minimum": 1, "maximum": MAX_LAYER_WIDTH})]
#: The input size, then at most MAX_HIDDEN_LAYERS hidden layers (checked by Network).
Layers = list[LayerSize]
Activations = Annotated[list[str], Field(max_length=MAX_HIDDEN_LAYERS)]
#: ``network.batch_size`` (or null); its range in the JSON Schema as ``minimum``/``maximum``, not pydantic's ``ge``/``le``.
BatchSize = Annotated[Int, Field(ge=1, le=MAX_BUFFER), WithJsonSchema({"type": "integer", "minimum": 1, "maximum": MAX_BUFFER})]


#: ``network.shallow_layers`` left out: the number of states, then one hidden layer of this many neurons.
SHALLOW_WIDTH = 3


class Network(Strict):
    """The deep (and shallow) network: hidden layers retrained from the buffer, output layer adapted online."""

    layers: Layers = Field(description=_doc(
        f"The deep network: the input size, which must be the number of states d, then the hidden widths (at most "
        f"{MAX_HIDDEN_LAYERS} hidden layers of at most {MAX_LAYER_WIDTH}, {MAX_NEURONS} neurons in all)",
        unit="neurons"))
    activations: Activations = Field(description=_doc(
        "One activation per hidden layer of layers (relu, tanh, sigmoid, ...); the last one bounded (tanh or "
        "sigmoid)"))
    shallow_layers: Layers | None = Field(None, description=_doc(
        "The shallow network's layers, as layers: the input size d, then the hidden widths",
        f"[d, {SHALLOW_WIDTH}] (the number of states, then one hidden layer of {SHALLOW_WIDTH})", "neurons"))
    shallow_activations: Activations = Field(["tanh"], description=_doc(
        "One activation per hidden layer of shallow_layers, the last one bounded", "[tanh]"))
    lr: Num = Field(0.01, gt=0, description=_doc("SGD learning rate of the hidden-layer training", "0.01", "1"))
    momentum: Num = Field(0.9, ge=0, lt=1, description=_doc("SGD momentum, 0 <= momentum < 1", "0.9", "1"))
    epochs: Int = Field(200, ge=1, le=MAX_EPOCHS, description=_doc(
        "Passes over the p0 samples of one training, at most (it stops early when the held-out loss has not "
        "improved for 50 passes)", "200", "passes"))
    batch_size: BatchSize | None = Field(10, description=_doc(
        "Mini-batch size of the stochastic gradient descent (null: the full batch of p0 samples, one step a pass)",
        "10", "samples"))
    buffer: Buffer = Field(Buffer(), description=_doc("The experience buffer", "every key at its default"))
    retrain_every: Int = Field(50, ge=1, le=MAX_STEPS, description=_doc(
        "Steps between the starts of two trainings of the hidden layers", "50", "steps"))
    training_delay: Int = Field(10, ge=0, le=MAX_STEPS, description=_doc(
        "Steps after its start at which a training's new hidden layers are applied", "10", "steps"))
    trainer: Literal["deterministic", "background"] = Field("deterministic", description=_doc(
        "deterministic (the loop waits for each training: reproducible) or background (a separate process trains "
        "while the loop runs, paced in real time)", "deterministic"))
    labels: Literal["adaptive", "measured"] = Field("adaptive", description=_doc(
        "Training labels: adaptive (u^a_t, as the paper) or measured (-h(x_t) as measured)", "adaptive"))

    @field_validator("layers", "shallow_layers")
    @classmethod
    def _depth(cls, v: list[int] | None) -> list[int] | None:
        if v is not None and len(v) > MAX_HIDDEN_LAYERS + 1:
            raise ValueError(f"at most {MAX_HIDDEN_LAYERS} hidden layers (after the input size), got {len(v) - 1}")
        return v


Controller = Literal["tube", "shallow", "deep", "deep_frozen"]
#: The controller names, in the order of their random streams (deepmpc_verify.build.network_stream).
CONTROLLERS: tuple[str, ...] = get_args(Controller)
#: Episodes of one run at most (simulation.episodes).
MAX_EPISODES = 1000


class Simulation(Strict):
    """The closed-loop runs: where they start, how long, which controllers."""

    x0: Vector = Field(description=_doc("Initial state of run 0 (and of every run with monte_carlo.initial_state x0), "
                                        "one per state, inside X", unit="the state's own"))
    steps: Int = Field(ge=1, le=MAX_STEPS, description=_doc("Steps of one run", unit="steps"))
    controllers: list[Controller] = Field(["tube", "shallow", "deep"], description=_doc(
        "Controllers simulated, at least one, each at most once: tube (tube MPC), shallow and deep (learning MPC "
        "with the shallow or the deep network), deep_frozen (deep MPC whose hidden layers are never retrained: "
        "the random initial features of deep, for the ablation)", "[tube, shallow, deep]"))
    episodes: Int = Field(1, ge=1, le=MAX_EPISODES, description=_doc(
        "Episodes of one run: each starts again at the run's initial state with the same reference and fresh "
        "noise, the controller keeping what it learned (network, adaptive weights, buffer); the claims, the "
        "figures and the statistics are about the last episode, the tracking error is also given per episode",
        "1", "episodes"))
    realtime_factor: Num | None = Field(None, description=_doc(
        "Pace the loop at dt / realtime_factor seconds per step (the plant's real time for 1), "
        f"in [{REALTIME_FACTOR_RANGE[0]:g}, {REALTIME_FACTOR_RANGE[1]:g}] and at most {MAX_PACE_S:g} s per step",
        "1 with the background trainer (it trains while the loop runs), none (not paced) otherwise", "1 (a factor)"))

    @field_validator("controllers")
    @classmethod
    def _distinct(cls, v):
        if not v:
            raise ValueError("must list at least one controller (tube, shallow, deep, deep_frozen)")
        if len(set(v)) != len(v):
            raise ValueError("controllers must be distinct")
        return v

    @field_validator("realtime_factor")
    @classmethod
    def _factor(cls, v):
        lo, hi = REALTIME_FACTOR_RANGE
        if v is not None and not lo <= v <= hi:
            raise ValueError(f"must lie in [{lo:g}, {hi:g}], got {v:g}")
        return v


class MonteCarlo(Strict):
    """The Monte Carlo runs of certify and simulate."""

    runs: Int = Field(20, ge=1, le=MAX_RUNS, description=_doc(
        "Runs per controller (--runs overrides it)", "20", "runs"))
    initial_state: Literal["x0", "X_r", "tube"] = Field("x0", description=_doc(
        "Run 0 starts at simulation.x0; later runs at x0 (x0), at a state drawn uniformly from the governors' sets "
        "(X_r), or drawn from the invariant tube X_c(0) of the certified controller (tube)", "x0"))


class Config(Strict):
    """A Deep MPC design: the config of deepmpc-verify (README, section "The config"; `deepmpc-verify example NAME`).

    Every number is finite with |v| <= 1e12 and may be written as a safe expression (pi/6); integers are integers
    (not booleans); the sizes are bounded by what the tool can do (the limits of each field, and the table of
    limits in the docstring of the module deepmpc_verify.config). Unknown keys are errors.
    """

    name: str = Field("design", max_length=MAX_NAME_LENGTH, description=_doc(
        f"Name of the design in the report and the tables: one line of printable text, at most {MAX_NAME_LENGTH} "
        "characters", "design"))
    seed: Int = Field(0, description=_doc("Seed of every random draw (noise, initial states, trainings), in "
                                          "[0, 2**64)", "0"),
                      json_schema_extra={"minimum": 0, "exclusiveMaximum": SEED_LIMIT})
    system: System = Field(description=_doc("The plant's known part (the prior)"))
    constraints: Constraints = Field(description=_doc("The state and input constraints X and U"))
    uncertainty: Uncertainty = Field(description=_doc("The matched uncertainty h"))
    mpc: MPC = Field(description=_doc("The tracking MPC and its reference governor"))
    adaptive: Adaptive = Field(description=_doc("The adaptive law of the network's output layer"))
    network: Network = Field(description=_doc("The networks and their training"))
    simulation: Simulation = Field(description=_doc("The closed-loop runs"))
    monte_carlo: MonteCarlo = Field(MonteCarlo(), description=_doc("The Monte Carlo runs", "every key at its default"))

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not v.isprintable():
            ch = next(c for c in v if not c.isprintable())
            raise ValueError(f"must be one line of printable text, but holds {ch!r}")
        return v

    @field_validator("seed")
    @classmethod
    def _seed(cls, v: int) -> int:
        if not 0 <= v < SEED_LIMIT:
            raise ValueError(f"must satisfy 0 <= seed < 2**64, got {v}")
        return v

    @model_validator(mode="after")
    def _cross(self) -> "Config":
        d, m = len(self.system.states), len(self.system.inputs)
        if self.network.shallow_layers is None:
            # The default follows the plant: the input size is the number of states (written out in config_text).
            net = self.network.model_copy(update={"shallow_layers": [d, SHALLOW_WIDTH]})
            object.__setattr__(self, "network", net)
        _check_len(self.constraints.x_min, d, "constraints.x_min", "state")
        _check_len(self.constraints.x_max, d, "constraints.x_max", "state")
        _check_len(self.simulation.x0, d, "simulation.x0", "state")
        if isinstance(self.constraints.u_max, list):
            _check_len(self.constraints.u_max, m, "constraints.u_max", "input")
        if isinstance(self.adaptive.W_bar, list):
            _check_len(self.adaptive.W_bar, m, "adaptive.W_bar", "input")
        return self


def _check_len(v: list, n: int, path: str, per: str) -> None:
    """``path: needs 2 entries (one per state), got 3``."""
    if len(v) != n:
        raise ValueError(f"{path}: needs {_count(n, 'entry', 'entries')} (one per {per}), got {len(v)}")


# --------------------------------------------------------------------------- numeric view


class Design:
    """The config as numpy arrays, with the defaults resolved.

    Attributes are the mathematical objects of DESIGN section 3: ``A``,
    ``B``, ``Q``, ``R``, ``x_min``, ``x_max``, ``u_max`` (m,), ``W_bar`` (m,),
    governor weights and horizon, ``x0``. ``W_bar`` is the config's times
    ``scale`` (``uncertainty.scale``), as are ``noise_bound`` and ``noise_std``.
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
        self.R = _weight(cfg.mpc.R, self.m, "mpc.R", "input")
        gov = cfg.mpc.governor
        self.Q_gov = self.Q if gov.Q is None else _weight(gov.Q, self.d, "mpc.governor.Q")
        self.R_gov = self.R if gov.R is None else _weight(gov.R, self.m, "mpc.governor.R", "input")
        self.N = cfg.mpc.horizon
        self.N_gov = gov.horizon or cfg.mpc.horizon
        #: ``uncertainty.scale``: it multiplies ``h`` (:func:`deepmpc_verify.build.make_uncertainty`), its bound and W_bar.
        self.scale = float(cfg.uncertainty.scale)
        W_bar = np.broadcast_to(np.asarray(cfg.adaptive.W_bar, float), (self.m,)).copy()
        #: The projection radii W_bar_i the design and the adaptive law use: the config's, times ``scale``.
        self.W_bar = W_bar if self.scale == 1.0 else self.scale * W_bar
        model = cfg.uncertainty.model
        #: The bound and deviation of the simulated noise (the model's, times ``scale``).
        self.noise_bound = self.scale * model.noise_bound
        self.noise_std = self.scale * (model.noise_std if model.noise_std is not None else model.noise_bound / 3)
        self.theta = cfg.adaptive.theta
        self.x0 = np.asarray(cfg.simulation.x0, float)
        self.dt = s.dt


def nonlinear_model(cfg: Config):
    """``(f, g)`` as checked expressions of the discrete-time prior (Euler for continuous time)."""
    from .expressions import Bin, Const, StateFunction, Var, parse

    s = cfg.system
    d, m = len(s.states), len(s.inputs)
    if len(s.f) != d:
        raise ConfigError(f"system.f: needs {_count(d, 'expression')} (one per state), got {len(s.f)}")
    if len(s.g) != d or any(len(row) != m for row in s.g):
        bad = next((i for i, row in enumerate(s.g) if len(row) != m), None)
        where = (f"system.g[{bad}]: needs {_count(m, 'expression')} (one per input)" if bad is not None
                 else f"system.g: needs {_count(d, 'row')} (one per state)")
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
    """Every expression real, finite and within ``MAX_MAGNITUDE`` on X; f and g also continuous.

    Proven by interval arithmetic over cells of X
    (:func:`deepmpc_verify.expressions.expression_problems`); the first
    problem found is the error, naming the field.  ``h`` may be
    discontinuous (Coulomb friction), but must be real and finite on X: its
    bound over X is part of the certificate and the simulator evaluates it.
    So an ``h`` that is NaN everywhere (``asin(2)``) or singular inside X
    (``theta**-1``, ``1/omega``, ``log(theta)`` with 0 in X) is refused here,
    before any design or simulation.  f and g need continuity for their
    Lipschitz bounds.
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
        problems = expression_problems(node, states, x_min, x_max, need_continuous=continuous,
                                       max_magnitude=MAX_MAGNITUDE)
        if problems:
            raise ConfigError(f"{path}: {problems[0]}")


def work_estimate(cfg: Config) -> dict[str, int | float | None]:
    """The sizes of a config that bound the tool's time and memory (each has a budget, module docstring).

    ``states``, ``inputs``; ``mpc_size`` ``N m + d`` (order of the proof's
    largest matrices); ``governor_size`` ``N_g (d + m)`` (variables of the
    governor's QP); ``neurons`` and ``shallow_neurons`` (hidden, in all);
    ``sgd_steps_per_training`` ``epochs ceil(p0 / batch)`` and
    ``samples_per_training`` ``epochs p0``; ``trainings_per_run`` (at most
    ``episodes ((steps - 1) // retrain_every)``) and ``sgd_steps`` over the
    Monte Carlo (the controllers that train, deterministic trainer; None for
    the background one, which skips an instant that finds it busy);
    ``simulated_steps`` ``steps episodes runs controllers``; ``pace_s``, the
    seconds slept per step (None: not paced).
    """
    d, m = len(cfg.system.states), len(cfg.system.inputs)
    N = cfg.mpc.horizon
    N_g = cfg.mpc.governor.horizon or N
    net, sim = cfg.network, cfg.simulation
    p0 = net.buffer.p0
    batch = min(net.batch_size or p0, p0)
    sgd_per_training = net.epochs * -(-p0 // batch)
    training = [c for c in sim.controllers if c in ("shallow", "deep")]
    trainings = sim.episodes * max(0, (sim.steps - 1) // net.retrain_every)
    factor = sim.realtime_factor if sim.realtime_factor is not None else (1.0 if net.trainer == "background" else None)
    return {
        "states": d,
        "inputs": m,
        "mpc_size": N * m + d,
        "governor_size": N_g * (d + m),
        "neurons": sum(net.layers[1:]),
        "shallow_neurons": sum(net.shallow_layers[1:]),
        "sgd_steps_per_training": sgd_per_training,
        "samples_per_training": net.epochs * p0,
        "trainings_per_run": trainings,
        "sgd_steps": cfg.monte_carlo.runs * len(training) * trainings * sgd_per_training
        if net.trainer == "deterministic" else None,
        "simulated_steps": sim.steps * sim.episodes * cfg.monte_carlo.runs * len(sim.controllers),
        "pace_s": None if factor is None else (cfg.system.dt or 0.05) / factor,
    }


#: The most local worker processes (``--workers``, ``workers=``).
MAX_WORKERS = 256


def check_workers(workers: int | None, option: str = "workers") -> None:
    """Refuse a number of workers (``--workers``, ``certify(workers=...)``) that is not an integer from 1 to
    :data:`MAX_WORKERS`; None (the default: the cores) passes."""
    if workers is None:
        return
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= MAX_WORKERS:
        raise ConfigError(f"{option}: must be an integer from 1 to {MAX_WORKERS}, got {workers!r}")


def check_controllers(names, option: str = "controllers") -> list[str] | None:
    """The controllers asked for (``--controllers``, ``design(config, controllers)``), checked: names from
    :data:`CONTROLLERS`, at least one; duplicates dropped. None passes (the config's own list)."""
    if names is None:
        return None
    if isinstance(names, str) or not all(isinstance(n, str) for n in names):
        raise ConfigError(f"{option}: expected a list of names from {', '.join(CONTROLLERS)}, got {names!r}")
    bad = [n for n in names if n not in CONTROLLERS]
    if bad or not names:
        raise ConfigError(f"{option}: unknown controller(s) {bad or list(names)!r}; choose from {', '.join(CONTROLLERS)}")
    return list(dict.fromkeys(names))


def check_runs(cfg: Config, runs: int | None) -> None:
    """Refuse ``runs`` Monte Carlo runs (``--runs``, ``certify(runs=...)``) past the work budgets of the config."""
    if runs is None:
        return
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= MAX_RUNS:
        raise ConfigError(f"runs: must be an integer from 1 to {MAX_RUNS}, got {runs!r}")
    more = cfg.model_copy(update={"monte_carlo": cfg.monte_carlo.model_copy(update={"runs": runs})})
    try:
        _check_work(more)
    except ConfigError as exc:
        raise ConfigError(f"runs = {runs}: {exc}") from None


def _check_work(cfg: Config) -> None:
    """Refuse a config whose work exceeds a documented budget (before any of it is done)."""
    w = work_estimate(cfg)
    d, m = w["states"], w["inputs"]
    if cfg.system.nonlinear and d > MAX_NONLINEAR_STATES:
        raise ConfigError(f"system.states: a nonlinear prior may have at most {MAX_NONLINEAR_STATES} states, got {d} "
                          "(its interval proofs grid X; more states need more time and memory than the tool allows)")
    if w["mpc_size"] > MAX_MPC_SIZE:
        raise ConfigError(f"mpc.horizon: N m + d = {cfg.mpc.horizon}*{m} + {d} = {w['mpc_size']} exceeds {MAX_MPC_SIZE} "
                          "(the order of the proof's largest matrices; time and memory grow with its cube)")
    if w["governor_size"] > MAX_GOVERNOR_SIZE:
        N_g = cfg.mpc.governor.horizon or cfg.mpc.horizon
        raise ConfigError(f"mpc.governor.horizon: N_g (d + m) = {N_g}*{d + m} = {w['governor_size']} exceeds "
                          f"{MAX_GOVERNOR_SIZE} (the variables of the governor's QP)")
    for key, n in (("network.layers", w["neurons"]), ("network.shallow_layers", w["shallow_neurons"])):
        if n > MAX_NEURONS:
            raise ConfigError(f"{key}: {n} hidden neurons in all exceed {MAX_NEURONS} (the Lipschitz bound's SDP has "
                              "order d + neurons)")
    if w["sgd_steps_per_training"] > MAX_SGD_STEPS_PER_TRAINING:
        raise ConfigError(f"network.epochs: one training takes epochs x ceil(p0 / batch_size) = "
                          f"{w['sgd_steps_per_training']} SGD steps, more than {MAX_SGD_STEPS_PER_TRAINING}")
    if w["samples_per_training"] > MAX_SAMPLES_PER_TRAINING:
        raise ConfigError(f"network.epochs: one training processes epochs x p0 = {w['samples_per_training']} samples, "
                          f"more than {MAX_SAMPLES_PER_TRAINING}")
    if w["simulated_steps"] > MAX_SIMULATED_STEPS:
        eps = "" if cfg.simulation.episodes == 1 else f" x {cfg.simulation.episodes} episodes"
        raise ConfigError(f"monte_carlo.runs: steps x runs x controllers = {cfg.simulation.steps}{eps} x "
                          f"{cfg.monte_carlo.runs} x {len(cfg.simulation.controllers)} = {w['simulated_steps']} "
                          f"closed-loop steps exceed {MAX_SIMULATED_STEPS} (lower simulation.steps or monte_carlo.runs)")
    if w["sgd_steps"] is not None and w["sgd_steps"] > MAX_SGD_STEPS:
        raise ConfigError(f"network: the Monte Carlo would train for {w['sgd_steps']} SGD steps (runs x trained "
                          f"controllers x {w['trainings_per_run']} trainings per run x {w['sgd_steps_per_training']}), "
                          f"more than {MAX_SGD_STEPS} (lower monte_carlo.runs or network.epochs, or raise "
                          "network.retrain_every)")
    if w["pace_s"] is not None:
        key = "simulation.realtime_factor" if cfg.simulation.realtime_factor is not None else "system.dt"
        if w["pace_s"] > MAX_PACE_S:
            raise ConfigError(f"{key}: the loop would be paced at dt / realtime_factor = {w['pace_s']:.6g} s per step, "
                              f"more than {MAX_PACE_S:g} s")
        if w["pace_s"] * w["simulated_steps"] > MAX_PACED_S:
            raise ConfigError(f"{key}: the paced Monte Carlo would sleep {w['pace_s'] * w['simulated_steps']:.6g} s in all "
                              f"({w['pace_s']:.6g} s per step x {w['simulated_steps']} steps), more than "
                              f"{MAX_PACED_S:g} s (a day)")


def _check_numbers(cfg: Config) -> None:
    """Semantic checks that need the numbers (shapes are checked by the schema)."""
    _check_work(cfg)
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
    for name, bad in (("x_min", dz.x_min >= 0), ("x_max", dz.x_max <= 0)):
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ConfigError(f"constraints.{name}[{i}]: X must contain the origin (the regulation point) inside it, "
                              f"got {name}[{i}] = {getattr(dz, name)[i]:g}")
    if np.any(dz.u_max <= 0):
        raise ConfigError(f"constraints.u_max: must be positive, got {dz.u_max.tolist()}")
    raw = np.broadcast_to(np.asarray(cfg.adaptive.W_bar, float), (dz.m,))
    if np.any(raw <= 0):
        raise ConfigError(f"adaptive.W_bar: every W_bar_i must be positive, got {raw.tolist()}")
    where = (f"outside [{W_BAR_RANGE[0]:.3g}, {W_BAR_RANGE[1]:.3g}] (2^-300 to 2^300), the range where the adaptive "
             "law's projection is proven to keep |u^a_i| <= W_bar_i sigma")
    for scaled in (False, True):
        values = dz.W_bar if scaled else raw
        bad = (values < W_BAR_RANGE[0]) | (values > W_BAR_RANGE[1])
        if np.any(bad):
            i = int(np.argmax(bad))
            if scaled:
                raise ConfigError(f"uncertainty.scale: {dz.scale:g} times adaptive.W_bar[{i}] = {raw[i]:g} gives "
                                  f"{values[i]:g}, {where}")
            raise ConfigError(f"adaptive.W_bar[{i}]: {raw[i]:g} lies {where}")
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
            raise ConfigError(f"uncertainty.model.h: needs {_count(dz.m, 'expression')} (one per input), got {len(model.h)}")
        for i, text in enumerate(model.h):
            try:
                parse(text, dz.states)
            except ExpressionError as exc:
                raise ConfigError(f"uncertainty.model.h[{i}]: {exc}") from None
    bound = cfg.uncertainty.bound
    if isinstance(bound, list) and len(bound) != dz.m:
        raise ConfigError(f"uncertainty.bound: needs {_count(dz.m, 'entry', 'entries')} (one per input), got {len(bound)}")
    if not isinstance(bound, str) and np.any(np.asarray(bound) < 0):
        raise ConfigError("uncertainty.bound: must be non-negative")
    tight = cfg.mpc.tightening
    if isinstance(tight, Margins):
        if len(tight.x_margin) != dz.d:
            raise ConfigError(f"mpc.tightening.x_margin: needs {_count(dz.d, 'entry', 'entries')} (one per state), "
                              f"got {len(tight.x_margin)}")
        if len(tight.u_margin) != dz.m:
            raise ConfigError(f"mpc.tightening.u_margin: needs {_count(dz.m, 'entry', 'entries')} (one per input), "
                              f"got {len(tight.u_margin)}")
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


_YAML = "tag:yaml.org,2002:"
#: The only tags a config may hold: plain scalars, lists and mappings (and ``<<`` merge keys).
_SCALAR_TAGS = frozenset(_YAML + t for t in ("str", "int", "float", "bool", "null"))
_SEQ_TAG, _MAP_TAG, _MERGE_TAG = _YAML + "seq", _YAML + "map", _YAML + "merge"
#: Plain scalars never resolve to these (a date is a string; ``=`` too).
_NOT_RESOLVED = frozenset((_YAML + "timestamp", _YAML + "value"))


class _BoundedLoader(yaml.SafeLoader):
    """The safe loader of configs: plain scalars, lists and mappings only, checked when composed.

    For every document, before anything is constructed (:meth:`compose_document`):

    * at most :data:`MAX_YAML_NODES` nodes, counting every visit through an
      alias (billion laughs are refused quickly);
    * no tag but ``str``, ``int``, ``float``, ``bool``, ``null``, ``seq``,
      ``map`` and ``<<`` merge keys: ``!!set`` (its order depends on
      ``PYTHONHASHSEED``), ``!!omap``, ``!!pairs``, ``!!binary``,
      ``!!timestamp``, ``!!python/...`` and custom ``!tags`` are refused with
      their line; an unquoted date is a plain string;
    * no key given twice in one mapping (YAML would silently keep the last);
    * no integer literal longer than :data:`MAX_INT_CHARS` characters (it
      would be converted before any range check could refuse it), and no
      plain number that YAML 1.1 reads in octal (``010`` is 8) or base 60
      (``1:30`` is 90).

    Each refusal is a :class:`ConfigError` naming the field path and line.
    """

    yaml_implicit_resolvers = {
        first: [(tag, rx) for tag, rx in resolvers if tag not in _NOT_RESOLVED]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }

    def compose_document(self):
        node = super().compose_document()
        _count_nodes(node)
        self._check_nodes(node)
        return node

    def _check_nodes(self, root) -> None:
        done: set[int] = set()
        stack = [(root, "config")]
        while stack:
            node, path = stack.pop()
            if isinstance(node, yaml.ScalarNode):
                _check_scalar(node, path)
                continue
            if id(node) in done:  # an alias of a node already checked
                continue
            done.add(id(node))
            want = _SEQ_TAG if isinstance(node, yaml.SequenceNode) else _MAP_TAG
            if node.tag != want:
                _refuse_tag(node, path)
            if isinstance(node, yaml.SequenceNode):
                stack.extend((child, f"{path}[{i}]") for i, child in reversed(list(enumerate(node.value))))
                continue
            first: dict[Any, int] = {}
            children = []
            for k, v in node.value:
                if isinstance(k, yaml.ScalarNode) and k.tag == _MERGE_TAG:
                    children.append((v, path))  # merged mappings: keys there may be overridden here
                    continue
                if not isinstance(k, yaml.ScalarNode):
                    raise _refusal(path, f"a key must be a plain name, not a list or mapping (line {k.start_mark.line + 1})")
                _check_scalar(k, path)
                key = self.construct_object(k)
                where = _join(path, key)
                line = k.start_mark.line + 1
                if key in first:
                    raise ConfigError(f"{where}: duplicate key {key!r} (line {line}, first at line {first[key]}); "
                                      "YAML would silently keep the last")
                first[key] = line
                children.append((v, where))
            stack.extend(reversed(children))


class _WholeDocument(ConfigError):
    """An error of the YAML document as a whole (not of a key): :func:`load_config_text` names the source before it."""


def _refusal(path: str, message: str) -> ConfigError:
    """``path: message``, or for the document itself (``path`` "config") a :class:`_WholeDocument` named by its source."""
    return _WholeDocument(message) if path == "config" else ConfigError(f"{path}: {message}")


def _short_tag(tag: str) -> str:
    return "!!" + tag[len(_YAML):] if tag.startswith(_YAML) else tag


def _refuse_tag(node, path: str) -> None:
    mark = node.start_mark
    raise _refusal(path, f"not valid YAML for a config (line {mark.line + 1}, column {mark.column + 1}): the tag "
                         f"{_short_tag(node.tag)!r} is not allowed (plain numbers, strings, lists and mappings only)")


#: YAML 1.1 reads ``010`` as octal 8 and ``1:30`` as 90 (base 60): refused, not guessed.
_SURPRISING_NUMBER = re.compile(r"[-+]?(0[0-7_]+|[0-9][0-9_]*(:[0-5]?[0-9])+(\.[0-9_]*)?)")


def _check_scalar(node, path: str) -> None:
    if node.tag not in _SCALAR_TAGS:
        _refuse_tag(node, path)
    line = node.start_mark.line + 1
    if node.tag == _YAML + "int" and len(node.value) > MAX_INT_CHARS:
        raise _refusal(path, f"an integer of {len(node.value)} characters (line {line}) is out of range: numbers "
                             f"must be finite with |v| <= {MAX_MAGNITUDE:g} (a seed below 2**64)")
    if node.tag in (_YAML + "int", _YAML + "float") and node.style is None and _SURPRISING_NUMBER.fullmatch(node.value):
        how = "base 60" if ":" in node.value else "octal"
        raise _refusal(path, f"{node.value} (line {line}) is read by YAML 1.1 as a number in {how}; "
                             "write it in decimal, or quote it")


_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _join(path: str, key: Any) -> str:
    """``path.key``, with a key that is not a plain name quoted (``path['a b']``): one line, unambiguous."""
    if isinstance(key, str) and _KEY.fullmatch(key):
        return key if path in ("", "config") else f"{path}.{key}"
    return f"{'' if path in ('', 'config') else path}[{key!r}]"


def _count_nodes(root) -> None:
    seen = 0
    stack = [root]
    # Aliases share nodes: counting every visit bounds the expanded size.
    while stack:
        node = stack.pop()
        seen += 1
        if seen > MAX_YAML_NODES:
            raise _WholeDocument(f"YAML expands to more than {MAX_YAML_NODES} nodes (alias bomb?)")
        if isinstance(node, yaml.SequenceNode):
            stack.extend(node.value)
        elif isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                stack.append(k)
                stack.append(v)


#: Parts of a pydantic error location that are union branches or validators, not keys.
_BRANCH = re.compile(r"(function-|list\[|literal\[|dict\[|nullable\[)|(float|str|int|none|bool|Margins)$")


def _format_loc(loc: tuple, user_key_last: bool = False) -> str:
    """The field path of a pydantic error location (``mpc.governor.horizon``, ``constraints.x_max[0]``).

    Keys that are not plain names are quoted (``mpc['a\\nb']``), so user text
    stays on one line; with ``user_key_last`` the last part is a user's key
    (an unknown key) and is shown whatever it looks like.
    """
    path = ""
    for i, p in enumerate(loc):
        user = user_key_last and i == len(loc) - 1
        if isinstance(p, int) and not user:
            path += f"[{p}]"
        elif not user and p in ("wing_rock_paper", "expression") and path.endswith("model"):
            continue
        elif not user and isinstance(p, str) and _BRANCH.match(p):
            continue
        else:
            path = _join(path, p)
    return path or "config"


# --------------------------------------------------------------------------- pydantic's errors in the tool's words
#
# Pydantic reports every failed check of a config as an error with a ``type``; each type is translated here into one
# line that names the field path and what the field expects (read from the schema itself: its types, words, ranges
# and keys), e.g. ``mpc.terminal: expected 'dare' or 'lmi', got the string 'dar' (did you mean 'dare'?)``.

#: Error types that say the value has the wrong type or is not one of the allowed words ("a mismatch"). In a union
#: each branch gives one; together they say what the field accepts, so a mismatch inside a union is reported at the
#: union (``mpc.Q: expected a number, a list of numbers or a list of lists of numbers, got ...``).
_MISMATCH_TYPES = frozenset(("literal_error", "union_tag_invalid", "union_tag_not_found", "model_attributes_type",
                             "is_instance_of", "is_subclass_of", "none_required", "enum"))


def _is_mismatch(error_type: str) -> bool:
    return error_type in _MISMATCH_TYPES or error_type.endswith(("_type", "_parsing"))


_SCHEMA_CACHE: list[dict] = []


def _schema() -> dict:
    if not _SCHEMA_CACHE:
        _SCHEMA_CACHE.append(json_schema())
    return _SCHEMA_CACHE[0]


def _resolve(node: dict) -> dict:
    if "$ref" in node:
        return _schema()["$defs"][node["$ref"].rsplit("/", 1)[-1]]
    return node


def _members(node: dict) -> list[dict]:
    """The schemas a node's value may take (a union's members, resolved and flattened)."""
    node = _resolve(node)
    inner = node.get("anyOf") or node.get("oneOf")
    if not inner or _is_num(node):
        return [node]
    return [m for sub in inner for m in _members(sub)]


def _is_num(node: dict) -> bool:
    """The schema of ``Num``: a number or a string (an expression of one)."""
    inner = node.get("anyOf")
    return bool(inner) and sorted(_resolve(m).get("type", "") for m in inner) == ["number", "string"] and not any(
        "enum" in _resolve(m) or "const" in _resolve(m) for m in inner)


def _kind_of(node: dict) -> Any:
    """The ``kind`` a section schema fixes (a member of a discriminated union), else None."""
    return _resolve(node).get("properties", {}).get("kind", {}).get("const")


def _schema_at(loc: tuple) -> dict | None:
    """The JSON-Schema node of the field at a pydantic error location (branch tags in ``loc`` pick a union member)."""
    node: dict = _schema()
    for p in loc:
        members = _members(node)
        if isinstance(p, int):
            items = [m["items"] for m in members if m.get("type") == "array" and "items" in m]
            if not items:
                return None
            node = items[0] if len(items) == 1 else {"anyOf": items}
            continue
        props = [m["properties"][p] for m in members if p in m.get("properties", {})]
        if props:
            node = props[0] if len(props) == 1 else {"anyOf": props}
            continue
        tagged = [m for m in members if _kind_of(m) == p]
        if tagged:  # a discriminated union's tag: that member
            node = tagged[0]
        # else a branch tag of pydantic's ('function-before[...]', "literal['rpi','none']", 'Margins'): keep the union
    return node


def _or(words: list[str]) -> str:
    words = list(dict.fromkeys(words))
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " or " + words[-1]


def _bound_text(v: Any) -> str:
    if isinstance(v, int) and v >= 2**32 and (v + 1) & v == 0:
        return f"2**{(v + 1).bit_length() - 1} - 1"
    return str(v) if isinstance(v, int) else f"{v:g}"


def _expected(node: dict | None, plural: bool = False) -> str:
    """What a schema node accepts, in words: ``an integer from 1 to 250``, ``'dare' or 'lmi'``, ``a list of numbers``."""
    if node is None:
        return "a valid value"
    words = _alternatives(node, plural)
    if node.get("default", None) is not None and any(_resolve(m).get("type") == "null" for m in node.get("anyOf", [])):
        words.append("null")  # null means something here (network.batch_size: the full batch), not "left out"
    return _or(words)


def _alternatives(node: dict, plural: bool) -> list[str]:
    node = _resolve(node)
    if _is_num(node):
        return ["numbers" if plural else "a number"]
    if "discriminator" in node:
        kinds = [_kind_of(m) for m in _members(node)]
        return [f"{'sections' if plural else 'a section'} with kind {_or([repr(k) for k in kinds])}"]
    inner = node.get("anyOf") or node.get("oneOf")
    if inner:
        out = [a for m in inner if _resolve(m).get("type") != "null" for a in _alternatives(m, plural)]
        return out or ["null"]
    if "const" in node:
        return [repr(node["const"])]
    if "enum" in node:
        return [repr(v) for v in node["enum"]]
    kind = node.get("type")
    if kind == "integer":
        lo = node.get("minimum", node.get("exclusiveMinimum", None))
        if lo is not None and "minimum" not in node:
            lo += 1
        hi = node.get("maximum", node.get("exclusiveMaximum", None))
        if hi is not None and "maximum" not in node:
            hi -= 1
        noun = "integers" if plural else "an integer"
        if lo is not None and hi is not None:
            return [f"{noun} from {_bound_text(lo)} to {_bound_text(hi)}"]
        if lo is not None:
            return [f"{noun} of at least {_bound_text(lo)}"]
        return [noun]
    if kind == "number":
        return ["numbers" if plural else "a number"]
    if kind == "string":
        return ["strings" if plural else "a string"]
    if kind == "boolean":
        return ["true or false"]
    if kind == "null":
        return ["null"]
    if kind == "array":
        items = _expected(node["items"], plural=True) if "items" in node else "values"
        return [f"{'lists' if plural else 'a list'} of {items}"]
    if kind == "object" or "properties" in node:
        keys = list(node.get("properties", {}))
        shown = ", ".join(keys[:3]) + (", ..." if len(keys) > 3 else "")
        return [f"{'sections' if plural else 'a section'} (a mapping with keys {shown})"]
    return ["a valid value"]


def _literals(node: dict | None) -> list[str]:
    """The words a field accepts (its ``Literal`` values, and the kinds of a discriminated union)."""
    if node is None:
        return []
    out = []
    for m in _members(node):
        if "const" in m:
            out.append(m["const"])
        out.extend(m.get("enum", []))
    return [w for w in out if isinstance(w, str)]


def _nearest(word: Any, choices: list[str]) -> str:
    """`` (did you mean 'x'?)`` for a string close to one of ``choices``, else ``''``."""
    if not isinstance(word, str) or not choices:
        return ""
    near = difflib.get_close_matches(word, choices, n=1, cutoff=0.6)
    return f" (did you mean {near[0]!r}?)" if near else ""


def _shown(text: str, limit: int = 40) -> str:
    text = one_line(text)
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _kind_word(v: Any, plural: bool = False) -> str:
    if v is None:
        return "nulls" if plural else "null"
    if isinstance(v, bool):
        return "booleans" if plural else "a boolean"
    if isinstance(v, (int, float)):
        return "numbers" if plural else "a number"
    if isinstance(v, str):
        return "strings" if plural else "a string"
    if isinstance(v, (list, tuple)):
        return "lists" if plural else "a list"
    if isinstance(v, dict):
        return "mappings" if plural else "a mapping"
    return type(v).__name__


def _got(v: Any) -> str:
    """What a value is, in the words of YAML: ``true (a boolean)``, ``the string '3'``, ``a list of numbers``."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return f"{str(v).lower()} (a boolean)"
    if isinstance(v, int):
        return f"the integer {v}" if len(str(v)) <= 24 else f"an integer of {len(str(abs(v)))} digits"
    if isinstance(v, float):
        return f"the number {v!r}"
    if isinstance(v, str):
        try:
            float(v)
            quoted = " (a quoted number is a string)"
        except ValueError:
            quoted = ""
        return f"the string {_shown(v)}{quoted}"
    if isinstance(v, (list, tuple)):
        if not v:
            return "an empty list"
        kinds = list(dict.fromkeys(_kind_word(x, plural=True) for x in v))
        return f"a list of {' and '.join(kinds)}"
    if isinstance(v, dict):
        keys = [one_line(str(k)) for k in v]
        if not keys:
            return "an empty mapping"
        return f"a mapping with {'key' if len(keys) == 1 else 'keys'} {', '.join(keys[:3])}{', ...' if len(keys) > 3 else ''}"
    return f"a {type(v).__name__}"


def _flat(ann: Any) -> list[Any]:
    """The types an annotation may be: unions and ``Annotated`` unwrapped (``list[...]`` kept whole)."""
    import typing

    if typing.get_origin(ann) is Annotated:
        return _flat(ann.__origin__)
    if typing.get_origin(ann) in (Union, UnionType):
        return [t for a in typing.get_args(ann) for t in _flat(a)]
    return [ann]


def _metadata(ann: Any) -> list[Any]:
    """The constraints (``Ge``, ``Le``, ...) an ``Annotated`` type carries, itself or in a ``Field``, also as a
    member of a union (``BatchSize | None``)."""
    import typing

    from pydantic.fields import FieldInfo

    out: list[Any] = []
    if typing.get_origin(ann) is Annotated:
        for m in ann.__metadata__:
            out.extend(m.metadata if isinstance(m, FieldInfo) else [m])
    elif typing.get_origin(ann) in (Union, UnionType):
        out = [m for a in typing.get_args(ann) for m in _metadata(a)]
    return out


def _sections(ann: Any) -> list[type]:
    return [t for t in _flat(ann) if isinstance(t, type) and issubclass(t, BaseModel)]


def _field_at(loc: tuple) -> tuple[Any, list[Any], Any]:
    """``(annotation, constraints, model)`` of the field at a pydantic error location.

    ``model`` is the section that holds the field (for key suggestions); a
    union tag in ``loc`` (a ``kind``, a class name) picks that member.
    """
    import typing

    model: Any = Config
    ann: Any = Config
    meta: list[Any] = []
    for p in loc:
        if isinstance(p, int):
            lists = [t for t in _flat(ann) if typing.get_origin(t) is list]
            if not lists:
                return None, [], None
            ann = typing.get_args(lists[0])[0]
            meta = _metadata(ann)
            continue
        sections = _sections(ann)
        owner = next((s for s in sections if p in s.model_fields), None)
        if owner is not None:
            model = owner
            info = owner.model_fields[p]
            ann, meta = info.annotation, list(info.metadata) + _metadata(info.annotation)
            continue
        tagged = [s for s in sections if s.__name__ == p or p in get_args(
            getattr(s.model_fields.get("kind"), "annotation", None) or ())]
        if tagged:  # a union's branch: that section
            ann, meta = tagged[0], []
        # else a validator or branch tag of pydantic's: the same field
    return ann, meta, model


def _model_for(loc: tuple):
    """The pydantic section that owns the field at ``loc`` (for key suggestions)."""
    ann = _field_at(loc[:-1])[0]
    sections = _sections(ann)
    return sections[0] if sections else None


def _limits(loc: tuple, ctx: dict) -> dict[str, Any]:
    """The bounds of a field (``ge``, ``gt``, ``le``, ``lt``): its own, and the one the error reports."""
    import annotated_types as at

    out: dict[str, Any] = {}
    for m in _field_at(loc)[1]:
        for name, cls in (("ge", at.Ge), ("gt", at.Gt), ("le", at.Le), ("lt", at.Lt)):
            if isinstance(m, cls):
                out[name] = getattr(m, name)
    out.update({k: ctx[k] for k in ("ge", "gt", "le", "lt") if k in ctx})
    return out


def _name_of(loc: tuple) -> str:
    """The field's own name at a location: ``horizon``, ``layers[1]`` (for ``must satisfy 1 <= layers[1] <= 64``)."""
    keys = [i for i, p in enumerate(loc) if isinstance(p, str) and not _BRANCH.match(p)]
    if not keys:
        return "value"
    start = keys[-1]
    return loc[start] + "".join(f"[{p}]" for p in loc[start + 1:] if isinstance(p, int))


def _range_text(name: str, limits: dict[str, Any]) -> str:
    """``1 <= horizon <= 250``, ``lr > 0``, ``momentum < 1``: the range of a field, as the tool's messages write it."""
    lower = ("<=", limits["ge"]) if "ge" in limits else (("<", limits["gt"]) if "gt" in limits else None)
    upper = ("<=", limits["le"]) if "le" in limits else (("<", limits["lt"]) if "lt" in limits else None)
    if lower and upper:
        return f"{_bound_text(lower[1])} {lower[0]} {name} {upper[0]} {_bound_text(upper[1])}"
    if lower:
        return f"{name} {lower[0].replace('<', '>')} {_bound_text(lower[1])}"
    if upper:
        return f"{name} {upper[0]} {_bound_text(upper[1])}"
    return f"{name} in range"


def _value_text(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:g}"
    return str(v) if not isinstance(v, str) else _shown(v)


def _kind_message(e: dict, path: str, node: dict | None) -> str:
    """A section of a discriminated union without its ``kind``, or with one that is not a kind."""
    discriminator = str((e.get("ctx") or {}).get("discriminator", "'kind'")).strip("'\"")
    kinds = [_kind_of(m) for m in _members(node)] if node else []
    expected = f"expected one of {', '.join(repr(k) for k in kinds)}" if kinds else "expected a valid kind"
    value = e.get("input")
    if e["type"] == "union_tag_not_found":
        hint = ""
        if isinstance(value, dict) and node is not None:
            fits = [_kind_of(m) for m in _members(node) if set(value) <= set(m.get("properties", {})) | {discriminator}]
            if len(fits) == 1:
                hint = f" (its keys are those of {fits[0]}: add {discriminator}: {fits[0]})"
        return f"{path}: {discriminator!r} is missing; {expected}{hint}"
    tag = value.get(discriminator) if isinstance(value, dict) else (e.get("ctx") or {}).get("tag")
    return f"{_join(path, discriminator)}: {_got(tag)} is not a kind; {expected}{_nearest(tag, kinds)}"


def _error_message(e: dict, path: str, node: dict | None = None, value: Any = ...) -> str:
    """One pydantic error as one line, by its type: ``path: what is wrong; what the field expects``."""
    t, loc = e["type"], tuple(e["loc"])
    ctx = e.get("ctx") or {}
    value = e.get("input") if value is ... else value
    node = _schema_at(loc) if node is None else node
    if t == "missing":
        target = _resolve(node) if node is not None else {}
        if target.get("type") == "object" and not _literals(node):
            needs = target.get("required", [])
            return f"{path}: required section is missing" + (f" (it needs {', '.join(needs)})" if needs else "")
        return f"{path}: required key is missing (expected {_expected(node)})"
    if t in ("union_tag_not_found", "union_tag_invalid"):
        return _kind_message(e, path, node)
    if t in ("too_short", "too_long"):
        noun = ("character", "characters") if str(ctx.get("field_type", "")).lower() == "string" else ("entry", "entries")
        limit = ctx.get("min_length" if t == "too_short" else "max_length")
        actual = ctx.get("actual_length", len(value) if hasattr(value, "__len__") else None)
        how = "needs at least" if t == "too_short" else "takes at most"
        got = f", got {actual}" if actual is not None else ""
        return f"{path}: {how} {_count(limit, *noun)}{got}"
    if t in ("string_too_short", "string_too_long"):
        limit = ctx.get("min_length" if t == "string_too_short" else "max_length")
        how = "needs at least" if t == "string_too_short" else "takes at most"
        got = f", got {len(value)}" if isinstance(value, str) else ""
        return f"{path}: {how} {_count(limit, 'character')}{got}"
    if t in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        limits = _limits(loc, ctx)
        return f"{path}: must satisfy {_range_text(_name_of(loc), limits)}, got {_value_text(value)}"
    if t == "multiple_of":
        return f"{path}: must be a multiple of {_bound_text(ctx.get('multiple_of'))}, got {_value_text(value)}"
    if t in ("value_error", "assertion_error"):
        return f"{path}: {re.sub(r'^(Value error|Assertion failed), ', '', e['msg'])}"
    if _is_mismatch(t):
        words = _literals(node)
        return f"{path}: expected {_expected(node)}, got {_got(value)}{_nearest(value, words)}"
    # Any other check of pydantic's (none in this schema today): its message, as a clause of ours.
    msg = re.sub(r"^Input should be ", "must be ", e["msg"])
    return f"{path}: {msg[:1].lower()}{msg[1:]}"


def _union_level(e: dict, errs: list[dict]) -> int | None:
    """The position in ``e``'s location of the innermost union whose other branches failed too, else None.

    A union's branches differ at that position (``function-before[...]``, ``list[...]``, ``literal[...]``).
    """
    loc = tuple(e["loc"])
    for k in range(len(loc) - 1, -1, -1):
        p = loc[k]
        if not (isinstance(p, str) and _BRANCH.match(p)):
            continue
        if any(tuple(x["loc"])[:k] == loc[:k] and len(x["loc"]) > k and x["loc"][k] != p for x in errs):
            return k
    return None


def _value_at(data: Any, loc: tuple) -> Any:
    """The user's value at a location (branch tags skipped), or ``...`` if it cannot be found."""
    node = data
    for p in loc:
        if isinstance(p, int):
            if not isinstance(node, list) or not -len(node) <= p < len(node):
                return ...
            node = node[p]
        elif isinstance(node, dict) and p in node:
            node = node[p]
        elif isinstance(p, str) and (_BRANCH.match(p) or p in ("wing_rock_paper", "expression")):
            continue
        else:
            return ...
    return node


def _first_error(exc: ValidationError, data: Any = None) -> str:
    """The one line of a failed validation: its most telling error, in the tool's words (:func:`_error_message`).

    Unknown keys first (they explain the others); else, of the errors of the
    first field, the deepest (``constraints.u_max[1]``), a check of the value
    before a type mismatch. A mismatch in one branch of a union whose other
    branches failed too is reported at the union, naming everything it accepts;
    so is any error of a union when the value is a string close to one of its
    words (``bound: automatic`` -> ``did you mean 'auto'?``).
    """
    errs = exc.errors(include_url=False)
    errs.sort(key=lambda e: 0 if e["type"] == "extra_forbidden" else 1)
    e = errs[0]
    if e["type"] != "extra_forbidden":
        base = _format_loc(tuple(e["loc"]))
        same = [x for x in errs if x["type"] != "extra_forbidden" and _format_loc(tuple(x["loc"])).startswith(base)]
        e = min(same, key=lambda x: (-len(_format_loc(tuple(x["loc"]))), _is_mismatch(x["type"]),
                                     x["type"] != "value_error"))
    loc = tuple(e["loc"])
    if not loc and e["type"] not in ("extra_forbidden", "missing"):
        # A check of the whole config (Config._cross): its message starts with the field it names.
        return re.sub(r"^(Value error|Assertion failed), ", "", e["msg"])
    if e["type"] == "extra_forbidden":
        path = _format_loc(loc, user_key_last=True)
        model = _model_for(loc)
        known = list(getattr(model, "model_fields", {}).keys()) if model else []
        near = difflib.get_close_matches(str(loc[-1]), known, n=1, cutoff=0.5)
        hint = f" (did you mean {near[0]!r}?)" if near else (f" (valid keys: {', '.join(known)})" if known else "")
        return f"{path}: unknown key{hint}"
    k = _union_level(e, errs)
    if k is not None:
        union = loc[:k]
        node = _schema_at(union)
        value = next((x["input"] for x in errs if tuple(x["loc"])[:k] == union and len(x["loc"]) == k + 1), ...)
        if value is ...:
            value = _value_at(data, union)
        near = _nearest(value, _literals(node))
        if value is not ... and (_is_mismatch(e["type"]) or near):
            return f"{_format_loc(union)}: expected {_expected(node)}, got {_got(value)}{near}"
    return _error_message(e, _format_loc(loc))


def load_config_text(text: str, source: str = "config") -> Config:
    """Parse and validate YAML text; raises :class:`ConfigError` (one line)."""
    if len(text.encode("utf-8", errors="replace")) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{source}: larger than {MAX_CONFIG_BYTES} bytes")
    try:
        data = yaml.load(text, Loader=_BoundedLoader)
    except _WholeDocument as exc:
        raise ConfigError(f"{source}: {exc}") from None
    except ConfigError:
        raise
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{source}: not valid YAML{where}: {problem}") from None
    except RecursionError:
        raise ConfigError(f"{source}: YAML nested too deeply") from None
    except (ValueError, TypeError, OverflowError) as exc:  # a scalar PyYAML cannot convert
        raise ConfigError(f"{source}: not valid YAML: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of sections at the top level")
    try:
        cfg = Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_first_error(exc, data)) from None
    except (ValueError, TypeError) as exc:  # pragma: no cover - defensive
        raise ConfigError(f"{source}: {str(exc).splitlines()[0]}") from None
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
    text = read_config_file(source)
    return load_config_text(text, source=str(source)), text


def read_guarded(path: Path | str, max_bytes: int) -> bytes:
    """The bytes of a regular file, read once and never past ``max_bytes`` + 1 bytes.

    Nothing can make a read hang or exhaust memory: the file is opened
    without blocking (a FIFO is refused, not waited on), anything but a
    regular file is refused (``/dev/zero``, a directory, a socket), and so is
    a file larger than ``max_bytes``, by its size before reading and by what
    is read.

    Raises
    ------
    ConfigError
        One line naming the file: no such file, not a file, larger than the limit, or cannot read.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(os.fspath(path), flags)
    except (FileNotFoundError, NotADirectoryError):
        raise ConfigError(f"{path}: no such file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or type(exc).__name__})") from None
    except ValueError as exc:  # an embedded NUL byte
        raise ConfigError(f"{path}: cannot read ({exc})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            os.close(fd)
            raise ConfigError(f"{path}: not a file")
        if info.st_size > max_bytes:
            os.close(fd)
            raise ConfigError(f"{path}: larger than {max_bytes} bytes")
        with os.fdopen(fd, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or type(exc).__name__})") from None
    if len(data) > max_bytes:
        raise ConfigError(f"{path}: larger than {max_bytes} bytes")
    return data


def example_names() -> list[str]:
    """The shipped example configs (``deepmpc_verify/examples/*.yaml``; ``deepmpc-verify example NAME``), by name."""
    from importlib import resources

    folder = resources.files("deepmpc_verify").joinpath("examples")
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


def example_path(name: str) -> str:
    """Where the shipped example ``name`` is installed."""
    from importlib import resources

    return str(resources.files("deepmpc_verify").joinpath("examples", f"{name}.yaml"))


#: A folder holding more entries than this is not searched for a close file name (the hint stays cheap).
_MAX_SIBLINGS = 2000


def missing_config_hint(path: str | Path) -> str:
    """What to say after ``PATH: no such file``: the command that writes a shipped example of that name (with or
    without ``.yaml``) and where it is installed; else the shipped example or the file beside it with the closest
    name; else nothing. Starts with ``"; "`` when not empty."""
    path = Path(path)
    name = path.name
    stem = next((name[: -len(ext)] for ext in (".yaml", ".yml") if name.endswith(ext)), name)
    names = example_names()

    def command(example: str) -> str:
        # The file the user named (with .yaml), or the example's name beside it.
        target = path if example == stem and path.suffix in (".yaml", ".yml") else path.parent / f"{example}.yaml"
        return f"write it with deepmpc-verify example {example} > {shlex.quote(str(target))} (installed at " \
               f"{example_path(example)})"

    if stem in names:
        return f"; {stem!r} is a shipped example: {command(stem)}"
    near = difflib.get_close_matches(stem, names, n=1, cutoff=0.8)
    if near:
        return f"; did you mean the shipped example {near[0]!r}? {command(near[0])}"
    folder = path.parent
    try:
        siblings = []
        with os.scandir(folder) as entries:
            for i, entry in enumerate(entries):
                if i >= _MAX_SIBLINGS:
                    return ""
                if entry.name.endswith((".yaml", ".yml")):
                    siblings.append(entry.name)
    except (OSError, ValueError):
        return ""
    near = difflib.get_close_matches(name, siblings, n=1, cutoff=0.8)
    return f"; did you mean {str(folder / near[0]) if str(folder) != '.' else near[0]!r}?" if near else ""


def read_config_file(source: str | Path) -> str:
    """The text of a config file, read once and never past :data:`MAX_CONFIG_BYTES` + 1 bytes.

    Refused as :class:`ConfigError` (one line): a missing file, a directory or
    anything but a regular file (a FIFO is opened without blocking and
    refused), a file that cannot be opened or read (permissions, I/O), one
    larger than the limit (by its size, before reading; and by what is read,
    for files whose size is not known in advance), text that is not UTF-8.
    Newlines are read as by :meth:`pathlib.Path.read_text`.
    """
    try:
        data = read_guarded(source, MAX_CONFIG_BYTES)
    except ConfigError as exc:
        if str(exc).endswith(": no such file") and not os.path.lexists(os.fspath(source)):
            raise ConfigError(f"{exc}{missing_config_hint(source)}") from None
        raise
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{source}: not UTF-8 text") from None
    return text.replace("\r\n", "\n").replace("\r", "\n")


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
    except ConfigError:
        raise
    except (yaml.YAMLError, ValueError, TypeError) as exc:
        raise ConfigError(f"config: a value is not plain data (numbers, strings, lists, mappings): "
                          f"{str(exc).splitlines()[0]}") from None


def _plain(v: Any, path: str = "config") -> Any:
    """numpy arrays and scalars as lists, Python numbers and strings (anything else is left for YAML to refuse).

    An integer too long for the loader is refused here, by its size (it could not even be written as text).
    """
    if isinstance(v, dict):
        return {k: _plain(x, _join(path, k)) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x, f"{path}[{i}]") for i, x in enumerate(v)]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist(), path)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**MAX_INT_CHARS:
        raise ConfigError(f"{path}: an integer of more than {MAX_INT_CHARS} digits is out of range: numbers must be "
                          f"finite with |v| <= {MAX_MAGNITUDE:g} (a seed below 2**64)")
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
            ok = all(_valid_name(n, reserved=key == "states") for n in labels)
            out[key] = list(labels) if ok else [f"{letter}{i + 1}" for i in range(len(labels))]
    return out


def config_sha256(cfg: Config) -> str:
    """Hash of the validated config (canonical JSON of its values)."""
    blob = json.dumps(cfg.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


#: Pydantic writes the bounds of an optional field (``Int | None = Field(ge=1)``) under its own names: the JSON
#: Schema keywords instead.
_BOUND_KEYWORDS = {"ge": "minimum", "le": "maximum", "gt": "exclusiveMinimum", "lt": "exclusiveMaximum"}


def _standard_bounds(node: Any) -> Any:
    if isinstance(node, list):
        return [_standard_bounds(v) for v in node]
    if not isinstance(node, dict):
        return node
    out = {}
    for k, v in node.items():
        bound = k in _BOUND_KEYWORDS and isinstance(v, (int, float)) and not isinstance(v, bool) and (
            "type" in node or "anyOf" in node)
        out[_BOUND_KEYWORDS[k] if bound else k] = v if bound else _standard_bounds(v)
    return out


def json_schema() -> dict:
    """The JSON Schema of the config (``deepmpc-verify schema``): every key with its meaning, unit and default."""
    return _standard_bounds(Config.model_json_schema())


def schema_keys(schema: dict | None = None) -> list[tuple[str, str | None, dict]]:
    """Every key of the config at every level: ``(dotted path, variant, property schema)``, in schema order.

    ``variant`` is the ``kind`` of the uncertainty model a key belongs to (``wing_rock_paper`` or
    ``expression``), else None; a key whose value may be a section (``mpc.tightening``: a word or
    ``{x_margin, u_margin}``) is listed, then the keys of that section.
    """
    schema = json_schema() if schema is None else schema
    defs = schema.get("$defs", {})

    def resolve(node: dict) -> dict:
        return defs[node["$ref"].rsplit("/", 1)[-1]] if "$ref" in node else node

    def sections(node: dict) -> list[tuple[str | None, dict]]:
        """The object schemas a property's value may be, with the variant (the const ``kind``) of each."""
        members = node.get("oneOf") or node.get("anyOf") or [node]
        out = []
        for member in members:
            target = resolve(member)
            if target.get("type") == "object" and "properties" in target:
                kind = target["properties"].get("kind", {}).get("const") if len(members) > 1 else None
                out.append((kind, target))
        return out

    keys: list[tuple[str, str | None, dict]] = []

    def walk(obj: dict, prefix: str, variant: str | None) -> None:
        for name, prop in obj["properties"].items():
            path = f"{prefix}{name}"
            keys.append((path, variant, prop))
            for kind, sub in sections(prop):
                walk(sub, path + ".", kind or variant)

    walk(schema, "", None)
    return keys


_DOC = re.compile(r"^(?P<meaning>.*?)(?: Unit: (?P<unit>.*?)\.)?(?: Default: (?P<default>.*)\.| Required\.)$", re.DOTALL)


def describe_key(prop: dict) -> dict[str, str]:
    """``{meaning, unit, default}`` of a property's description (written by ``_doc``); default ``required`` if none."""
    m = _DOC.match(prop.get("description", ""))
    if m is None:
        return {"meaning": prop.get("description", ""), "unit": "", "default": ""}
    return {"meaning": m["meaning"], "unit": m["unit"] or "", "default": m["default"] or "required"}


def schema_table() -> str:
    """The table of config keys of docs/CONFIG.md (section "The config"), made from the schema's descriptions."""
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    rows = ["| key | meaning | default | unit |", "|---|---|---|---|"]
    for path, variant, prop in schema_keys():
        d = describe_key(prop)
        meaning = f"(kind {variant}) {d['meaning']}" if variant and not path.endswith(".kind") else d["meaning"]
        rows.append(f"| `{path}` | {cell(meaning)} | {cell(d['default'])} | {cell(d['unit']) or '—'} |")
    return "\n".join(rows) + "\n"
