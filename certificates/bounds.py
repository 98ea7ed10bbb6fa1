"""Disturbance bounds (``as:bounds_uncertainty``, ``e:overall_disturbance_bound``).

Paper definitions, for ``m`` inputs::

    W_bar   = sum_i W_bar_i^2      (the paper's W_bar; bounds.W_bar_sq_sum in the certificate)
    sigma   >= |phi_j(x)|        (sqrt(1 + n_L) for a bounded last activation)
    u^a_max = sqrt(W_bar) sigma   (|u^a|_2 <= |K|_F |phi|)
    w_max   >= |g(x) h(x)|        (delta_g |bound(h)|_2)
    w'_max  = delta_g u^a_max + w_max
    U'      = {|v|_inf <= u_max - u^a_max}

Refined, also sound: ``|u^a_i| = |K^(i)T phi| <= W_bar_i sigma`` per input,
so ``U'_i = u_max_i - W_bar_i sigma``; and ``|g v|_2`` over the box of
``v = u^a + h`` by its corners instead of ``delta_g |v|_2``.

Names in the certificate
------------------------
The config's ``adaptive.W_bar`` is the list of projection radii ``W_bar_i``;
the paper's scalar ``W_bar`` is the sum of their squares. The certificate's
``bounds`` section holds the latter as ``W_bar_sq_sum`` (``0.0625`` for
``W_bar: [0.25]``). ``bounds.W_bar`` is a deprecated alias of the same
value, kept for one release so that readers of earlier certificates keep
working; it is not the config's ``W_bar``, and it will be removed (the
section's ``deprecated`` entry says so in the file itself). Read
``bounds.W_bar_sq_sum``.

Every sound number here is computed in exact rational arithmetic from the
floats it depends on and rounded to the safe side last
(:mod:`certificates.rounding`): upper bounds up, the half-widths of ``U'``
down.  A bound on ``h`` given in the config (``uncertainty.bound: 0.3``) is
an *assumption*, not a proof: it is kept as the sound side, labelled
``assumed``, and checked against the tool's own samples of ``h`` (the
tripwire of :mod:`certificates.certificate` then refuses to certify what
rests on it when a sample beats it).

A scaled model (``uncertainty.scale`` s,
:class:`~controller.uncertainty.ScaledUncertainty`) is bounded through its
unscaled model: the sound side is ``s`` times the unscaled sound bound,
rounded up (a stated bound is read as a bound of the unscaled ``h`` and
scaled the same way), the empirical side and the witnesses ``s`` times the
unscaled ones; the method says so.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from controller.network import BOUNDED_ACTIVATIONS
from controller.uncertainty import ExpressionUncertainty, ScaledUncertainty, WingRockPaper

from .interval_arithmetic import Interval, grid_cells
from .rounding import add_up, float_down, float_up, frac, mul_up, sqrt_up, vector_norm_up
from .verified import norm2_upper


@dataclass(frozen=True)
class UncertaintyBound:
    """Per-input bounds of ``|h_i(x)|`` over ``X``: sound and empirical sides.

    ``assumed`` is True when the sound side is the config's stated bound
    (not proven by the tool); ``witness`` gives, per input, the sampled
    state where ``|h_i|`` is largest and that value (noise bound included).
    """

    sound: np.ndarray
    empirical: np.ndarray
    method: str
    assumed: bool = False
    witness: tuple = ()

    @property
    def beaten(self) -> list[int]:
        """Inputs whose sound side is below the sampled value (a broken bound)."""
        return [i for i, (s, e) in enumerate(zip(self.sound, self.empirical)) if e > s]

    def scaled(self, scale: float) -> UncertaintyBound:
        """The bound of ``scale * h``: the sound side times ``scale`` rounded up, the empirical side times ``scale``.

        Parameters
        ----------
        scale : float
            ``s > 0`` (``uncertainty.scale``).
        """
        if not scale > 0.0:
            raise ValueError(f"a scale must be positive, got {scale!r}")
        sound = np.array([mul_up(scale, float(v)) if np.isfinite(v) else float(v) for v in self.sound])
        empirical = np.array([scale * float(v) for v in self.empirical])
        witness = tuple({**w, "value": scale * float(w["value"])} for w in self.witness)
        method = (f"{self.method}; scaled by uncertainty.scale = {float(scale)!r}: the sound side is scale x the "
                  "unscaled bound rounded up, the empirical side scale x the unscaled one")
        return UncertaintyBound(sound, empirical, method, assumed=self.assumed, witness=witness)

    def to_dict(self) -> dict:
        return {"sound": [float(v) for v in self.sound], "empirical": [float(v) for v in self.empirical],
                "method": self.method, "assumed": bool(self.assumed), "witness": list(self.witness),
                "beaten_by_samples": self.beaten}




def _grid(x_min: np.ndarray, x_max: np.ndarray, budget: int = 40_000) -> np.ndarray:
    d = x_min.size
    n = max(2, int(round(budget ** (1.0 / d))))
    axes = [np.linspace(lo, hi, n) for lo, hi in zip(x_min, x_max)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)


def uncertainty_bound(
    model: WingRockPaper | ExpressionUncertainty | ScaledUncertainty,
    x_min: np.ndarray,
    x_max: np.ndarray,
    given: float | list[float] | None = None,
    cells: int = 16_384,
) -> UncertaintyBound:
    """``sup_{x in X} |h_i(x)|`` per input, including the noise bound.

    ``given`` (the config's ``uncertainty.bound`` when a number) is taken as
    the user's stated bound; ``None`` computes it (``bound: auto``):

    - ``wing_rock_paper``: each saturated feature is bounded by
      ``min(threshold, sup_X |feature|)`` (closed form on a box), so
      ``|h| <= amplitude sum_i |V0_i| min(...) + noise_bound``;
    - ``expression``: interval arithmetic on the expression over a grid of
      cells covering ``X`` (outward-rounded, hence sound).

    The empirical side is the largest value on a dense grid plus the noise
    bound (the truncated noise comes arbitrarily close to its bound).

    A :class:`~controller.uncertainty.ScaledUncertainty` ``s h`` is bounded
    as ``h`` (``given`` then bounds the unscaled ``h``), then scaled by
    :meth:`UncertaintyBound.scaled` (the sound side rounded up).
    """
    if isinstance(model, ScaledUncertainty):
        return uncertainty_bound(model.inner, x_min, x_max, given=given, cells=cells).scaled(model.scale)
    x_min = np.asarray(x_min, float)
    x_max = np.asarray(x_max, float)
    pts = _grid(x_min, x_max)
    if isinstance(model, WingRockPaper):
        m = 1
        sub = pts[:: max(1, len(pts) // 4000)]
        det = np.abs(np.array([float(model.V0 @ model.basis(x)) for x in sub]))
        k = int(np.argmax(det))
        empirical = np.array([abs(model.amplitude) * float(det[k]) + model.noise_bound])
        at = [sub[k]]
    else:
        m = model.m
        vals = np.column_stack([np.abs(np.broadcast_to(fn(pts), (len(pts),))) for fn in model.functions])
        vals = np.where(np.isfinite(vals), vals, -np.inf)
        ks = np.argmax(vals, axis=0)
        empirical = vals[ks, np.arange(m)] + model.noise_bound
        at = [pts[k] for k in ks]
    witness = tuple({"input": i, "x": [float(v) for v in at[i]], "value": float(empirical[i])} for i in range(m))
    if given is not None:
        sound = np.broadcast_to(np.asarray(given, float), (m,)).copy()
        return UncertaintyBound(sound, empirical, "assumed: the bound stated in the config (uncertainty.bound), "
                                "not proven; checked against sampled |h|", assumed=True, witness=witness)
    lo, hi = grid_cells(x_min, x_max, max(1, int(cells ** (1.0 / x_min.size))))
    if isinstance(model, WingRockPaper):
        sound = np.array([add_up(mul_up(abs(model.amplitude), _wing_rock_sup(model, lo, hi)), model.noise_bound)])
        method = (
            f"interval arithmetic over {len(lo)} cells of X: |amplitude| sup |V0^T sat(varsigma'(x))| + noise_bound"
        )
        return UncertaintyBound(sound, empirical, method, witness=witness)
    sound = np.empty(m)
    for i, fn in enumerate(model.functions):
        iv = fn.interval(lo, hi)
        sound[i] = add_up(float(np.max(np.maximum(np.abs(iv.lo), np.abs(iv.hi)))), model.noise_bound)
    method = f"interval arithmetic over {len(lo)} cells of X + noise_bound"
    return UncertaintyBound(sound, empirical, method, witness=witness)


def _wing_rock_sup(model: WingRockPaper, lo: np.ndarray, hi: np.ndarray) -> float:
    """``sup |V0^T sat(varsigma'(x))|`` over the union of the cells ``[lo, hi]`` (sound)."""
    delta = Interval(lo[:, 0], hi[:, 0])
    p = Interval(lo[:, 1], hi[:, 1])
    one = Interval(np.ones(len(lo)), np.ones(len(lo)))
    feats = [one, delta, p, delta.f_abs() * p, p.f_abs() * p, delta.power(3)]
    thr = model.saturation
    total = Interval(np.zeros(len(lo)), np.zeros(len(lo)))
    for v, f in zip(model.V0, feats):
        # sat is monotone: clip the endpoints.
        sat = Interval(np.clip(f.lo, -thr, thr), np.clip(f.hi, -thr, thr))
        c = Interval.point(float(v))
        total = total + c * sat
    return float(np.max(np.maximum(np.abs(total.lo), np.abs(total.hi))))


def sigma_bound(activations: tuple[str, ...] | list[str], n_last: int) -> float:
    """``sigma = sqrt(1 + n_L)``: ``|phi| <= sigma`` for every retrained network.

    Holds whenever the last hidden activation maps into ``[-1, 1]`` (tanh,
    sigmoid), whatever the weights, so it survives every retraining.
    """
    if activations[-1] not in BOUNDED_ACTIVATIONS:
        raise ValueError(
            f"the last hidden activation {activations[-1]!r} is unbounded: |phi| has no bound valid for "
            f"every retrained network (Assumption 2); use tanh or sigmoid"
        )
    return sqrt_up(1 + int(n_last))


def _max_norm_box(B: np.ndarray, radius: np.ndarray) -> float:
    """``max |B v|_2`` over ``|v_i| <= radius_i`` (a convex maximum: at a corner), rounded up.

    Exact: ``|B v|^2`` at each corner in rational arithmetic, then a checked
    square root.  Beyond 16 inputs, ``|B|_2 |radius|_2`` (both proven).
    """
    B = np.asarray(B, float)
    radius = np.asarray(radius, float)
    m = radius.size
    if m > 16:
        return mul_up(norm2_upper(B), sqrt_up(sum(frac(float(r)) ** 2 for r in radius)))
    Bq = [[frac(float(v)) for v in row] for row in B]
    rq = [frac(float(r)) for r in radius]
    best = Fraction(0)
    for signs in itertools.product((-1, 1), repeat=m):
        v = [s * r for s, r in zip(signs, rq)]
        sq = sum((sum((row[j] * v[j] for j in range(m)), Fraction(0)) ** 2 for row in Bq), Fraction(0))
        best = max(best, sq)
    return sqrt_up(best)


#: What the certificate says of its deprecated key ``bounds.W_bar``.
DEPRECATED_W_BAR = ("deprecated alias of W_bar_sq_sum (the same value: sum_i W_bar_i^2 of adaptive.W_bar, not the "
                    "config's W_bar itself); kept for one release, then removed: read W_bar_sq_sum")


@dataclass(frozen=True)
class DisturbanceBounds:
    """The constants of ``e:overall_disturbance_bound`` for one controller.

    ``ua_max_i`` (per input, refined) and ``u_prime`` (per input, refined)
    are what the design uses; the paper's scalar definitions are kept for
    the certificate's ``bounds`` section. ``W_bar_sq_sum`` is the paper's
    ``W_bar = sum_i W_bar_i^2`` (rounded up; 0 for tube MPC), not the
    config's per-input ``W_bar_i``.
    """

    sigma: float
    W_bar_sq_sum: float
    ua_max: float
    delta_g: float
    w_max: float
    w_prime_max: float
    u_prime_max: np.ndarray
    h_bound: np.ndarray
    ua_max_i: np.ndarray
    u_prime: np.ndarray
    w_max_refined: float
    w_prime_max_refined: float
    notes: list[str] = field(default_factory=list)

    @property
    def W_bar(self) -> float:
        """Deprecated alias of :attr:`W_bar_sq_sum` (the sum of squares, not the config's ``W_bar_i``)."""
        return self.W_bar_sq_sum

    def to_dict(self) -> dict:
        """The certificate's ``bounds`` section.

        ``W_bar_sq_sum`` is ``sum_i W_bar_i^2``; ``W_bar`` is a deprecated alias of
        it (the same number), listed under ``deprecated`` with what to read instead.
        """
        lst = lambda a: [float(v) for v in np.atleast_1d(a)]  # noqa: E731
        return {
            "sigma": self.sigma,
            "W_bar_sq_sum": self.W_bar_sq_sum,
            "W_bar": self.W_bar_sq_sum,
            "deprecated": {"W_bar": DEPRECATED_W_BAR},
            "ua_max": self.ua_max,
            "delta_g": self.delta_g,
            "w_max": self.w_max,
            "w_prime_max": self.w_prime_max,
            "u_prime_max": lst(self.u_prime_max),
            "h_bound": lst(self.h_bound),
            "refined": {
                "ua_max": lst(self.ua_max_i),
                "u_prime_max": lst(self.u_prime),
                "w_max": self.w_max_refined,
                "w_prime_max": self.w_prime_max_refined,
                "used_in": [
                    "U' of the tracking MPC and of the governor (per input u_max_i - W_bar_i sigma)",
                    "the matched disturbance set W' = {B v : |v_i| <= ua_max_i + h_bound_i}",
                ],
            },
        }


def disturbance_bounds(
    B: np.ndarray | None,
    u_max: np.ndarray,
    W_bar_i: np.ndarray | None,
    sigma: float | None,
    h_bound: np.ndarray,
    delta_g: float | None = None,
) -> DisturbanceBounds:
    """Bounds for a learning controller (``W_bar_i``, ``sigma``) or tube MPC (``None``).

    ``B`` is the constant ``g``; for a state-dependent ``g`` pass ``B=None``
    and a sound ``delta_g >= sup_X |g(x)|_2`` (the refined bounds then use
    ``delta_g |v|_2``).
    """
    u_max = np.asarray(u_max, float)
    h_bound = np.asarray(h_bound, float)
    m = u_max.size
    if B is not None:
        B = np.asarray(B, float)
        delta_g = norm2_upper(B)
    delta_g = float(delta_g)
    if W_bar_i is None:
        W_bar, sig, ua, ua_i = 0.0, 0.0, 0.0, np.zeros(m)
    else:
        W_bar_i = np.broadcast_to(np.asarray(W_bar_i, float), (m,))
        W_bar_q = sum((frac(float(w)) ** 2 for w in W_bar_i), Fraction(0))
        W_bar = float_up(W_bar_q)
        sig = float(sigma)
        ua = mul_up(sqrt_up(W_bar_q), sig)
        ua_i = np.array([mul_up(w, sig) for w in W_bar_i])
    w_max = mul_up(delta_g, vector_norm_up(h_bound))
    if B is not None:
        w_max_ref = _max_norm_box(B, h_bound)
        w_prime_ref = _max_norm_box(B, np.array([add_up(a, h) for a, h in zip(ua_i, h_bound)]))
    else:
        w_max_ref = w_max
        w_prime_ref = mul_up(delta_g, vector_norm_up([add_up(a, h) for a, h in zip(ua_i, h_bound)]))
    return DisturbanceBounds(
        sigma=sig,
        W_bar_sq_sum=W_bar,
        ua_max=ua,
        delta_g=delta_g,
        w_max=w_max,
        w_prime_max=float_up(frac(delta_g) * frac(ua) + frac(w_max)),
        u_prime_max=np.array([float_down(frac(float(u)) - frac(ua)) for u in u_max]),
        h_bound=h_bound,
        ua_max_i=ua_i,
        u_prime=np.array([float_down(frac(float(u)) - frac(float(a))) for u, a in zip(u_max, ua_i)]),
        w_max_refined=w_max_ref,
        w_prime_max_refined=w_prime_ref,
    )
