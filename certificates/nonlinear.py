"""Sound and empirical constants of a nonlinear control-affine prior.

The plant is ``x+ = f(x) + g(x) (u + h(x))`` on a box ``X = [lo, hi]``; the
prior ``f`` (``d`` sympy expressions) and ``g`` (a ``d x m`` nested list of
sympy expressions) are given in the state symbols.  This module gives

* :func:`interval_eval`: an outward-rounded interval enclosure of a sympy
  expression over many boxes at once (:class:`Interval` arrays);
* :func:`jacobian_interval`: the interval Jacobian of a vector function on a
  regular grid of cells;
* :func:`norm_bound`: a proven upper bound of the 2-norm of every matrix of
  an interval matrix (the smaller of the midpoint-radius and the entrywise
  absolute bounds; every float 2-norm proven, see
  :mod:`certificates.matrix_bounds`);
* :func:`continuity_problems`: why ``f`` or ``g`` is not proven continuous
  on the box (empty when it is);
* :func:`lipschitz_constants`: ``L_f``, ``L_g`` and ``delta_g`` (DESIGN.md
  section 2: each with a ``sound`` side proven by interval arithmetic and an
  ``empirical`` side from a witness: sampling plus local ascent).

Soundness
---------
Every interval operation rounds outward (``certificates.interval_arithmetic``),
so the true range of an expression over a box lies in its enclosure, provided
the expression is real-valued on the box (non-integer powers, ``log``,
``sqrt``, ``asin``/``acos`` are evaluated on their real domain; a cell whose
argument enclosure lies entirely outside that domain raises ``ValueError``).

For a ``C^1`` map ``F`` on the convex box ``X`` the mean value inequality
gives ``|F(x) - F(y)|_2 <= sup_{z in X} |J_F(z)|_2 |x - y|_2``; the sup is
bounded above by the maximum over a partition of ``X`` into cells of
:func:`norm_bound` of each cell's interval Jacobian.  Piecewise-smooth
maps built from smooth functions with ``Abs``, ``Min``, ``Max`` (locally
Lipschitz; sympy writes their derivatives with ``sign`` and ``Heaviside``) are
covered as well: the Jacobian exists almost everywhere and equals sympy's
formal derivative there, every such value lies in its cell's enclosure, and
the Lipschitz constant of a locally Lipschitz map on a convex set is the
essential sup of ``|J_F|_2`` (Fubini on lines parallel to ``x - y``, then
continuity).  All of this needs ``F`` CONTINUOUS on ``X``: a map with a jump
(``sign``, ``Heaviside``, ``atan2`` across its branch cut ``{y = 0, x < 0}``)
can have a bounded formal derivative everywhere it exists (``atan2``'s is
smooth across the cut) and no Lipschitz constant at all.  So
:func:`lipschitz_constants` first asks :func:`continuity_problems`
(``symbolic_interval.discontinuity_problems``) and reports ``sound: None`` with the reason for ``f``
(``L_f``) or ``g`` (``L_g``) when continuity is not proven; likewise when
an interval enclosure of the Jacobian cannot be formed on some cell.  An
enclosure that is infinite (``sqrt`` at the edge of its domain) gives an
infinite bound, which is sound.  ``delta_g`` is a pointwise sup and needs
no continuity.

Floats in the expressions are replaced by the exact rationals they stand for
before differentiating (:func:`exact_numbers`): sympy multiplies Float
coefficients with rounding, so the derivative of an expression with Floats
is otherwise not exactly the derivative of the function it denotes.  The
last arithmetic of every reported bound rounds up: the norms and their sums
(:mod:`certificates.matrix_bounds`), ``sqrt(sum_j L_j^2)`` of ``L_g`` (a)
(exact sum, :func:`certificates.rounding.sqrt_up`).

Adaptive cells
--------------
Each sup is bounded on a coarse grid over the axes the matrix depends on, and
then only the cells whose bound exceeds the best empirical value by more
than ``rtol`` (0.5%) are bisected along their longest axis (relative to the
box), until the relative gap ``sound / empirical - 1`` is below ``rtol`` or
the partition has ``budget`` cells.  A child's bound is the smaller of its
own and its parent's (the parent's enclosure contains the child's).  The
centres of new cells and a local ascent from the worst cell improve the
empirical side as the partition refines.
"""

from __future__ import annotations

import math
import time
from fractions import Fraction
from functools import lru_cache
from typing import Callable, Sequence

import numpy as np
import sympy as sp
from scipy.optimize import minimize

