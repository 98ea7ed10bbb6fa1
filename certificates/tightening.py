"""Disturbance sets, outer approximations of the minimal RPI set, tightening.

The reference governor (paper label ``e:reference_governor``) plans on the
nominal linear prior ``x+ = A x + B u`` with tightened sets ``X_r`` and
``U_r``, following the tube MPC of Mayne et al.: with the ancillary feedback
``u = v + K e`` the error ``e = x - x^r`` obeys ``e+ = A_K e + w``,
``A_K = A + B K``, ``w in W'`` (``e:overall_disturbance_bound``). If ``Z`` is
robust positively invariant (RPI) for these error dynamics,

    X_r = X (-) Z,        U_r = U' (-) K Z

keep the true state in ``X`` and the true input in ``U'``. This module gives

- disturbance sets with vectorised support functions: :class:`MatchedBox`
  (``{B v : |v_i| <= r_i}``, the tighter set in ``range(g)``, see DESIGN 4),
  :class:`Ball` (the paper's ``W'``) and :class:`BoxSet`;
- :func:`minimal_rpi_outer`, a sound outer epsilon-approximation ``Z`` of the
  minimal RPI set ``F_inf = sum_{i >= 0} A_K^i W`` (two methods), and
  :func:`verify_rpi`, its independent re-check;
- :func:`tighten_box` and :func:`tighten_inputs`, ``X_r`` and ``U_r`` with
  reasons in numbers when no tube fits.

Everything works with support functions, so no vertex enumeration is needed
beyond the ``2^m`` corners of an input box.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Protocol, Sequence, runtime_checkable

import numpy as np
from scipy.linalg import solve_discrete_lyapunov

from .exact import exact_psd, rational_matmul, to_rational
from .polytope import Box, HPolytope, as_directions, convex_hull_2d
from .rounding import float_down, float_up, sqrt_up
from .verified import Dyadic, ProofFailed, dyadic_psd_rounded, inverse_form_upper, lambda_max_upper_dyadic

__all__ = [
    "DisturbanceSet",
    "MatchedBox",
    "Ball",
    "BoxSet",
    "RPISet",
    "RPIVerification",
    "Tightened",
    "minimal_rpi_outer",
    "verify_rpi",
    "tighten_box",
    "tighten_inputs",
    "exact_closed_loop",
]

# alpha (Rakovic), lam and rho (ellipsoid) are proven exactly when Z is built
# (exact A_K^s by repeated squaring, exact support of W, exact LDL^T), and
# rounded up as the last operation; verify_rpi re-checks them independently.
_FEAS_TOL = 1e-12


# --------------------------------------------------------------------------
# Disturbance sets
# --------------------------------------------------------------------------


@runtime_checkable
class DisturbanceSet(Protocol):
    """What :func:`minimal_rpi_outer` needs from a disturbance set ``W``."""

    @property
    def dim(self) -> int: ...

    def support(self, a: np.ndarray) -> np.ndarray | float: ...

    def max_norm_after(self, M: np.ndarray, P: np.ndarray) -> float: ...

    def max_norm_after_upper(self, M, P: np.ndarray) -> float: ...


def exact_closed_loop(A, B, K) -> np.ndarray:
    """The exact ``A + B K`` (object array of Fractions) of float matrices at their binary values.

    Pass it as ``A_K`` to :func:`minimal_rpi_outer` and :func:`verify_rpi` so that
    the RPI proof is about the true error dynamics, not about ``fl(A + B K)``.
    """
    return (Dyadic.of(np.asarray(A, float)) + Dyadic.of(np.asarray(B, float))
            @ Dyadic.of(np.atleast_2d(np.asarray(K, float)))).to_fractions()


def _exact_matrix(M) -> Dyadic:
    """An exact matrix (floats at their binary value, dyadic Fractions, Dyadic) as a Dyadic."""
    try:
        return Dyadic.of(M)
    except ValueError as exc:
        raise ValueError(f"A_K must have dyadic entries (floats, or exact sums and products of floats): {exc}") from exc


def _max_sq_P_norm_exact(V: Dyadic, M: Dyadic, P) -> Fraction:
    """``max_k (M v_k)^T P (M v_k)`` exactly over the rows ``v_k`` of ``V``."""
    Z = V @ M.T
    Pd = Dyadic.of(np.asarray(P, float))
    q = ((Z @ Pd) * Z)
    sums = [sum((int(v) for v in row), 0) for row in q.m]
    return Fraction(max(sums)) * Fraction(2) ** q.e


def _polytope_norm_upper(V: Dyadic, M, P) -> float:
    """A float ``>= max_k |P^{1/2} M v_k|`` (exact maximum, square root rounded up)."""
    return sqrt_up(max(_max_sq_P_norm_exact(V, _exact_matrix(M), P), Fraction(0)))


def _box_corners(radius: np.ndarray) -> np.ndarray:
    m = radius.size
    if m > 12:
        raise ValueError(f"refusing to enumerate 2^{m} corners (m <= 12)")
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=m))).reshape(-1, m)
    return signs * radius


def _max_p_norm(points: np.ndarray, P: np.ndarray) -> float:
    """``max_k |P^{1/2} x_k|_2 = max_k sqrt(x_k^T P x_k)`` over rows of ``points``."""
    q = np.einsum("ki,ij,kj->k", points, P, points)
    return float(np.sqrt(max(0.0, float(np.max(q)))))


@dataclass(frozen=True, eq=False)
class MatchedBox:
    """Matched disturbance ``{B v : |v_i| <= radius_i}`` in ``range(B)``.

    For a constant input matrix ``g = B`` the disturbance of the paper
    (``g h`` plus the adaptive error) lies in ``range(g)``; this set is then
    a sound and tighter alternative to the ball ``W'`` (DESIGN 4). It has an
    empty interior when ``m < d``, so the Rakovic et al. alpha condition
    never holds for it and :func:`minimal_rpi_outer` uses the ellipsoidal
    tail.

    Parameters
    ----------
    B : ndarray, shape (d, m)
    radius : ndarray, shape (m,)
        Nonnegative half-widths of the box of ``v``.
    """

    B: np.ndarray
    radius: np.ndarray

    def __post_init__(self) -> None:
        B = np.atleast_2d(np.asarray(self.B, dtype=float))
        if B.ndim != 2:
            raise ValueError("B must have shape (d, m)")
        r = np.asarray(self.radius, dtype=float).reshape(-1)
        if r.size == 1 and B.shape[1] > 1:
            r = np.full(B.shape[1], float(r[0]))
        if r.size != B.shape[1]:
            raise ValueError(f"radius has {r.size} entries, B has {B.shape[1]} columns")
        if np.any(r < 0) or not np.all(np.isfinite(r)):
            raise ValueError("radius must be finite and nonnegative")
        B = B.copy()
        B.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "radius", r)

    @property
    def dim(self) -> int:
        """State dimension ``d``."""
        return int(self.B.shape[0])

    @property
    def is_degenerate(self) -> bool:
        """True when the set has an empty interior in ``R^d``."""
        return bool(np.linalg.matrix_rank(self.B * (self.radius > 0)) < self.dim)

    def support(self, a: np.ndarray) -> np.ndarray | float:
        """``h(a) = sum_i radius_i |B_i^T a|`` (``B_i`` the i-th column).

        Parameters
        ----------
        a : array_like, shape (k, d) or (d,)
        """
        dirs, single = as_directions(a, self.dim)
        out = np.abs(dirs @ self.B) @ self.radius
        return float(out[0]) if single else out

    def vertices(self) -> np.ndarray:
        """Images ``B v`` of the ``2^m`` corners of the v-box, shape (2^m, d)."""
        return _box_corners(self.radius) @ self.B.T

    def max_norm_after(self, M: np.ndarray, P: np.ndarray) -> float:
        """``max_{w in W} |P^{1/2} M w|_2``, exact by the ``2^m`` corners.

        A convex function attains its maximum over a polytope at a vertex.

        Parameters
        ----------
        M : ndarray, shape (d, d)
        P : ndarray, shape (d, d), symmetric positive definite
        """
        return _max_p_norm(self.vertices() @ np.asarray(M, dtype=float).T, P)

    def vertices_exact(self) -> Dyadic:
        """The ``2^m`` vertex images ``B v`` exactly (rows)."""
        return Dyadic.of(_box_corners(self.radius)) @ Dyadic.of(self.B).T

    def max_norm_after_upper(self, M, P: np.ndarray) -> float:
        """A proven float ``>= max_{w in W} |P^{1/2} M w|_2``: the exact maximum over the exact vertices, rounded up.

        ``M`` may be exact (Fractions with power-of-two denominators, a
        :class:`~certificates.verified.Dyadic`) or floats (exact binary values).
        """
        return _polytope_norm_upper(self.vertices_exact(), M, P)


@dataclass(frozen=True, eq=False)
class Ball:
    """Euclidean ball ``{w : |w|_2 <= radius}`` (the paper's ``W'``).

    No ``vertices()``: a ball is not a polytope.

    Parameters
    ----------
    radius : float
        ``w'_max = delta_g u^a_max + w_max`` of ``e:overall_disturbance_bound``.
    d : int
    """

    radius: float
    d: int

    def __post_init__(self) -> None:
        if not (np.isfinite(self.radius) and self.radius >= 0):
            raise ValueError("radius must be finite and nonnegative")
        if int(self.d) < 1:
            raise ValueError("d must be >= 1")
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "d", int(self.d))

    @property
    def dim(self) -> int:
        """Dimension ``d``."""
        return self.d

    def support(self, a: np.ndarray) -> np.ndarray | float:
        """``h(a) = radius |a|_2``."""
        dirs, single = as_directions(a, self.d)
        out = self.radius * np.linalg.norm(dirs, axis=1)
        return float(out[0]) if single else out

    def max_norm_after(self, M: np.ndarray, P: np.ndarray) -> float:
        """``radius * sigma_max(P^{1/2} M) = radius sqrt(lambda_max(M^T P M))``."""
        M = np.asarray(M, dtype=float)
        G = M.T @ P @ M
        lam = float(np.max(np.linalg.eigvalsh(0.5 * (G + G.T))))
        return self.radius * math.sqrt(max(lam, 0.0))

    def max_norm_after_upper(self, M, P: np.ndarray) -> float:
        """A proven float ``>= radius |P^{1/2} M|_2``: ``lambda_max(M^T P M)`` of the exact matrix bounded exactly."""
        Md = _exact_matrix(M)
        G = (Md.T @ Dyadic.of(np.asarray(P, float)) @ Md).sym()
        lam = max(Fraction(lambda_max_upper_dyadic(G)), Fraction(0))
        return float_up(Fraction(self.radius) * Fraction(sqrt_up(lam)))


@dataclass(frozen=True, eq=False)
class BoxSet(Box):
    """Full-dimensional box disturbance ``{lo <= w <= hi}`` with H-form.

    Used for the published example of Rakovic et al. (2005), where ``W`` is
    the unit infinity-norm ball. Requires ``lo < hi`` componentwise.

    Parameters
    ----------
    lo, hi : ndarray, shape (d,)
    """

    def __post_init__(self) -> None:
        super().__post_init__()
        if np.any(self.lo >= self.hi):
            raise ValueError("BoxSet must be full-dimensional (lo < hi); use MatchedBox for degenerate sets")

    def hrep(self) -> tuple[np.ndarray, np.ndarray]:
        """``(F, g)`` with ``W = {w : F w <= g}``, ``F = [I; -I]``."""
        P = self.to_hpolytope()
        return np.array(P.A), np.array(P.b)

    def max_norm_after(self, M: np.ndarray, P: np.ndarray) -> float:
        """``max_{w in W} |P^{1/2} M w|_2``, exact by the ``2^d`` corners."""
        return _max_p_norm(self.vertices() @ np.asarray(M, dtype=float).T, P)

    def vertices_exact(self) -> Dyadic:
        """The ``2^d`` corners (floats, exact)."""
        return Dyadic.of(self.vertices())

    def max_norm_after_upper(self, M, P: np.ndarray) -> float:
        """A proven float ``>= max_{w in W} |P^{1/2} M w|_2`` (exact maximum over the corners, rounded up)."""
        return _polytope_norm_upper(self.vertices_exact(), M, P)


def _origin_interior(W: object) -> bool:
    if not hasattr(W, "hrep"):
        return False
    _, g = W.hrep()  # type: ignore[attr-defined]
    return bool(np.all(np.asarray(g) > 0))


# --------------------------------------------------------------------------
# Minimal RPI set
# --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class RPISet:
    """Sound outer epsilon-approximation ``Z`` of the minimal RPI set.

    ``Z`` is RPI for ``e+ = A_K e + w``, ``w in W``, contains
    ``F_inf = sum_{i >= 0} A_K^i W`` and lies in ``F_inf (+) eps B_inf``.

    Attributes
    ----------
    A_K : ndarray, shape (d, d)
    W : disturbance set
    method : {"rakovic2005", "ellipsoidal_tail"}
    s : int
        Number of terms of ``F_s = sum_{i<s} A_K^i W``.
    alpha : float or None
        Rakovic et al.'s ``alpha`` (``A_K^s W subset alpha W``), the exact
        value rounded up; None for the ellipsoidal tail.
    P : ndarray (d, d) or None
        Shape matrix of the tail ellipsoid ``{e : e^T P e <= rho^2}``.
    lam : float or None
        Contraction ``A_K^T P A_K < lam^2 P`` (proven exactly).
    r_s : float or None
        A proven upper bound of ``max_{w in W} |P^{1/2} A_K^s w|``.
    rho : float or None
        Tail radius ``r_s / (1 - lam)`` (exact quotient rounded up).
    eps : float
        Requested accuracy (infinity norm, state units).
    """

    A_K: np.ndarray
    W: DisturbanceSet
    method: str
    s: int
    alpha: float | None
    P: np.ndarray | None
    lam: float | None
    r_s: float | None
    rho: float | None
    eps: float
    _powers: np.ndarray = field(repr=False)
    _P_inv: np.ndarray | None = field(default=None, repr=False)
    _A_exact: Dyadic | None = field(default=None, repr=False)

    @property
    def A_K_exact(self) -> Dyadic:
        """The exact closed-loop matrix the proofs are about (``A_K`` at its binary value unless given exactly)."""
        return self._A_exact if self._A_exact is not None else Dyadic.of(self.A_K)

    @property
    def dim(self) -> int:
        """State dimension ``d``."""
        return int(self.A_K.shape[0])

    def _fs_support(self, dirs: np.ndarray) -> np.ndarray:
        # (A_K^i)^T a for all i < s at once: row form a^T A_K^i.
        s, d = self._powers.shape[0], self.dim
        if s == 0:
            return np.zeros(len(dirs))
        rotated = np.matmul(dirs[None, :, :], self._powers)  # (s, k, d)
        vals = np.asarray(self.W.support(rotated.reshape(-1, d)), dtype=float).reshape(s, len(dirs))
        return vals.sum(axis=0)

    def support(self, a: np.ndarray) -> np.ndarray | float:
        """Support function ``h_Z``.

        - rakovic2005: ``h_Z(a) = (1 - alpha)^{-1} sum_{i<s} h_W((A_K^i)^T a)``;
        - ellipsoidal_tail: ``h_Z(a) = sum_{i<s} h_W((A_K^i)^T a) + rho |P^{-1/2} a|``.

        Parameters
        ----------
        a : array_like, shape (k, d) or (d,)
        """
        dirs, single = as_directions(a, self.dim)
        fs = self._fs_support(dirs)
        if self.method == "rakovic2005":
            assert self.alpha is not None
            out = fs / (1.0 - self.alpha)
        else:
            assert self._P_inv is not None and self.rho is not None
            q = np.einsum("ki,ij,kj->k", dirs, self._P_inv, dirs)
            out = fs + self.rho * np.sqrt(np.maximum(q, 0.0))
        return float(out[0]) if single else out

    def support_upper(self, a: np.ndarray) -> np.ndarray | float:
        """A proven upper bound of ``h_Z(a)`` for each row of ``a`` (the sound side of :meth:`support`).

        - ``F_s`` part ``sum_{i<s} h_W((A_K^i)^T a)``: the rows ``a^T A_K^i`` in
          outward-rounded interval arithmetic on the exact ``A_K`` (enclosed
          in floats), the support of ``W`` bounded above on each interval, the
          sum rounded up; if the intervals come out wide (wrapping), the same
          sum exactly (:class:`~certificates.verified.Dyadic` rows);
        - rakovic2005: that bound divided by ``1 - alpha``, exactly, rounded up;
        - ellipsoidal_tail: plus ``rho sqrt(t)`` with ``t >= a^T P^{-1} a``
          proven by the exact Schur test ``[[t, a^T], [a, P]] >= 0``; the sum
          exact, rounded up.

        Parameters
        ----------
        a : array_like, shape (k, d) or (d,)

        Returns
        -------
        ndarray (k,) or float
        """
        dirs, single = as_directions(a, self.dim)
        fs = _fs_support_upper(self.A_K_exact, self.W, dirs, self.s)
        out = np.empty(len(dirs))
        for j, a_j in enumerate(dirs):
            if self.method == "rakovic2005":
                assert self.alpha is not None
                out[j] = float_up(Fraction(fs[j]) / (1 - Fraction(self.alpha)))
            else:
                assert self.P is not None and self.rho is not None
                t = inverse_form_upper(self.P, a_j)
                out[j] = float_up(Fraction(fs[j]) + Fraction(self.rho) * Fraction(sqrt_up(t)))
        return float(out[0]) if single else out

    def outer_polytope(self, n_directions: int | None = None) -> HPolytope:
        """A polytope containing ``Z``: supporting half-spaces of ``Z``.

        Directions: ``+-e_i`` plus, in 2-D, ``n_directions`` (default 64)
        equally spaced angles; in ``d > 2``, ``+-(e_i +- e_j)/sqrt(2)`` and,
        when ``n_directions`` is given, that many seeded random unit
        directions.

        Returns
        -------
        HPolytope
            ``{x : D x <= h_Z(D)}``.
        """
        D = _outer_directions(self.dim, n_directions)
        return HPolytope(D, np.asarray(self.support(D)))

    def vertices_2d(self, n_directions: int = 256) -> np.ndarray:
        """Vertices of a polygon for ``Z`` (2-D only), counter-clockwise.

        For rakovic2005 with a polytopic ``W`` this is ``Z`` itself, built as
        ``(1 - alpha)^{-1}`` times the Minkowski sum of the polygons
        ``A_K^i W`` (convex hull after each addition). For the ellipsoidal
        tail ``Z`` is not a polytope and the vertices are those of
        :meth:`outer_polytope` with ``n_directions`` directions (an outer
        polygon).
        """
        if self.dim != 2:
            raise ValueError("vertices_2d() needs d == 2")
        if self.method == "rakovic2005" and hasattr(self.W, "vertices"):
            assert self.alpha is not None
            V = np.asarray(self.W.vertices())  # type: ignore[attr-defined]
            poly = np.zeros((1, 2))
            for Ai in self._powers:
                summed = (poly[:, None, :] + (V @ Ai.T)[None, :, :]).reshape(-1, 2)
                poly = convex_hull_2d(summed, tol=1e-12)
            return poly / (1.0 - self.alpha)
        return self.outer_polytope(n_directions).vertices()

    def to_dict(self) -> dict:
        """Plain-float summary (JSON-ready), with the half-widths ``h_Z(+-e_i)`` (float) and their proven upper bounds."""
        eye = np.eye(self.dim)
        return {
            "method": self.method,
            "s": int(self.s),
            "alpha": None if self.alpha is None else float(self.alpha),
            "lam": None if self.lam is None else float(self.lam),
            "r_s": None if self.r_s is None else float(self.r_s),
            "rho": None if self.rho is None else float(self.rho),
            "eps": float(self.eps),
            "h_Z_plus_e": [float(v) for v in np.asarray(self.support(eye))],
            "h_Z_minus_e": [float(v) for v in np.asarray(self.support(-eye))],
            "h_Z_plus_e_upper": [float(v) for v in np.asarray(self.support_upper(eye))],
            "h_Z_minus_e_upper": [float(v) for v in np.asarray(self.support_upper(-eye))],
        }


def _next_up(x: np.ndarray) -> np.ndarray:
    return np.nextafter(x, np.inf)


def _next_down(x: np.ndarray) -> np.ndarray:
    return np.nextafter(x, -np.inf)


def _interval_mul(xl, xh, yl, yh) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of ``[xl, xh] * [yl, yh]`` (IEEE products are correctly rounded: one ulp outward covers them)."""
    p = np.stack(np.broadcast_arrays(xl * yl, xl * yh, xh * yl, xh * yh))
    p = np.where(np.isnan(p), np.inf, p)
    return _next_down(p.min(axis=0)), _next_up(p.max(axis=0))


