"""Uncertainty models ``h(x)`` for the simulator (never seen by the controller).

``wing_rock_paper`` is the paper's Section 4 model, term by term::

    h(x_t) = V_t^T sat(varsigma'(x_t)) + omega_t,     V_t = v_t V0,
    v_t = amplitude  for t in [l P, l P + P - 1], l = 0, 2, 4, ...
          0          otherwise,
    varsigma'(x) = [1, delta, p, |delta| p, |p| p, delta^3],

with ``sat`` the standard saturation at ``threshold = omega_bar / 5`` and
``omega_t`` truncated normal on ``[-omega_bar, omega_bar]``. The paper gives
no standard deviation for ``omega``: ours defaults to ``omega_bar / 3`` (the
truncation then cuts 0.27 % of the mass) and is a config value.

``expression`` evaluates user expressions of the state names (parsed by the
safe expression parser of :mod:`deepmpc_verify.expressions`) plus the same
bounded noise.

:class:`ScaledUncertainty` multiplies any of them by a scale ``s``: the plant
then sees ``s h(x_t)``, noise included (so the noise bound and deviation are
``s`` times the model's), with the same random draws as the unscaled model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence

import numpy as np


def truncated_normal(rng: np.random.Generator, std: float, bound: float, size) -> np.ndarray:
    """Samples of ``N(0, std^2)`` conditioned on ``[-bound, bound]`` (rejection)."""
    size = (size,) if np.isscalar(size) else tuple(size)
    n = int(np.prod(size))
    if bound <= 0.0 or n == 0:
        return np.zeros(size)
    if std <= 0.0:
        return np.zeros(size)
    out = np.empty(n)
    filled = 0
    while filled < n:
        draw = rng.normal(0.0, std, size=max(2 * (n - filled), 16))
        keep = draw[np.abs(draw) <= bound][: n - filled]
        out[filled : filled + keep.size] = keep
        filled += keep.size
    return out.reshape(size)


class Uncertainty(Protocol):
    """A matched uncertainty for one simulation run."""

    m: int

    def reset(self, rng: np.random.Generator, steps: int) -> None:
        """Draw this run's noise sequence."""

    def __call__(self, t: int, x: np.ndarray) -> np.ndarray:
        """``h(x_t)`` at time ``t``, shape ``(m,)``."""

    def deterministic(self, t: int, x: np.ndarray) -> np.ndarray:
        """``h`` without its noise term (for plots of the learned ``-u^a``)."""

    def bound(self) -> np.ndarray | None:
        """Per-input ``sup |h_i|`` when it has a closed form, else ``None``."""


@dataclass
class WingRockPaper:
    """The paper's Section 4 uncertainty (single input)."""

    V0: np.ndarray
    amplitude: float = 4.0
    switch_period: int = 50
    noise_bound: float = 0.1523
    saturation: float = 0.1523 / 5
    noise_std: float | None = None
    m: int = 1
    _noise: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    def __post_init__(self) -> None:
        self.V0 = np.asarray(self.V0, dtype=float).reshape(-1)
        if self.V0.shape != (6,):
            raise ValueError(f"wing_rock_paper needs 6 coefficients V0, got {self.V0.size}")
        if self.noise_std is None:
            self.noise_std = self.noise_bound / 3.0

    def v(self, t: int) -> float:
        """``v_t``: the amplitude on even switch periods, else 0."""
        return self.amplitude if (t // self.switch_period) % 2 == 0 else 0.0

    def basis(self, x: np.ndarray) -> np.ndarray:
        """``sat(varsigma'(x))`` for ``x = [delta, p]``."""
        delta, p = float(x[0]), float(x[1])
        raw = np.array([1.0, delta, p, abs(delta) * p, abs(p) * p, delta**3])
        return np.clip(raw, -self.saturation, self.saturation)

    def reset(self, rng: np.random.Generator, steps: int) -> None:
        self._noise = truncated_normal(rng, self.noise_std, self.noise_bound, steps)

    def deterministic(self, t: int, x: np.ndarray) -> np.ndarray:
        return np.array([self.v(t) * (self.V0 @ self.basis(x))])

    def __call__(self, t: int, x: np.ndarray) -> np.ndarray:
        noise = self._noise[t] if t < self._noise.size else 0.0
        return self.deterministic(t, x) + noise

    def bound(self) -> np.ndarray:
        """``amplitude * sum |V0_i| * threshold + noise_bound``.

        Every saturated feature lies in ``[-threshold, threshold]``; this
        holds on all of ``R^2``. A tighter bound over ``X`` is the
        certificates' job.
        """
        return np.array([abs(self.amplitude) * np.abs(self.V0).sum() * self.saturation + self.noise_bound])


@dataclass
class ExpressionUncertainty:
    """``h_i(x) = expr_i(x) + omega_i``, one expression per input.

    ``functions`` are vectorised callables of the state vector (built from
    the config by the safe parser); ``noise_bound`` bounds ``|omega_i|``.
    """

    functions: Sequence[Callable[[np.ndarray], float]]
    noise_bound: float = 0.0
    noise_std: float | None = None
    _noise: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)

    def __post_init__(self) -> None:
        self.m = len(self.functions)
        if self.noise_std is None:
            self.noise_std = self.noise_bound / 3.0

    def reset(self, rng: np.random.Generator, steps: int) -> None:
        self._noise = truncated_normal(rng, self.noise_std, self.noise_bound, (steps, self.m))

    def deterministic(self, t: int, x: np.ndarray) -> np.ndarray:
        return np.array([float(fn(x)) for fn in self.functions])

    def __call__(self, t: int, x: np.ndarray) -> np.ndarray:
        h = self.deterministic(t, x)
        if t < self._noise.shape[0]:
            h = h + self._noise[t]
        return h

    def bound(self) -> None:
        return None


@dataclass
class ScaledUncertainty:
    """``s h(x_t)``: any uncertainty model times a scale ``s > 0`` (``uncertainty.scale``).

    The noise is the inner model's, drawn from the same generator, times
    ``s``: a run at scale ``s`` sees exactly ``s`` times the ``h`` of the same
    run at scale 1 (same seed), whatever the kind of model.

    Parameters
    ----------
    inner : Uncertainty
        The unscaled model (``wing_rock_paper``, ``expression``, any other).
    scale : float
        ``s > 0``.
    """

    inner: Uncertainty
    scale: float

    def __post_init__(self) -> None:
        if not self.scale > 0.0:
            raise ValueError(f"the scale of an uncertainty must be positive, got {self.scale!r}")

    @property
    def m(self) -> int:
        return self.inner.m

    def reset(self, rng: np.random.Generator, steps: int) -> None:
        self.inner.reset(rng, steps)

    def deterministic(self, t: int, x: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(self.inner.deterministic(t, x), float)

    def __call__(self, t: int, x: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(self.inner(t, x), float)

    def bound(self) -> np.ndarray | None:
        """``s`` times the inner model's closed-form bound (None without one)."""
        b = self.inner.bound()
        return None if b is None else self.scale * np.asarray(b, float)