from . import symbolic_interval as _si
from .interval_arithmetic import cell_counts, check_box, grid_cells
from .matrix_bounds import interval_norm_upper
from .rounding import sqrt_up
from .symbolic_interval import interval_eval  # noqa: F401 (re-exported)
from .symbolic_interval import interval_matrix as _interval_matrix

__all__ = [
    "interval_eval",
    "grid_cells",
    "jacobian_interval",
    "norm_bound",
    "lipschitz_constants",
    "continuity_problems",
    "exact_numbers",
    "RTOL",
]

#: Relative gap at which the adaptive refinement stops.
RTOL = 0.005
#: Bisection rounds of the adaptive refinement, at most.
MAX_ROUNDS = 64

# --------------------------------------------------------------------------- Jacobians


def _check_symbols(symbols: Sequence[sp.Symbol], lo: np.ndarray, hi: np.ndarray) -> None:
    """The box must respect the sign assumptions sympy may have simplified with."""
    for s, a, b in zip(symbols, lo, hi):
        if not isinstance(s, sp.Symbol):
            raise ValueError(f"{s!r} is not a sympy Symbol")
        bad = (
            (s.is_positive and a <= 0)
            or (s.is_nonnegative and a < 0)
            or (s.is_negative and b >= 0)
            or (s.is_nonpositive and b > 0)
            or (s.is_integer and a < b)
        )
        if bad:
            raise ValueError(f"symbol {s} carries assumptions the box [{a}, {b}] violates")


def exact_numbers(expr) -> sp.Expr:
    """``expr`` with every sympy ``Float`` replaced by the exact rational it stands for.

    A ``Float`` is a binary number; sympy arithmetic on Floats (the
    coefficients that differentiation multiplies, ``3 * 0.1`` for ``d/dx
    0.1 x^3``) rounds to the Float's precision, so the derivative of an
    expression with Floats is not exactly the derivative of the function
    the expression denotes.  With exact rationals every symbolic operation
    is exact, and :func:`interval_eval` encloses each rational that is not
    a double within one ulp.
    """
    e = sp.sympify(expr)
    floats = e.atoms(sp.Float)
    if not floats:
        return e
    return e.xreplace({v: sp.Rational(v) for v in floats})


@lru_cache(maxsize=128)
def _real_jacobian(exprs: tuple, symbols: tuple) -> tuple[tuple, tuple]:
    """``(real_symbols, J)``: the expressions in real dummies and their Jacobian.

    Real dummies make sympy differentiate ``Abs`` as ``sign`` (instead of
    re/im derivatives of a complex symbol).  Floats are made exact first
    (:func:`exact_numbers`), so that ``J`` is exactly the Jacobian of the
    expressions.  Cached across calls.
    """
    reals = tuple(sp.Dummy(s.name, real=True) for s in symbols)
    sub = dict(zip(symbols, reals))
    fx = [exact_numbers(e).xreplace(sub) for e in exprs]
    extra = set().union(*(e.free_symbols for e in fx)) - set(reals) if fx else set()
    if extra:
        raise ValueError(f"expressions contain symbols not in `symbols`: {sorted(map(str, extra))}")
    J = tuple(tuple(sp.diff(e, r) for r in reals) for e in fx)
    return reals, J


def _real_exprs(mat: Sequence[Sequence], symbols: tuple) -> tuple[tuple, tuple]:
    reals = tuple(sp.Dummy(s.name, real=True) for s in symbols)
    sub = dict(zip(symbols, reals))
    out = tuple(tuple(exact_numbers(e).xreplace(sub) for e in row) for row in mat)
    extra = set().union(*(e.free_symbols for row in out for e in row)) - set(reals)
    if extra:
        raise ValueError(f"expressions contain symbols not in `symbols`: {sorted(map(str, extra))}")
    return reals, out


# --------------------------------------------------------------------------- continuity

def continuity_problems(exprs, symbols, lo, hi) -> list[str]:
    """Why the expressions are not proven continuous on the box ``[lo, hi]`` (empty: proven continuous).

    :func:`certificates.symbolic_interval.discontinuity_problems` (interval
    proofs on a grid of cells that no jump, pole or domain edge is met).
    """
    exprs = [sp.sympify(e) for e in exprs]
    if not exprs:
        return []
    return list(_si.discontinuity_problems(exprs, list(symbols), np.asarray(lo, float), np.asarray(hi, float)))