def _rows_times(rl, rh, Al, Ah) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of ``r A`` for rows ``r in [rl, rh]`` (k, d) and ``A in [Al, Ah]`` (d, d), term by term."""
    k, d = rl.shape
    lo = np.zeros((k, Al.shape[1]))
    hi = np.zeros((k, Al.shape[1]))
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow gives +-inf (or NaN), which callers test for
        for t in range(d):
            pl, ph = _interval_mul(rl[:, t:t + 1], rh[:, t:t + 1], Al[t][None, :], Ah[t][None, :])
            lo, hi = _next_down(lo + pl), _next_up(hi + ph)
    return lo, hi


def _hw_upper_interval(W, rl, rh) -> np.ndarray | None:
    """Upper bounds of ``max_{c in [rl, rh]} h_W(c)`` per row; None for an unknown W."""
    if isinstance(W, MatchedBox):
        total = np.zeros(len(rl))
        for j in range(W.B.shape[1]):
            yl, yh = _rows_times(rl, rh, W.B[:, j:j + 1], W.B[:, j:j + 1])
            mag = np.maximum(np.abs(yl[:, 0]), np.abs(yh[:, 0]))
            total = _next_up(total + _next_up(mag * float(W.radius[j])))
        return total
    if isinstance(W, Ball):
        sq = np.zeros(len(rl))
        for t in range(rl.shape[1]):
            m = np.maximum(np.abs(rl[:, t]), np.abs(rh[:, t]))
            sq = _next_up(sq + _next_up(m * m))
        return _next_up(_next_up(np.sqrt(sq)) * W.radius)
    if isinstance(W, Box):
        total = np.zeros(len(rl))
        for t in range(rl.shape[1]):
            cand = [rl[:, t] * W.hi[t], rh[:, t] * W.hi[t], rl[:, t] * W.lo[t], rh[:, t] * W.lo[t]]
            total = _next_up(total + _next_up(np.max(np.stack(cand), axis=0)))
        return total
    return None


def _hw_exact_upper(W, row: Dyadic) -> Fraction:
    """An exact rational ``>= h_W(c)`` for an exact row ``c`` (equal to it for polytopic W)."""
    c = row.to_fractions().reshape(-1)
    if isinstance(W, MatchedBox):
        Bq = Dyadic.of(W.B).to_fractions()
        return sum((Fraction(float(W.radius[j])) * abs(sum((c[t] * Bq[t, j] for t in range(len(c))), Fraction(0)))
                    for j in range(Bq.shape[1])), Fraction(0))
    if isinstance(W, Ball):
        return Fraction(W.radius) * Fraction(sqrt_up(sum((v * v for v in c), Fraction(0))))
    if isinstance(W, Box):
        return sum((max(v * Fraction(float(h)), v * Fraction(float(lo))) for v, lo, h in zip(c, W.lo, W.hi)), Fraction(0))
    raise TypeError(f"no proven support function for a disturbance set of type {type(W).__name__}")


def _fs_support_upper(A_exact: Dyadic, W, dirs: np.ndarray, s: int) -> np.ndarray:
    """Proven upper bounds of ``sum_{i<s} h_W((A_K^i)^T a)`` for the rows ``a`` of ``dirs``."""
    k = len(dirs)
    if s == 0:
        return np.zeros(k)
    Al, Ah = A_exact.float_bounds()
    rl, rh = dirs.astype(float).copy(), dirs.astype(float).copy()
    total = np.zeros(k)
    ok = True
    for i in range(s):
        h = _hw_upper_interval(W, rl, rh)
        if h is None:
            raise TypeError(f"no proven support function for a disturbance set of type {type(W).__name__}")
        total = _next_up(total + h)
        if i + 1 < s:
            rl, rh = _rows_times(rl, rh, Al, Ah)
            if not (np.all(np.isfinite(rl)) and np.all(np.isfinite(rh))):
                ok = False
                break
    if ok and np.all(np.isfinite(total)):
        # Tight enough? Compare with the float sum (a non-rigorous estimate, used only to choose the method).
        est = _float_fs_support(A_exact.to_float(), W, dirs, s)
        if np.all(total <= est + 1e-9 * np.maximum(np.abs(est), 1e-300) + 1e-300):
            return total
    # Wide intervals: the exact sum (exact rows a^T A_K^i, exact support of W, rounded up at the end).
    out = np.empty(k)
    for j, a in enumerate(dirs):
        row = Dyadic.of(a.reshape(1, -1))
        acc = Fraction(0)
        for i in range(s):
            acc += _hw_exact_upper(W, row)
            if i + 1 < s:
                row = row @ A_exact
        out[j] = float_up(acc)
    return out


def _float_fs_support(A_K: np.ndarray, W, dirs: np.ndarray, s: int) -> np.ndarray:
    total = np.zeros(len(dirs))
    rows = dirs.copy()
    for _ in range(s):
        total += np.asarray(W.support(rows), float).reshape(-1)
        rows = rows @ A_K
    return total


def _outer_directions(d: int, n_directions: int | None) -> np.ndarray:
    eye = np.eye(d)
    rows = [eye, -eye]
    if d == 2:
        n = 64 if n_directions is None else int(n_directions)
        theta = 2.0 * np.pi * np.arange(n) / n
        rows.append(np.column_stack([np.cos(theta), np.sin(theta)]))
    elif d > 2:
        for i, j in itertools.combinations(range(d), 2):
            for si, sj in itertools.product((1.0, -1.0), repeat=2):
                v = np.zeros(d)
                v[i], v[j] = si, sj
                rows.append((v / math.sqrt(2.0))[None, :])
        if n_directions:
            rng = np.random.default_rng(0)
            R = rng.standard_normal((int(n_directions), d))
            rows.append(R / np.linalg.norm(R, axis=1, keepdims=True))
    return np.vstack(rows)


def _spectral_radius(A: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def _powers_upto(A: np.ndarray, s: int) -> np.ndarray:
    d = A.shape[0]
    out = np.empty((s, d, d))
    cur = np.eye(d)
    for i in range(s):
        out[i] = cur
        cur = cur @ A
    return out


def _rakovic_alpha_exact(A_exact: Dyadic, W, s: int) -> Fraction:
    """``max_j h_W((A_K^s)^T f_j) / g_j`` exactly (``A_K^s`` by repeated squaring, box support closed form)."""
    F, g = W.hrep()
    As = A_exact.power(s)
    C = (Dyadic.of(np.atleast_2d(F)) @ As).to_fractions()  # rows f_j^T A_K^s
    lo = [Fraction(float(v)) for v in W.lo]
    hi = [Fraction(float(v)) for v in W.hi]
    worst = Fraction(0)
    for row, g_j in zip(C, g):
        h = sum((max(c * h_i, c * l_i) for c, l_i, h_i in zip(row, lo, hi)), Fraction(0))
        worst = max(worst, h / Fraction(float(g_j)))
    return worst


def _rakovic(A_K: np.ndarray, W: BoxSet, eps: float, s_max: int, A_exact: Dyadic) -> RPISet:
    d = A_K.shape[0]
    F, g = W.hrep()
    eye = np.vstack([np.eye(d), -np.eye(d)])
    cum = np.zeros(2 * d)  # sum_{i<s} h_W(+-(A_K^i)^T e_j)
    Ai = np.eye(d)  # A_K^{s-1} at the top of the loop
    last = (np.nan, np.nan)
    for s in range(1, s_max + 1):
        cum = cum + np.asarray(W.support(eye @ Ai))  # rows e_j^T A^{s-1} = ((A^{s-1})^T e_j)^T
        Ai = Ai @ A_K  # now A_K^s
        alpha = float(np.max(np.asarray(W.support(F @ Ai)) / g))
        M = float(np.max(cum))
        last = (alpha, M)
        if alpha < 1.0 and alpha / (1.0 - alpha) * M <= eps:
            # Proven: alpha_rec >= the exact max_j h_W((A_K^s)^T f_j) / g_j (rounded up).
            alpha_rec = float_up(_rakovic_alpha_exact(A_exact, W, s))
            if not alpha_rec < 1.0:
                continue
            return RPISet(A_K=_ro(A_K), W=W, method="rakovic2005", s=s, alpha=alpha_rec, P=None,
                          lam=None, r_s=None, rho=None, eps=float(eps),
                          _powers=_ro(_powers_upto(A_K, s)), _A_exact=A_exact)
    alpha, M = last
    raise ValueError(
        f"rakovic2005: alpha/(1-alpha) M(s) <= eps = {eps:g} not reached within s_max = {s_max} "
        f"(at s = {s_max}: alpha = {alpha:.3g}, M(s) = {M:.3g}); raise s_max or eps"
    )


def _is_exact(M) -> bool:
    """An exact matrix (Dyadic or an object array of Fractions/ints), not floats."""
    return isinstance(M, Dyadic) or (isinstance(M, np.ndarray) and M.dtype == object)


def _as_exact(A_K) -> Dyadic:
    """``A_K`` (floats, an exact object array, or a Dyadic) as an exact square Dyadic."""
    if isinstance(A_K, Dyadic):
        return A_K
    return _exact_matrix(np.atleast_2d(np.asarray(A_K, dtype=object if _is_exact(A_K) else float)))


def _ro(x: np.ndarray) -> np.ndarray:
    x = np.array(x, dtype=float)
    x.setflags(write=False)
    return x


def _contraction(A_K: np.ndarray, P: np.ndarray) -> float:
    """``sqrt(lambda_max(P^{-1/2} A_K^T P A_K P^{-1/2}))`` via a Cholesky factor."""
    L = np.linalg.cholesky(P)
    Linv = np.linalg.inv(L)
    G = Linv @ (A_K.T @ P @ A_K) @ Linv.T
    return math.sqrt(max(0.0, float(np.max(np.linalg.eigvalsh(0.5 * (G + G.T))))))


def _contraction_holds(A_exact: Dyadic, P: np.ndarray, lam: float) -> bool:
    """``lam^2 P - A_K^T P A_K > 0`` and ``P > 0``, exactly, for the exact ``A_K``."""
    Pd = Dyadic.of(P)
    lq = Dyadic.of(float(lam))
    M = Pd * lq * lq - (A_exact.T @ Pd @ A_exact)
    return dyadic_psd_rounded(Pd, strict=True) and dyadic_psd_rounded(M, strict=True)


def _rounded_up_contraction(A_K: np.ndarray, P: np.ndarray, A_exact: Dyadic | None = None) -> float | None:
    """Smallest tried ``lam_up < 1`` with ``lam_up^2 P - A_K^T P A_K > 0`` proven exactly.

    Candidates: the float contraction plus ``delta = max(1e-12, 1e-6 (1 - lam))``,
    ``10 delta``, ... (first screened in floats, then proven by an exact
    ``LDL^T`` for the exact ``A_K``); :func:`verify_rpi` re-checks it.
    """
    A_exact = A_exact if A_exact is not None else Dyadic.of(A_K)
    try:
        lam = _contraction(A_K, P)
        Linv = np.linalg.inv(np.linalg.cholesky(P))
    except np.linalg.LinAlgError:
        return None
    if lam >= 1.0:
        return None
    AtPA = A_K.T @ P @ A_K
    delta = max(1e-12, 1e-6 * (1.0 - lam))
    while lam + delta < 1.0:
        lam_up = float_up(Fraction(lam) + Fraction(delta))
        G = Linv @ (lam_up**2 * P - AtPA) @ Linv.T
        if float(np.min(np.linalg.eigvalsh(0.5 * (G + G.T)))) > 1e-12 and _contraction_holds(A_exact, P, lam_up):
            return lam_up
        delta *= 10.0
    return None


def _lyapunov_shape(A_K: np.ndarray, W: DisturbanceSet, eps: float, A_exact: Dyadic | None = None) -> tuple[np.ndarray, float]:
    """P > 0 and a rounded-up lam < 1 with ``A_K^T P A_K <= lam^2 P``.

    Candidates: the plain discrete Lyapunov solution ``P - A_K^T P A_K = I``
    and the solutions for ``A_K / r`` with ``r`` between the spectral radius
    and 1 (then ``lam <= r`` mathematically, which matters when the plain
    ``lam`` is 1 up to rounding, e.g. for nearly defective ``A_K``). The
    candidate with the fewest predicted terms ``s`` is kept, predicted from
    ``r_s <= lam^s r_0``: ``s ~ log(eps (1 - lam) / (c r_0)) / log(lam)``.
    """
    d = A_K.shape[0]
    sr = _spectral_radius(A_K)
    best: tuple[float, np.ndarray, float] | None = None
    for r in [1.0] + [sr + f * (1.0 - sr) for f in (0.5, 0.2, 0.05, 0.01)]:
        P = solve_discrete_lyapunov(A_K.T / r, np.eye(d))
        P = 0.5 * (P + P.T)
        lam = _rounded_up_contraction(A_K, P, A_exact)
        if lam is None:
            continue
        c = math.sqrt(float(np.max(np.diag(np.linalg.inv(P)))))
        r0 = W.max_norm_after(np.eye(d), P)
        ratio = eps * (1.0 - lam) / max(c * r0, 1e-300)
        s_pred = 0.0 if ratio >= 1.0 or lam == 0.0 else math.log(ratio) / math.log(lam)
        if best is None or s_pred < best[0]:
            best = (s_pred, P, lam)
    if best is None:
        raise ValueError(
            f"no Lyapunov ellipsoid with contraction < 1 found for A_K (spectral radius {sr:.10g})"
        )
    return best[1], best[2]


def _ellipsoidal(A_K: np.ndarray, W: DisturbanceSet, eps: float, s_max: int, A_exact: Dyadic) -> RPISet:
    P, lam = _lyapunov_shape(A_K, W, eps, A_exact)
    P_inv = np.linalg.inv(P)
    P_inv = 0.5 * (P_inv + P_inv.T)
    # Half-width of E_1 along coordinate j: max_{e^T P e <= 1} e_j = |P^{-1/2} e_j|.
    c = float(np.sqrt(np.max(np.diag(P_inv))))
    As = A_K.copy()
    last = np.nan
    for s in range(1, s_max + 1):
        r_s = W.max_norm_after(As, P)
        rho = r_s / (1.0 - lam)
        last = rho * c
        if rho * c <= eps:
            # Proven: r_up >= max_{w in W} |P^{1/2} A_K^s w| for the exact A_K^s, and
            # rho (1 - lam) >= r_up exactly (rho rounded up).
            r_up = W.max_norm_after_upper(A_exact.power(s), P)
            rho_up = float_up(Fraction(r_up) / (1 - Fraction(lam)))
            if rho_up * c <= eps * (1.0 + 1e-9):
                return RPISet(A_K=_ro(A_K), W=W, method="ellipsoidal_tail", s=s, alpha=None,
                              P=_ro(P), lam=float(lam), r_s=float(r_up), rho=float(rho_up), eps=float(eps),
                              _powers=_ro(_powers_upto(A_K, s)), _P_inv=_ro(P_inv), _A_exact=A_exact)
        As = As @ A_K
    raise ValueError(
        f"ellipsoidal_tail: tail half-width {last:.3g} > eps = {eps:g} after s_max = {s_max} "
        f"terms (lam = {lam:.10g}); raise s_max or eps"
    )


def minimal_rpi_outer(A_K: np.ndarray, W: DisturbanceSet, eps: float = 1e-3, s_max: int = 500,
                      method: str | None = None) -> RPISet:
    r"""Sound outer epsilon-approximation ``Z`` of the minimal RPI set.

    For ``e+ = A_K e + w``, ``w in W``, with ``A_K`` Schur stable, the
    minimal RPI set is ``F_inf = sum_{i >= 0} A_K^i W``. The result ``Z``
    satisfies ``A_K Z (+) W subset Z`` (RPI), ``F_inf subset Z`` and
    ``Z subset F_inf (+) eps B_inf`` (each coordinate within ``eps``).

    Methods (chosen automatically when ``method`` is None):

    ``"rakovic2005"`` (W with an H-representation ``{F w <= g}``, ``g > 0``,
    i.e. 0 in the interior: :class:`BoxSet`). Rakovic, Kerrigan, Kouramas,
    Mayne, IEEE TAC 50(3), 2005: the smallest ``s`` with
    ``alpha(s) = max_j h_W((A_K^s)^T f_j) / g_j`` and
    ``alpha/(1 - alpha) M(s) <= eps``, ``M(s) = max_j h_{F_s}(+-e_j)``;
    ``Z = (1 - alpha)^{-1} F_s``, ``F_s = sum_{i<s} A_K^i W``. Since
    ``A_K^s W subset alpha W``, Z is RPI (their Theorem 1), and
    ``Z = F_s (+) alpha/(1-alpha) F_s subset F_inf (+) eps B_inf``.

    ``"ellipsoidal_tail"`` (any W, also degenerate: :class:`MatchedBox` with
    ``m < d``, :class:`Ball`). ``Z = F_s (+) E_rho``,
    ``E_rho = {e : e^T P e <= rho^2}``, where ``P > 0`` solves
    ``P - A_K^T P A_K = I`` or the same for ``A_K / r`` with ``r`` between
    the spectral radius and 1 (whichever predicts the fewest terms; the
    scaled one is needed when the plain contraction rounds to 1), ``lam`` with
    ``A_K^T P A_K <= lam^2 P`` (lam < 1, rounded up),
    ``r_s = max_{w in W} |P^{1/2} A_K^s w|`` (exact, by vertices or closed
    form), ``rho = r_s / (1 - lam)``, and ``s`` the smallest with
    ``rho max_j |P^{-1/2} e_j| <= eps`` (the tail is within eps in every
    coordinate).

    Proof that Z is RPI and contains F_inf. Write ``|x|_P = |P^{1/2} x|``.
    ``A_K^T P A_K <= lam^2 P`` gives ``|A_K x|_P <= lam |x|_P``, so
    ``A_K E_rho subset E_{lam rho}``; by definition of ``r_s``,
    ``A_K^s W subset E_{r_s}``. Then

        A_K Z (+) W = (A_K F_s (+) W) (+) A_K E_rho
                    = F_s (+) A_K^s W (+) A_K E_rho
                    subset F_s (+) E_{r_s} (+) E_{lam rho}
                    subset F_s (+) E_{r_s + lam rho} = F_s (+) E_rho = Z,

    using the triangle inequality for ``|.|_P`` and
    ``r_s + lam rho = rho``. For containment,
    ``F_inf = F_s (+) sum_{i>=0} A_K^i (A_K^s W)`` and
    ``sum_i A_K^i E_{r_s} subset E_{sum_i lam^i r_s} = E_{rho}``, so
    ``F_inf subset Z``; and ``F_s subset F_inf`` (0 in W) with
    ``E_rho subset eps B_inf`` gives ``Z subset F_inf (+) eps B_inf``.

    Parameters
    ----------
    A_K : ndarray, shape (d, d)
        Closed-loop matrix ``A + B K`` of the linear prior (floats, or exact:
        see Notes).
    W : MatchedBox, Ball or BoxSet
        Disturbance set (``W'`` of ``e:overall_disturbance_bound``).
    eps : float
        Accuracy in the infinity norm (state units).
    s_max : int
        Largest number of terms tried.
    method : {"rakovic2005", "ellipsoidal_tail"}, optional

    Returns
    -------
    RPISet

    Raises
    ------
    ValueError
        If ``A_K`` is not Schur stable (the message gives its spectral
        radius), the dimensions disagree, the method does not apply, or
        ``s_max`` terms are not enough.

    Notes
    -----
    ``A_K`` may be exact (an object array of Fractions with power-of-two
    denominators, e.g. :func:`exact_closed_loop`, or a Dyadic): the proofs
    are then about that matrix, and the floats used for the search are its
    nearest floats.  ``alpha`` (rakovic2005) is the exact
    ``max_j h_W((A_K^s)^T f_j)/g_j`` rounded up; ``lam`` is proven by an
    exact ``LDL^T`` of ``lam^2 P - A_K^T P A_K``; ``r_s`` is the exact
    maximum over the vertices of W (or an exact eigenvalue bound for a
    ball), its square root rounded up, and ``rho = r_s/(1 - lam)`` rounded
    up.  :meth:`RPISet.support_upper` gives proven support values;
    :meth:`RPISet.support` is the float value (for plots).  The accuracy
    ``eps`` is met in floating point (it is not a soundness property).
    """
    A_exact = _as_exact(A_K)
    A_K = A_exact.to_float()
    d = A_K.shape[0]
    if A_K.shape != (d, d):
        raise ValueError(f"A_K must be square, got shape {A_K.shape}")
    if W.dim != d:
        raise ValueError(f"W has dimension {W.dim}, A_K has {d}")
    if not eps > 0:
        raise ValueError("eps must be positive")
    sr = _spectral_radius(A_K)
    if not sr < 1.0:
        raise ValueError(
            f"A_K is not Schur stable: spectral radius {sr:.10g} >= 1, so no bounded RPI set exists"
        )
    if method is None:
        method = "rakovic2005" if _origin_interior(W) else "ellipsoidal_tail"
    if method == "rakovic2005":
        if not _origin_interior(W):
            raise ValueError("rakovic2005 needs W = {F w <= g} with 0 in its interior (g > 0)")
        return _rakovic(A_K, W, eps, s_max, A_exact)  # type: ignore[arg-type]
    if method == "ellipsoidal_tail":
        return _ellipsoidal(A_K, W, eps, s_max, A_exact)
    raise ValueError(f"unknown method {method!r}")


# --------------------------------------------------------------------------
# Verification
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class RPIVerification:
    """Result of :func:`verify_rpi`.

    Attributes
    ----------
    condition_holds : bool
        The method's sufficient condition re-checked independently.
    condition_margin : float
        rakovic2005: ``alpha - max_j h_W((A_K^s)^T f_j)/g_j`` (>= 0 needed);
        ellipsoidal_tail: ``(1 - lam) rho - r_s`` with ``r_s`` recomputed
        (>= 0 needed), in state units of the P-norm.
    exact : bool
        True when the condition was checked in exact rational arithmetic.
    sampled_min_margin : float
        ``min_a h_Z(a) - h_Z(A_K^T a) - h_W(a)`` over the sampled unit
        directions (>= 0 up to rounding for an RPI set).
    n_directions : int
    method : str
    """

    condition_holds: bool
    condition_margin: float
    exact: bool
    sampled_min_margin: float
    n_directions: int
    method: str

    def to_dict(self) -> dict:
        """JSON-ready dict of plain Python values."""
        return {
            "condition_holds": bool(self.condition_holds),
            "condition_margin": float(self.condition_margin),
            "exact": bool(self.exact),
            "sampled_min_margin": float(self.sampled_min_margin),
            "n_directions": int(self.n_directions),
            "method": self.method,
        }


def _is_pd_exact(M) -> bool:
    """``M > 0`` decided in exact rational arithmetic (an exact LDL^T, :mod:`certificates.exact`)."""
    return exact_psd(M, strict=True).holds


def _check_rakovic(Z: RPISet, A_exact: Dyadic, W: object) -> tuple[bool, float, bool]:
    """``A_K^s W subset alpha W``: exact for a box W (exact ``A_K^s``, closed-form box support), else LPs."""
    assert Z.alpha is not None
    F, g = W.hrep()  # type: ignore[attr-defined]
    alpha_q = Fraction(Z.alpha)
    if isinstance(W, Box):
        # Exact: A_K^s in rationals (repeated squaring of the exact A_K), and
        # the box's support function h(c) = sum_i max(c_i hi_i, c_i lo_i).
        worst = _rakovic_alpha_exact(A_exact, W, Z.s)
        return worst <= alpha_q, float(alpha_q - worst), True
    # Floating point by LPs on the H-representation (not a proof).
    As = np.linalg.matrix_power(A_exact.to_float(), Z.s)
    Wpoly = HPolytope(F, g)
    h = np.asarray(Wpoly.support(F @ As))
    alpha_chk = float(np.max(h / g))
    return alpha_chk <= Z.alpha, float(Z.alpha - alpha_chk), False


def _check_ellipsoid(Z: RPISet, A_exact: Dyadic, W: object) -> tuple[bool, float, bool]:
    """``P > 0``, ``lam^2 P - A_K^T P A_K > 0`` and ``r_s(true) <= (1 - lam) rho``, each exactly when possible.

    The tail margin: for a polytopic W (vertices) ``max_k |A_K^s w_k|_P^2 <=
    ((1 - lam) rho)^2`` with exact ``A_K^s`` and exact vertices; for a ball
    ``((1 - lam) rho)^2 I - radius^2 (A_K^s)^T P A_K^s >= 0`` exactly.  Other
    sets: floating point (``exact`` False).  ``exact`` is True only when every
    part was decided exactly.
    """
    assert Z.P is not None and Z.lam is not None and Z.rho is not None
    P = np.asarray(Z.P, float)
    d = P.shape[0]
    symmetric = bool(np.array_equal(P, P.T))
    # Lyapunov part with Fractions (rational_matmul, exact_psd): independent of the Dyadic code that built Z.
    Pq, Aq, lam_q = to_rational(P), A_exact.to_fractions(), Fraction(Z.lam)
    AtPA = rational_matmul(rational_matmul(Aq.T, Pq), Aq)
    lyap_ok = symmetric and _is_pd_exact(Pq) and _is_pd_exact(Pq * (lam_q * lam_q) - AtPA)
    target = (1 - Fraction(Z.lam)) * Fraction(Z.rho)  # (1 - lam) rho, exactly
    As = A_exact.power(Z.s)
    exact = True
    if hasattr(W, "vertices_exact"):
        q = _max_sq_P_norm_exact(W.vertices_exact(), As, P)  # type: ignore[attr-defined]
        tail_ok = q <= target * target
        margin = float(target) - math.sqrt(float(q))
    elif isinstance(W, Ball):
        G = (As.T @ Dyadic.of(P) @ As).sym() * Dyadic.of(W.radius) * Dyadic.of(W.radius)
        tail_ok = target >= 0 and dyadic_psd_rounded(Dyadic.eye(d) * Dyadic.of(target * target) - G)
        lam_f = float(np.max(np.linalg.eigvalsh(G.to_float())))
        margin = float(target) - math.sqrt(max(lam_f, 0.0))
    else:
        r_chk = float(W.max_norm_after(As.to_float(), P))  # type: ignore[attr-defined]
        margin = float(target) - r_chk
        tail_ok, exact = margin >= 0.0, False
    return bool(lyap_ok and tail_ok), float(margin), bool(exact)


def _check_directions(d: int, n_directions: int, seed: int) -> np.ndarray:
    if d == 1:
        return np.array([[1.0], [-1.0]])
    if d == 2:
        theta = 2.0 * np.pi * np.arange(n_directions) / n_directions
        return np.column_stack([np.cos(theta), np.sin(theta)])
    rng = np.random.default_rng(seed)
    R = rng.standard_normal((n_directions, d))
    R /= np.linalg.norm(R, axis=1, keepdims=True)
    return np.vstack([np.eye(d), -np.eye(d), R])


def verify_rpi(Z: RPISet, A_K: np.ndarray, W: DisturbanceSet, n_directions: int = 3600,
               seed: int = 0) -> RPIVerification:
    """Re-check that ``Z`` is RPI for ``e+ = A_K e + w``, ``w in W``.

    (i) The method's sufficient condition, independently of the code that
    built Z: for rakovic2005, ``A_K^s W subset alpha W`` with ``A_K^s`` and
    ``h_W`` recomputed in exact rationals (box W) or by LPs on the
    H-representation (other W, not exact); for ellipsoidal_tail, ``P > 0``
    and ``lam^2 P - A_K^T P A_K > 0`` by an exact ``LDL^T`` in rationals of
    the stored floats and the exact ``A_K``, and the tail margin
    ``max_{w in W} |A_K^s w|_P <= (1 - lam) rho`` exactly (vertices of a
    polytopic W, an exact PSD test for a ball).  ``exact`` is True only when
    every part of (i) was decided exactly.  ``A_K`` may be exact (see
    :func:`minimal_rpi_outer`).

    (ii) ``h_Z(A_K^T a) + h_W(a) <= h_Z(a)`` on ``n_directions`` unit
    directions (an equally spaced angle grid in 2-D, seeded random
    directions plus ``+-e_i`` otherwise), reporting the minimum margin.

    Parameters
    ----------
    Z : RPISet
    A_K : ndarray, shape (d, d)
    W : disturbance set
    n_directions : int
    seed : int

    Returns
    -------
    RPIVerification
    """
    A_exact = _as_exact(A_K)
    A_K = A_exact.to_float()
    if Z.method == "rakovic2005":
        holds, margin, exact = _check_rakovic(Z, A_exact, W)
    else:
        holds, margin, exact = _check_ellipsoid(Z, A_exact, W)
    D = _check_directions(A_K.shape[0], n_directions, seed)
    lhs = np.asarray(Z.support(D @ A_K)) + np.asarray(W.support(D))  # rows a^T A_K = (A_K^T a)^T
    sampled = float(np.min(np.asarray(Z.support(D)) - lhs))
    return RPIVerification(condition_holds=bool(holds), condition_margin=float(margin), exact=bool(exact),
                           sampled_min_margin=sampled, n_directions=int(len(D)), method=Z.method)


# --------------------------------------------------------------------------
# Tightening
# --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Tightened:
    """A tightened box (``X_r`` or ``U_r`` of ``e:reference_governor``).

    Attributes
    ----------
    lo, hi : ndarray, shape (n,)
        Bounds of the tightened box (``lo > hi`` somewhere when infeasible).
    feasible : bool
    reason : str or None
        Why it is infeasible, in numbers, naming the faces.
    margins : ndarray
        One slack per requirement, named by ``face_names``: for
        :func:`tighten_box` the width ``hi_i - lo_i`` per coordinate (must be
        > 0); for :func:`tighten_inputs` ``hi_i`` and ``-lo_i`` per input
        (both must be > 0, so that ``u = 0`` stays admissible).
    face_names : list of str
    polytope : HPolytope
        ``{lo <= x <= hi}`` as an H-polytope.
    u_max : ndarray or None
        Inputs only: symmetric bound ``min(hi_i, -lo_i)`` per input.
    proven : bool
        The bounds rest on proven support values of the tube (then ``lo``
        is rounded up and ``hi`` down, so the tightening is sound); False
        when the tube has no proven support bound (then not feasible).
    """

    lo: np.ndarray
    hi: np.ndarray
    feasible: bool
    reason: str | None
    margins: np.ndarray
    face_names: list[str]
    polytope: HPolytope = field(repr=False)
    u_max: np.ndarray | None = None
    proven: bool = True

    def to_dict(self) -> dict:
        """JSON-ready dict (plain floats and lists)."""
        out = {
            "lo": [float(v) for v in self.lo],
            "hi": [float(v) for v in self.hi],
            "feasible": bool(self.feasible),
            "proven": bool(self.proven),
            "reason": self.reason,
            "margins": [float(v) for v in self.margins],
            "face_names": list(self.face_names),
        }
        if self.u_max is not None:
            out["u_max"] = [float(v) for v in self.u_max]
        return out


def _names(prefix: str, n: int, names: Sequence[str] | None) -> list[str]:
    if names is None:
        return [f"{prefix}[{i}]" for i in range(n)]
    if len(names) != n:
        raise ValueError(f"expected {n} names, got {len(names)}")
    return [str(v) for v in names]


def _sum_up(a: float, b: float) -> float:
    """``a + b`` rounded up (exact for finite floats; IEEE for infinities)."""
    a, b = float(a), float(b)
    if math.isfinite(a) and math.isfinite(b):
        return float_up(Fraction(a) + Fraction(b))
    return a + b


def _diff_down(a: float, b: float) -> float:
    """``a - b`` rounded down (exact for finite floats; IEEE for infinities)."""
    a, b = float(a), float(b)
    if math.isfinite(a) and math.isfinite(b):
        return float_down(Fraction(a) - Fraction(b))
    return a - b


def _proven_support(Z: object, D: np.ndarray) -> tuple[np.ndarray, str | None]:
    """Proven upper bounds of ``h_Z`` on the rows of ``D``, or the float values and why they are not proven.

    ``Z.support_upper`` when ``Z`` has it (:class:`RPISet`, the nonlinear
    ``EllipsoidTube``); for a :class:`~certificates.polytope.Box` the closed
    form in exact arithmetic, rounded up; otherwise not proven.
    """
    if hasattr(Z, "support_upper"):
        try:
            h = np.asarray(Z.support_upper(D), dtype=float).reshape(-1)  # type: ignore[attr-defined]
            if not np.any(np.isnan(h)):
                return h, None
            why = "the proven support of the tube is NaN"
        except (ProofFailed, TypeError, ValueError, ArithmeticError) as exc:
            why = f"the support of the tube is not proven ({exc})"
    elif isinstance(Z, Box):
        lo = [Fraction(float(v)) for v in Z.lo]
        hi = [Fraction(float(v)) for v in Z.hi]
        out = [float_up(sum((max(Fraction(float(a)) * h, Fraction(float(a)) * low) for a, low, h in zip(row, lo, hi)),
                            Fraction(0))) for row in np.asarray(D, float)]
        return np.array(out, dtype=float), None
    else:
        why = f"{type(Z).__name__} has no proven support bound (support_upper)"
    return np.asarray(Z.support(D), dtype=float).reshape(-1), why  # type: ignore[attr-defined]


def tighten_box(x_min: np.ndarray, x_max: np.ndarray, Z: object,
                names: Sequence[str] | None = None) -> Tightened:
    """``X_r = X (-) Z`` for the box ``X = {x_min <= x <= x_max}``, proven to satisfy ``X_r (+) Z subset X``.

    ``lo_i = x_min_i + h_Z(-e_i)`` rounded up, ``hi_i = x_max_i - h_Z(e_i)``
    rounded down, with ``h_Z`` the proven upper bound ``Z.support_upper``
    (exact for a :class:`~certificates.polytope.Box`); feasible iff ``hi_i -
    lo_i`` (rounded down) ``> 1e-12`` for every coordinate (a nonempty
    interior) and the support values are proven (``proven``; otherwise the
    float ``support`` is shown and the result is not feasible).

    Parameters
    ----------
    x_min, x_max : array_like, shape (d,)
    Z : object with ``support_upper(a)`` (or ``support(a)``) for a of shape (k, d)
        The tube cross-section (e.g. an :class:`RPISet`).
    names : sequence of str, optional
        Coordinate names for the reason string.

    Returns
    -------
    Tightened
    """
    x_min = np.asarray(x_min, dtype=float).reshape(-1)
    x_max = np.asarray(x_max, dtype=float).reshape(-1)
    d = x_min.size
    if x_max.shape != x_min.shape or np.any(x_min >= x_max):
        raise ValueError("need x_min < x_max componentwise")
    eye = np.eye(d)
    h_plus, why_p = _proven_support(Z, eye)
    h_minus, why_m = _proven_support(Z, -eye)
    why = why_p or why_m
    lo = np.array([_sum_up(a, h) for a, h in zip(x_min, h_minus)])
    hi = np.array([_diff_down(a, h) for a, h in zip(x_max, h_plus)])
    width = np.array([_diff_down(h, lw) for lw, h in zip(lo, hi)])
    labels = _names("x", d, names)
    bad = [
        f"x_max[{i}] - h_Z(e_{i}) = {hi[i]:.3g} {'<' if width[i] < 0 else '<='} "
        f"x_min[{i}] + h_Z(-e_{i}) = {lo[i]:.3g}: the tube is wider than X by "
        f"{max(-width[i], 0.0):.3g} along {labels[i]}"
        for i in range(d) if not width[i] > _FEAS_TOL
    ]
    if why:
        bad.append(why)
    feasible = not bad
    return Tightened(lo=_ro(lo), hi=_ro(hi), feasible=feasible, reason=None if feasible else "; ".join(bad),
                     margins=_ro(width), face_names=[f"{n}: x_r max - x_r min" for n in labels],
                     polytope=HPolytope.from_box(lo, hi), proven=why is None)


def tighten_inputs(u_prime: np.ndarray, K: np.ndarray, Z: object,
                   names: Sequence[str] | None = None) -> Tightened:
    """``U_r = U' (-) K Z`` for ``U' = {|u_i| <= u'_i}``, proven to satisfy ``U_r (+) K Z subset U'``.

    ``lo_i = -u'_i + h_Z(-K_i^T)`` rounded up, ``hi_i = u'_i - h_Z(K_i^T)``
    rounded down, with ``K_i`` the i-th row of K (both faces kept: Z need
    not be symmetric) and ``h_Z`` the proven upper bound
    ``Z.support_upper``. Feasible iff ``hi_i > 1e-12`` and ``lo_i < -1e-12``
    for every input, i.e. the nominal input 0 at the governor's terminal
    state ``x^r_N = 0`` stays admissible, and the support values are proven.

    Parameters
    ----------
    u_prime : array_like, shape (m,)
        Half-widths of ``U'`` (``u_max - u^a_max`` in the paper).
    K : ndarray, shape (m, d)
        Ancillary feedback of the tube (``u = v + K e``).
    Z : object with ``support_upper(a)`` (or ``support(a)``)
    names : sequence of str, optional
        Input names for the reason string.

    Returns
    -------
    Tightened
        With ``u_max = min(hi_i, -lo_i)`` per input.
    """
    u_prime = np.asarray(u_prime, dtype=float).reshape(-1)
    K = np.atleast_2d(np.asarray(K, dtype=float))
    m = u_prime.size
    if K.shape[0] != m:
        raise ValueError(f"K has {K.shape[0]} rows, u_prime has {m} entries")
    if np.any(u_prime <= 0):
        raise ValueError("u_prime must be positive")
    h_plus, why_p = _proven_support(Z, K)
    h_minus, why_m = _proven_support(Z, -K)
    why = why_p or why_m
    lo = np.array([_sum_up(-u, h) for u, h in zip(u_prime, h_minus)])
    hi = np.array([_diff_down(u, h) for u, h in zip(u_prime, h_plus)])
    labels = _names("u", m, names)
    bad: list[str] = []
    margins, faces = [], []
    for i in range(m):
        margins += [hi[i], -lo[i]]
        faces += [f"{labels[i]}: upper face u_r max", f"{labels[i]}: lower face -u_r min"]
        if not hi[i] > _FEAS_TOL:
            bad.append(
                f"u_prime[{i}] - h_Z(K_{i}^T) = {hi[i]:.3g} <= 0: the tube K Z needs {h_plus[i]:.3g} "
                f"of the {u_prime[i]:.3g} that U' leaves along +{labels[i]} (short by {max(-hi[i], 0.0):.3g})"
            )
        if not lo[i] < -_FEAS_TOL:
            bad.append(
                f"-u_prime[{i}] + h_Z(-K_{i}^T) = {lo[i]:.3g} >= 0: the tube K Z needs {h_minus[i]:.3g} "
                f"of the {u_prime[i]:.3g} that U' leaves along -{labels[i]} (short by {max(lo[i], 0.0):.3g})"
            )
    if why:
        bad.append(why)
    feasible = not bad
    u_max = np.minimum(hi, -lo)
    return Tightened(lo=_ro(lo), hi=_ro(hi), feasible=feasible, reason=None if feasible else "; ".join(bad),
                     margins=_ro(np.array(margins)), face_names=faces,
                     polytope=HPolytope.from_box(lo, hi), u_max=_ro(u_max), proven=why is None)