def jacobian_interval(
    exprs: Sequence, symbols: Sequence[sp.Symbol], lo, hi, cells_per_dim
) -> tuple[np.ndarray, np.ndarray]:
    """Interval Jacobian of ``exprs`` (``d_out`` expressions in ``symbols``).

    Evaluated over the cells of :func:`grid_cells` ``(lo, hi, cells_per_dim)``;
    returns ``J_lo, J_hi`` of shape ``(n_cells, d_out, d_in)``: for every
    point ``x`` of cell ``c``, ``J_lo[c] <= J(x) <= J_hi[c]`` entrywise.  The
    symbolic Jacobian is computed once (and cached across calls).
    """
    symbols = tuple(symbols)
    lo, hi = check_box(lo, hi, len(symbols))
    _check_symbols(symbols, lo, hi)
    reals, J = _real_jacobian(tuple(sp.sympify(e) for e in exprs), symbols)
    clo, chi = grid_cells(lo, hi, cells_per_dim)
    if not J:
        return np.empty((clo.shape[0], 0, len(symbols))), np.empty((clo.shape[0], 0, len(symbols)))
    return _interval_matrix(J, reals, clo, chi)


# --------------------------------------------------------------------------- norms


def norm_bound(J_lo, J_hi) -> np.ndarray:
    """Proven upper bound of ``|M|_2`` over all ``J_lo <= M <= J_hi``.

    The smaller of two bounds, each valid for every such ``M``:

    * midpoint-radius: with ``mid = (J_lo + J_hi) / 2`` (any float) and a
      radius ``rad >= max(J_hi - mid, mid - J_lo)`` (rounded up), ``M = mid
      + E`` with ``|E_ij| <= rad_ij``, so ``|M|_2 <= |mid|_2 + |E|_2 <=
      |mid|_2 + |rad|_2``.  (``|E|_2 <= |rad|_2``: for every ``x``, ``|E x|
      <= rad |x|`` entrywise, and ``|rad |x||_2 <= |rad|_2 |x|_2``.)  Tight
      when the radius is small (FIELD-NOTES: within 0.02% where the
      entrywise bound stalls 3.5% high);
    * entrywise absolute: ``|M|_2 <= |A|_2`` with ``A_ij = max(|J_lo_ij|,
      |J_hi_ij|)``, by the same argument (``|M x| <= A |x|`` entrywise).
      Tight when the rows or columns have disjoint supports (``diag(a, b)``
      gives ``max(|a|, |b|)`` exactly, where the radius term stays).

    Every 2-norm of a float matrix here is proven, not taken from LAPACK:
    :func:`certificates.matrix_bounds.spectral_norm_upper` (a float SVD
    candidate ``s (1 + rho)``, ``rho`` about ``1e-14``, proven by a float
    Cholesky factor of ``t^2 I - M^T M - delta I`` whose residual is
    bounded with the dot-product error bound; the Frobenius norm rounded
    up where that fails), and the sum is rounded up
    (:func:`certificates.matrix_bounds.interval_norm_upper`).  Accepts
    ``(..., r, c)`` arrays, returns ``(...)``; a non-finite entry gives
    ``inf``.
    """
    return interval_norm_upper(J_lo, J_hi)


def _spectral(M: np.ndarray) -> np.ndarray:
    """Float ``|M|_2`` of a stack ``(n, r, c)``."""
    if M.shape[-1] == 0 or M.shape[-2] == 0:
        return np.zeros(M.shape[0])
    M = np.where(np.isfinite(M), M, np.nan)
    with np.errstate(all="ignore"):
        bad = ~np.all(np.isfinite(M), axis=(-2, -1))
        out = np.linalg.norm(np.where(bad[:, None, None], 0.0, M), ord=2, axis=(-2, -1))
    return np.where(bad, -np.inf, out)  # a point where the value is undefined is no witness


# --------------------------------------------------------------------------- point evaluation


def _point_fn(flat: Sequence[sp.Expr], syms: Sequence[sp.Symbol]) -> Callable[[np.ndarray], np.ndarray]:
    """Vectorised float evaluation of ``flat`` at points ``(n, d)`` -> ``(n, len(flat))``."""
    fn = sp.lambdify(list(syms), list(flat), modules="numpy")

    def run(X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=float))
        n = X.shape[0]
        with np.errstate(all="ignore"):
            vals = fn(*[X[:, k] for k in range(X.shape[1])])
        out = np.empty((n, len(flat)))
        for i, v in enumerate(vals):
            out[:, i] = np.broadcast_to(np.asarray(v, dtype=float), (n,))
        return out

    return run


def _samples(lo: np.ndarray, hi: np.ndarray, n_samples: int, rng: np.random.Generator) -> np.ndarray:
    """``n_samples`` uniform points, a grid (with the corners) and the centre."""
    d = lo.size
    pts = [lo + (hi - lo) * rng.random((n_samples, d)), 0.5 * (lo + hi)[None]]
    k = int(math.floor(max(n_samples, 1) ** (1.0 / max(d, 1)) + 1e-9))
    if k >= 2:
        axes = [np.linspace(a, b, k) for a, b in zip(lo, hi)]
        pts.append(np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1))
    return np.concatenate(pts)


def _ascend(value: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, lo, hi) -> tuple[float, np.ndarray]:
    """Local maximisation of ``value`` (points -> values) from ``x0`` in the box."""
    free = hi > lo
    if not np.any(free):
        return float(value(x0[None])[0]), x0

    def neg(z):
        x = x0.copy()
        x[free] = z
        v = float(value(x[None])[0])
        return -v if np.isfinite(v) else 0.0

    res = minimize(neg, x0[free], method="L-BFGS-B", bounds=list(zip(lo[free], hi[free])),
                   options={"maxiter": 200})
    x = x0.copy()
    x[free] = np.clip(res.x, lo[free], hi[free])
    return float(value(x[None])[0]), x


def _empirical_sup(value, lo, hi, n_samples: int, rng, n_starts: int = 5) -> tuple[float, np.ndarray]:
    """Largest ``value`` at samples, refined by ascent from the best few."""
    X = _samples(lo, hi, n_samples, rng)
    v = value(X)
    order = np.argsort(-v, kind="stable")
    best, best_x = float(v[order[0]]), X[order[0]]
    starts: list[np.ndarray] = []
    scale = np.where(hi > lo, hi - lo, 1.0)
    for i in order:
        if len(starts) >= n_starts:
            break
        if all(np.max(np.abs(X[i] - s) / scale) > 0.05 for s in starts):
            starts.append(X[i])
    for s in starts:
        val, x = _ascend(value, s, lo, hi)
        if val > best:
            best, best_x = val, x
    return max(best, 0.0), best_x


# --------------------------------------------------------------------------- adaptive sup


def _adaptive_sup(
    mat: Sequence[Sequence[sp.Expr]],
    reals: Sequence[sp.Symbol],
    value: Callable[[np.ndarray], np.ndarray],
    lo: np.ndarray,
    hi: np.ndarray,
    emp: float,
    cells_per_dim,
    budget: int,
    rtol: float,
) -> dict:
    """Sound ``sup_X |mat(x)|_2`` by adaptive cells; ``emp`` is a witness value."""
    d = lo.size
    free = set().union(*(e.free_symbols for row in mat for e in row)) if mat else set()
    axes = [k for k, s in enumerate(reals) if s in free and hi[k] > lo[k]]
    if cells_per_dim is not None:
        counts = list(cell_counts(cells_per_dim, d))
    else:
        counts = [1] * d
        if axes:
            k0 = max(1, int(math.floor(min(budget // 16, 256) ** (1.0 / len(axes)) + 1e-9)))
            for k in axes:
                counts[k] = k0
    clo, chi = grid_cells(lo, hi, counts)
    ub = norm_bound(*_interval_matrix(mat, reals, clo, chi))
    if axes:
        emp = max(emp, float(np.max(value(0.5 * (clo + chi)), initial=0.0)))
    scale = np.where(hi > lo, hi - lo, 1.0)
    axis_mask = np.zeros(d, dtype=bool)
    axis_mask[axes] = True
    rounds = 0
    while axes and rounds < MAX_ROUNDS:
        thresh = emp * (1.0 + rtol)
        if ub.max() <= thresh:
            break
        idx = np.nonzero(ub > thresh)[0]
        room = budget - ub.size
        if room <= 0:
            break
        if idx.size > room:
            idx = idx[np.argsort(-ub[idx], kind="stable")[:room]]
        w = np.where(axis_mask, (chi[idx] - clo[idx]) / scale, -1.0)
        ax = np.argmax(w, axis=1)
        a, b = clo[idx, ax], chi[idx, ax]
        m = 0.5 * a + 0.5 * b
        ok = (m > a) & (m < b)
        if not np.any(ok):
            break
        idx, ax, m = idx[ok], ax[ok], m[ok]
        rows = np.arange(idx.size)
        left_hi = chi[idx].copy()
        left_hi[rows, ax] = m
        right_lo = clo[idx].copy()
        right_lo[rows, ax] = m
        new_lo = np.concatenate([clo[idx], right_lo])
        new_hi = np.concatenate([left_hi, chi[idx]])
        parent = np.concatenate([ub[idx], ub[idx]])
        new_ub = np.minimum(norm_bound(*_interval_matrix(mat, reals, new_lo, new_hi)), parent)
        keep = np.ones(ub.size, dtype=bool)
        keep[idx] = False
        clo = np.concatenate([clo[keep], new_lo])
        chi = np.concatenate([chi[keep], new_hi])
        ub = np.concatenate([ub[keep], new_ub])
        centres = 0.5 * (new_lo + new_hi)
        cv = value(centres)
        i_best = int(np.argmax(cv))
        emp = max(emp, float(cv[i_best]))
        # Ascent from the centre of the worst cell (where the bound is
        # largest), in rounds 0, 1, 3, 7, 15, ...
        if (rounds + 1) & rounds == 0:
            worst = int(np.argmax(ub))
            val, _ = _ascend(value, 0.5 * (clo[worst] + chi[worst]), lo, hi)
            emp = max(emp, val)
        rounds += 1
    sound = float(ub.max()) if ub.size else 0.0
    return {"sound": sound, "empirical": emp, "cells": int(ub.size), "rounds": rounds}


def _proven_sup(mat, reals, value, lo, hi, emp, cells_per_dim, budget, rtol) -> dict:
    """:func:`_adaptive_sup`, or ``sound: None`` with the reason if an enclosure cannot be formed.

    ``interval_eval`` raises ``ValueError`` where a cell lies outside the
    real domain of a sub-expression (or meets an unsupported function):
    then the mean value argument has no enclosure to stand on.
    """
    try:
        return _adaptive_sup(mat, reals, value, lo, hi, emp, cells_per_dim, budget, rtol)
    except ValueError as exc:
        return {"sound": None, "empirical": emp, "cells": 0, "rounds": 0, "error": str(exc)}


def _gap(sound: float | None, emp: float) -> float | None:
    if sound is None:
        return None
    if sound == 0.0:
        return 0.0
    if emp <= 0.0:
        return math.inf
    return sound / emp - 1.0


def _bilinear_norm(T: np.ndarray, iters: int = 30) -> np.ndarray:
    """Lower bounds of ``sup_{|v| = |u| = 1} |sum_jk T[:, i, j, k] u_j v_k|`` per point.

    ``T`` is ``(n, p, m, q)`` (``T[n, i, j, k] = d g_ij / d x_k``).  Alternating
    power steps (``u <- B(v)^T w``, ``v <- A(u)^T w`` with ``w = T(v, u)``)
    from a few deterministic starts, then ``|B(v)|_2 = |dg(x)[v]|_2`` at the
    final unit ``v``: every value returned is attained at a unit ``v``, so it
    never exceeds the sup.
    """
    n, p, m, q = T.shape
    if n == 0 or p * m * q == 0:
        return np.zeros(n)
    T = np.where(np.isfinite(T), T, 0.0)
    if m == 1:
        return _spectral(T[:, :, 0, :])
    best = np.zeros(n)
    unfold = T.transpose(0, 1, 3, 2).reshape(n, p * q, m)
    starts = [np.linalg.svd(unfold)[2][:, 0, :]]
    for j in range(min(m, 3)):
        e = np.zeros((n, m))
        e[:, j] = 1.0
        starts.append(e)

    def unit(z):
        nz = np.linalg.norm(z, axis=1, keepdims=True)
        return np.where(nz > 0, z / np.where(nz > 0, nz, 1.0), 0.0)

    for u in starts:
        A = np.einsum("nijk,nj->nik", T, u)
        v = unit(np.linalg.svd(A)[2][:, 0, :])
        for _ in range(iters):
            B = np.einsum("nijk,nk->nij", T, v)
            w = np.einsum("nij,nj->ni", B, u)
            u_new = unit(np.einsum("nij,ni->nj", B, w))
            u = np.where(np.linalg.norm(u_new, axis=1, keepdims=True) > 0, u_new, u)
            A = np.einsum("nijk,nj->nik", T, u)
            w = np.einsum("nik,nk->ni", A, v)
            v_new = unit(np.einsum("nik,ni->nk", A, w))
            v = np.where(np.linalg.norm(v_new, axis=1, keepdims=True) > 0, v_new, v)
        best = np.maximum(best, _spectral(np.einsum("nijk,nk->nij", T, v)))
    return best


# --------------------------------------------------------------------------- constants


def lipschitz_constants(
    f_exprs: Sequence,
    g_exprs: Sequence[Sequence],
    symbols: Sequence[sp.Symbol],
    lo,
    hi,
    cells_per_dim=None,
    budget: int = 4096,
    n_samples: int = 4000,
    seed: int = 0,
    rtol: float = RTOL,
) -> tuple[dict, dict]:
    """``L_f``, ``L_g`` and ``delta_g`` of the prior on the box ``X = [lo, hi]``.

    Returns ``(constants, timings)``; ``constants`` maps each name to
    ``{"sound", "empirical", "gap", "method", "cells"}`` (``gap = sound /
    empirical - 1``, the relative room a better proof could still win;
    ``cells`` the number of cells of the final partition) and is
    deterministic for a given ``seed``; ``timings`` holds the seconds spent.

    ``cells_per_dim`` (an int or one per axis) fixes the initial grid; by
    default it covers only the axes a matrix depends on, with at most
    ``min(budget / 16, 256)`` cells.  Refinement then bisects the cells whose
    bound exceeds the empirical side by more than ``rtol`` until the gap is
    below ``rtol`` or the partition has ``budget`` cells.

    ``L_f``
        ``|f(x) - f(y)|_2 <= L_f |x - y|_2`` on ``X``.  Sound: the max over
        cells of :func:`norm_bound` of the interval Jacobian (``X`` is convex,
        so the best constant is ``sup_X |J_f|_2``).  Empirical: the largest
        ``|J_f(x)|_2`` at sampled points (uniform, a grid, cell centres),
        refined by L-BFGS-B ascent; each value is a limit of difference
        quotients of ``f``, so it is a LOWER bound of the best ``L_f``.

    ``L_g``
        ``|(g(x) - g(y)) u|_2 <= L_g |x - y|_2 |u|_2`` for all ``x, y`` in
        ``X`` and all ``u``.  Sound: the smaller of two proven bounds,

        (a) ``sqrt(sum_j L_j^2)`` with ``L_j = sup_X |J_{g_j}|_2`` and
            ``g_j`` the j-th column of ``g``.  Proof: ``(g(x) - g(y)) u =
            sum_j u_j (g_j(x) - g_j(y))``; the mean value inequality on the
            convex ``X`` gives ``|g_j(x) - g_j(y)|_2 <= L_j |x - y|_2``; by
            the triangle inequality and then Cauchy-Schwarz,
            ``|(g(x) - g(y)) u|_2 <= sum_j |u_j| L_j |x - y|_2 <=
            |u|_2 sqrt(sum_j L_j^2) |x - y|_2``.
        (b) ``sup_X |J_{vec g}|_2``, the Lipschitz constant of the stacked
            columns ``vec g`` (a vector of ``d m`` functions).  Proof:
            ``|(g(x) - g(y)) u|_2 <= |g(x) - g(y)|_2 |u|_2 <= |g(x) -
            g(y)|_F |u|_2 = |vec g(x) - vec g(y)|_2 |u|_2``.  Since
            ``|J_{vec g} v|^2 = sum_j |J_{g_j} v|^2 <= sum_j L_j^2 |v|^2``,
            (b) <= (a) in exact arithmetic.
        (c) ``sup_X |M(x)|_2`` with ``M`` the ``d x (m d)`` unfolding
            ``M[i, (j, k)] = dg_ij / dx_k``.  Proof: with ``z_t = y + t (x -
            y)``, ``(g(x) - g(y)) u = int_0^1 dg(z_t)[x - y] u dt`` and
            ``dg(z)[v] u = M(z) (u kron v)``, ``|u kron v|_2 = |u|_2 |v|_2``.
            It is tight when the columns act on different rows (``g =
            diag(a(x), b(x))`` gives ``max(|grad a|, |grad b|)``, where (a)
            and (b) give ``sqrt(|grad a|^2 + |grad b|^2)`` or more).

        For ``m > 1`` all three are computed and the smallest is kept (the
        method names it); for ``m = 1`` they coincide with ``sup |J_g|_2``.

        If ``g`` does not depend on the state, both sides are exactly 0.
        Empirical: the best constant for the definition above is
        ``L_g* = sup_{x != y} |g(x) - g(y)|_2 / |x - y|_2`` (sup over ``u``
        of the spectral norm), and since ``X`` is convex and ``g`` is ``C^1``
        it equals ``sup_{x in X, |v| = 1} |dg(x)[v]|_2`` with ``dg(x)[v] =
        sum_k v_k dg/dx_k (x)`` (a ``d x m`` matrix): ``<=`` by the mean
        value inequality, ``>=`` because ``dg(x)[v]`` is the limit of
        ``(g(x + t v) - g(x)) / t``.  The empirical side is the largest
        ``|dg(x)[v]|_2`` found: at sampled ``x``, maximised over unit ``v``
        (and ``u``) by alternating singular-vector iterations, refined by
        ascent in ``x``, together with the per-column witnesses
        ``|J_{g_j}(x)|_2 = sup_v |dg(x)[v] e_j|_2``.  Every such value is
        attained by some ``(x, v)``, so empirical <= ``L_g*`` <= sound.

    ``delta_g``
        ``sup_X |g(x)|_2``.  Sound: :func:`norm_bound` of the interval
        matrices of ``g`` over adaptive cells; empirical: sampling + ascent
        of ``|g(x)|_2`` (attained values, so a lower bound of the sup).
    """
    t_all = time.perf_counter()
    symbols = tuple(symbols)
    d = len(symbols)
    lo, hi = check_box(lo, hi, d)
    _check_symbols(symbols, lo, hi)
    f_exprs = [sp.sympify(e) for e in (list(f_exprs))]
    g_rows = [list(r) for r in (g_exprs.tolist() if isinstance(g_exprs, sp.MatrixBase) else g_exprs)]
    if len(f_exprs) != d:
        raise ValueError(f"f has {len(f_exprs)} entries for {d} symbols")
    if len(g_rows) != d:
        raise ValueError(f"g has {len(g_rows)} rows for {d} symbols")
    m = len(g_rows[0]) if g_rows else 0
    if any(len(r) != m for r in g_rows):
        raise ValueError("g rows have different lengths")
    g_rows = [[sp.sympify(e) for e in r] for r in g_rows]
    budget = int(budget)
    if budget < 1:
        raise ValueError("budget must be >= 1")
    if d == 0:
        raise ValueError("need at least one state symbol")
    rng = np.random.default_rng(seed)
    timings: dict[str, float] = {}
    out: dict[str, dict] = {}
    method_cells = (
        "interval Jacobian (outward rounded), min(|mid|_2 + |rad|_2, ||M|_max|_2) per cell "
        "(norm_bound: every 2-norm proven by a verified Cholesky with a rigorous residual bound, sums "
        "rounded up), max over adaptive cells"
    )
    f_problems = continuity_problems(f_exprs, symbols, lo, hi)
    g_problems = continuity_problems([e for row in g_rows for e in row], symbols, lo, hi)

    def not_proven(what: str, problems: list[str]) -> str:
        return (f"sound: none, {what} is not proven continuous on X ({'; '.join(problems[:3])}"
                f"{'; ...' if len(problems) > 3 else ''}): no mean value argument, no finite Lipschitz bound")

    def failed(r: dict) -> str:
        return f"sound: none, the interval enclosure failed on a cell ({r['error']})"

    # ---- L_f
    t0 = time.perf_counter()
    reals, Jf = _real_jacobian(tuple(f_exprs), symbols)
    jf_flat = _point_fn([e for row in Jf for e in row], reals)

    def jf_norm(X):
        return _spectral(jf_flat(X).reshape(-1, d, d))

    emp, _ = _empirical_sup(jf_norm, lo, hi, n_samples, rng)
    emp_text = "empirical: sampled |J_f(x)|_2 + L-BFGS-B ascent"
    if f_problems:
        r = {"sound": None, "empirical": emp, "cells": 0}
        how = f"{not_proven('f', f_problems)}; {emp_text}"
    else:
        r = _proven_sup(Jf, reals, jf_norm, lo, hi, emp, cells_per_dim, budget, rtol)
        how = f"{failed(r)}; {emp_text}" if r["sound"] is None else f"sup_X |J_f|_2: {method_cells}; {emp_text}"
    out["L_f"] = {
        "sound": r["sound"],
        "empirical": r["empirical"],
        "gap": _gap(r["sound"], r["empirical"]),
        "method": how,
        "cells": r["cells"],
    }
    timings["L_f"] = time.perf_counter() - t0

    # ---- L_g
    t0 = time.perf_counter()
    vec_g = [g_rows[i][j] for j in range(m) for i in range(d)]  # column-major: column j is vec_g[j*d:(j+1)*d]
    reals_g, Jv = _real_jacobian(tuple(vec_g), symbols)  # (d m) x d, rows (j, i)
    constant_g = all(e == 0 for row in Jv for e in row)
    if constant_g or m == 0 or d == 0:
        out["L_g"] = {
            "sound": 0.0, "empirical": 0.0, "gap": 0.0,
            "method": "g does not depend on the state: g(x) - g(y) = 0", "cells": 0,
        }
    else:
        t_flat = _point_fn([e for row in Jv for e in row], reals_g)

        def tensor(X):  # (n, d, m, d): T[n, i, j, k] = d g_ij / d x_k
            return t_flat(X).reshape(-1, m, d, d).transpose(0, 2, 1, 3)

        def bilinear(X):
            return _bilinear_norm(tensor(X))

        emp_bi, _ = _empirical_sup(bilinear, lo, hi, n_samples, rng)
        col_sound, col_emp, cells, errors = [], [], 0, []
        for j in range(m if not g_problems else 0):
            Jj = Jv[j * d:(j + 1) * d]

            def col_norm(X, j=j):
                return _spectral(tensor(X)[:, :, j, :])

            if m == 1:
                e0 = emp_bi  # the bilinear witness is |J_g1(x)|_2 itself
            else:
                e0, _ = _empirical_sup(col_norm, lo, hi, n_samples // 4 + 1, rng, n_starts=2)
            rj = _proven_sup(Jj, reals_g, col_norm, lo, hi, e0, cells_per_dim, budget, rtol)
            if rj["sound"] is None:
                errors.append(rj["error"])
            col_sound.append(rj["sound"])
            col_emp.append(rj["empirical"])
            cells += rj["cells"]
        if g_problems or errors:
            sound, which = None, None
        elif m == 1:
            sound, which = col_sound[0], "sup|J_g1|_2 (m = 1: (a) = (b) = (c))"
        else:
            if all(math.isfinite(v) for v in col_sound):
                sound = sqrt_up(sum(Fraction(v) ** 2 for v in col_sound))  # exact sum, square root rounded up
            else:
                sound = math.inf
            which = "(a)"
            M1 = tuple(tuple(Jv[j * d + i][k] for j in range(m) for k in range(d)) for i in range(d))
            unfoldings = (
                ("(b)", Jv, lambda X: _spectral(tensor(X).transpose(0, 2, 1, 3).reshape(-1, m * d, d))),
                ("(c)", M1, lambda X: _spectral(tensor(X).reshape(-1, d, m * d))),
            )
            for name, mat, fn in unfoldings:
                ev, _ = _empirical_sup(fn, lo, hi, n_samples // 4 + 1, rng, n_starts=2)
                rv = _proven_sup(mat, reals_g, fn, lo, hi, ev, cells_per_dim, budget, rtol)
                cells += rv["cells"]
                if rv["sound"] is not None and rv["sound"] < sound:
                    sound, which = rv["sound"], name
        emp = max([emp_bi] + col_emp)
        emp_text = ("empirical: max |dg(x)[v]|_2 over sampled x, unit v (alternating singular "
                    "vectors) + ascent")
        if g_problems:
            how = f"{not_proven('g', g_problems)}; {emp_text}"
        elif errors:
            how = f"sound: none, the interval enclosure failed on a cell ({errors[0]}); {emp_text}"
        else:
            how = ("min of (a) sqrt(sum_j sup|J_g_j|_2^2), (b) sup|[dg/dx_k]_(ij),k|_2 (vec g), "
                   f"(c) sup|[dg_ij/dx_k]_i,(jk)|_2 (kept {which}), each a {method_cells}; {emp_text}")
        out["L_g"] = {
            "sound": sound,
            "empirical": emp,
            "gap": _gap(sound, emp),
            "method": how,
            "cells": cells,
        }
    timings["L_g"] = time.perf_counter() - t0

    # ---- delta_g
    t0 = time.perf_counter()
    if m == 0:
        g_rows = [[sp.Integer(0)] for _ in range(d)]  # no inputs: |g|_2 = 0
    reals_d, G = _real_exprs(g_rows, symbols)
    g_flat = _point_fn([e for row in G for e in row], reals_d)

    def g_norm(X):
        return _spectral(g_flat(X).reshape(-1, d, len(G[0])))

    emp, _ = _empirical_sup(g_norm, lo, hi, n_samples, rng)
    r = _proven_sup(G, reals_d, g_norm, lo, hi, emp, cells_per_dim, budget, rtol)
    emp_text = "empirical: sampled |g(x)|_2 + ascent"
    if r["sound"] is None:
        how = f"{failed(r)}; {emp_text}"
    else:
        how = ("sup_X |g(x)|_2: interval enclosure of g (outward rounded; pointwise, so continuity is not "
               "needed), min(|mid|_2 + |rad|_2, ||M|_max|_2) per cell (norm_bound, proven norms), max over "
               f"adaptive cells; {emp_text}")
    out["delta_g"] = {
        "sound": r["sound"],
        "empirical": r["empirical"],
        "gap": _gap(r["sound"], r["empirical"]),
        "method": how,
        "cells": r["cells"],
    }
    timings["delta_g"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_all
    return out, timings
