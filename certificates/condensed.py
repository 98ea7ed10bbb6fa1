"""The condensed QP of the tracking MPC, exactly, and the floats the controller computes with.

For a linear prior, ``e:MPC`` at time ``t`` is the box QP (the ``v``-form of
:meth:`controller.tracking_mpc.TrackingMPC.solve_applied`, with
``v = z + (u^a, 0, ..., 0)``)::

    min 0.5 v^T H v + f^T v   s.t.  |v_0| <= u_max,  |v_j| <= u' (j >= 1),
    f = F_x x - H[:, :m] u^a - GQ2 X^r_t - Rbar2 U^r_t,

where ``X^r_t`` and ``U^r_t`` stack the governor's reference preview
``x^r_{t+1..t+N}`` and ``u^r_{t..t+N-1}``.  :func:`condensed_qp` computes
enclosures of ``H``, ``F_x``, ``GQ2`` and ``Rbar2`` (exact in the floats
``A``, ``B``, ``Q``, ``R``, ``Q_f`` and the symmetric parts of the weights,
the matrices of the quadratic forms) in outward-rounded interval arithmetic
of elementwise IEEE operations, and takes their midpoints.  The controller
is built from those floats (:meth:`certificates.priors.LinearPrior.tracking_mpc`),
so the data of its QP are the same on every machine and their distance to
the exact data is proven.

:func:`data_error` then bounds the law the controller actually computes: the
exact minimiser of the QP with its float data, ``v_c``, against the exact
minimiser of the exact data, ``v*`` (for every state of ``X``, every
admissible ``u^a`` and every evaluation order of the float products):

    H (v_c - v*) = (H - H_f) v_c - (f_c - f*)
    =>  |v_c - v*|_2 <= (|f_c - f*|_2 + |H_f - H|_2 |v*|_2) / (lambda_min(H) - |H_f - H|_2).

``|v*|_2`` is at most the norm of the box's half-widths wherever ``v*`` lies
in the box, which is where the bound is used.  Each float product is bounded
by the standard ``|fl(a . b) - a . b| <= gamma_n |a| . |b|``
(``gamma_n = n u / (1 - n u)``, ``u = 2^-53``), valid for any summation order,
with or without fused multiply-adds; every bound here is evaluated so that its
own rounding errs upward (:func:`nonneg_matvec_up`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from .rounding import float_up
from .tightening import _rows_times

__all__ = ["CondensedQP", "U_ROUND", "condensed_qp", "costate_enclosure", "data_error", "gamma", "nonneg_matvec_up",
           "norm2_up", "reference_error"]

#: The unit roundoff of IEEE binary64 with round to nearest.
U_ROUND = 2.0 ** -53
#: The smallest positive subnormal: a product that underflows loses at most half of it.
_ETA = 2.0 ** -1074


def gamma(n: int) -> float:
    """``gamma_n = n u / (1 - n u)`` rounded up: the relative error bound of an ``n``-term float dot product."""
    n = int(n)
    q = Fraction(n, 2 ** 53)
    if q >= 1:
        return math.inf
    return float_up(q / (1 - q))


def _up(x):
    return np.nextafter(x, np.inf)


def _down(x):
    return np.nextafter(x, -np.inf)


def nonneg_matvec_up(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Upper bounds of the exact ``M v`` for entrywise nonnegative ``M`` (k, n) and ``v`` (n,) or (n, p).

    The float product of nonnegative terms is at least ``(1 - gamma_n)`` times
    the exact one, less ``n`` half-subnormals for products that underflow; the
    bound divides by that factor and adds them, rounding upward.
    """
    M, v = np.asarray(M, float), np.asarray(v, float)
    n = M.shape[1]
    y = M @ v
    scale = float_up(1 / (1 - Fraction(gamma(n)))) if n else 1.0
    return _up(_up(y * scale) + n * _ETA)


def norm2_up(v: np.ndarray, axis: int | None = None):
    """Proven upper bounds of ``|v|_2`` (over ``axis``; all of ``v`` when None): squares, sums and the
    square root each rounded to nearest, then moved one float up."""
    v = np.abs(np.asarray(v, float))
    if axis is None:
        v, axis = v.reshape(-1), 0
    v = np.moveaxis(v, axis, 0)
    acc = np.zeros(v.shape[1:])
    for row in v:
        acc = _up(acc + _up(row * row))
    out = _up(np.sqrt(acc))
    return float(out) if out.ndim == 0 else out


# --------------------------------------------------------------------------- the condensation, enclosed


def _imatmul(Ml, Mh, Xl, Xh) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of ``M X`` for interval matrices ``M`` (p, q) and ``X`` (q, k), outward rounded."""
    lo, hi = _rows_times(np.asarray(Xl, float).T, np.asarray(Xh, float).T, np.asarray(Ml, float).T,
                         np.asarray(Mh, float).T)
    return lo.T, hi.T


def _iadd(a, b) -> tuple[np.ndarray, np.ndarray]:
    return np.nextafter(a[0] + b[0], -np.inf), np.nextafter(a[1] + b[1], np.inf)


def _isym(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of ``(M + M^T) / 2`` (the matrix of the quadratic form ``x^T M x``)."""
    S = M + M.T
    return np.nextafter(S, -np.inf) / 2, np.nextafter(S, np.inf) / 2


def costate_enclosure(A, B, Q, R, Q_f, N: int, X0: np.ndarray, Z: np.ndarray,
                      Xref: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """An enclosure of the gradient of the MPC cost in the inputs, for ``k`` columns at once.

    The cost is ``sum_{i=1}^{N} |x_i - r_i|^2_{Q_i} + sum_{j<N} |u_j|^2_R``
    (``Q_i = Q`` for ``i < N``, ``Q_N = Q_f``; the symmetric parts), with
    ``x_0`` the columns of ``X0`` (d, k), ``u_j`` the row blocks of ``Z``
    (N m, k) and ``r_i`` the row blocks of ``Xref`` (N d, k; zero if None),
    all floats taken at their exact values.  Its gradient in
    ``z = (u_0, ..., u_{N-1})`` is ``H Z + F_x X0 - GQ2 Xref``: the costate
    recursion ``lambda_N = 2 Q_f (x_N - r_N)``,
    ``lambda_i = 2 Q (x_i - r_i) + A^T lambda_{i+1}``,
    ``g_j = 2 R u_j + B^T lambda_{j+1}``, in outward-rounded interval
    arithmetic made of elementwise IEEE operations only (no BLAS), so the
    result is the same on every machine.

    Returns
    -------
    lo, hi : (N m, k) floats with ``lo <= gradient <= hi`` entrywise.
    """
    A, B = np.asarray(A, float), np.asarray(B, float)
    d, m = B.shape
    Qs, Rs, Qfs = (_isym(np.atleast_2d(np.asarray(M, float))) for M in (Q, R, Q_f))
    Z = np.asarray(Z, float)
    U = [(Z[j * m:(j + 1) * m], Z[j * m:(j + 1) * m]) for j in range(N)]
    X = [(np.asarray(X0, float), np.asarray(X0, float))]
    for j in range(N):
        X.append(_iadd(_imatmul(A, A, *X[-1]), _imatmul(B, B, *U[j])))
    if Xref is not None:
        Xref = np.asarray(Xref, float)
        X = [X[0]] + [_iadd(X[i], (-Xref[(i - 1) * d:i * d], -Xref[(i - 1) * d:i * d])) for i in range(1, N + 1)]
    lam = _imatmul(2 * Qfs[0], 2 * Qfs[1], *X[N])
    G = [None] * N
    for j in range(N - 1, -1, -1):
        G[j] = _iadd(_imatmul(2 * Rs[0], 2 * Rs[1], *U[j]), _imatmul(B.T, B.T, *lam))
        if j > 0:
            lam = _iadd(_imatmul(2 * Qs[0], 2 * Qs[1], *X[j]), _imatmul(A.T, A.T, *lam))
    return np.vstack([g[0] for g in G]), np.vstack([g[1] for g in G])


@dataclass(frozen=True)
class CondensedQP:
    """The condensed data of ``e:MPC`` (see the module docstring): floats and their proven distance to the exact data.

    Attributes
    ----------
    N, d, m : horizon, states, inputs.
    H_f, Fx_f, GQ2_f, Rbar2_f : the floats the controller uses for ``H`` (N m, N m),
        ``F_x`` (N m, d), ``GQ2 = 2 Gamma^T Qbar`` (N m, N d) and ``Rbar2 = 2 Rbar`` (N m, N m).
    dH, dFx, dGQ2, dRbar2 : floats bounding ``|float - exact|`` entrywise (rounded up).
    dH_F : proven upper bound of ``|H_f - H|_F`` (hence of the spectral norm).
    """

    N: int
    d: int
    m: int
    H_f: np.ndarray
    Fx_f: np.ndarray
    GQ2_f: np.ndarray
    Rbar2_f: np.ndarray
    dH: np.ndarray
    dFx: np.ndarray
    dGQ2: np.ndarray
    dRbar2: np.ndarray
    dH_F: float

    def floats(self) -> dict[str, np.ndarray]:
        """``{"H", "Fx", "GQ2", "Rbar2"}``: the matrices :class:`~controller.tracking_mpc.TrackingMPC` takes."""
        return {"H": self.H_f, "Fx": self.Fx_f, "GQ2": self.GQ2_f, "Rbar2": self.Rbar2_f}

    @property
    def Fxa_f(self) -> np.ndarray:
        """``[F_x, -H[:, :m]]`` in floats: the map of ``(x, u^a)`` to the linear term."""
        return np.hstack([self.Fx_f, -self.H_f[:, :self.m]])

    @property
    def dFxa(self) -> np.ndarray:
        return np.hstack([self.dFx, self.dH[:, :self.m]])


def _pinned(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The float midpoint of each enclosure and a bound of its distance to any point of it (rounded up)."""
    mid = lo / 2 + hi / 2
    err = np.maximum(np.nextafter(mid - lo, np.inf), np.nextafter(hi - mid, np.inf))
    return mid, np.maximum(err, 0.0)


_CACHE: dict = {}
_CACHE_MAX = 16


def condensed_qp(A, B, Q, R, Q_f, N: int) -> CondensedQP:
    """The floats of the condensed QP of ``e:MPC`` and their proven errors (cached per data).

    ``H`` is enclosed from the gradient of the cost at ``Z = I``, ``F_x`` at
    ``X0 = I``, ``GQ2`` from the reference columns
    (:func:`costate_enclosure`); ``H``'s enclosures of ``(i, j)`` and
    ``(j, i)`` are intersected, so its float midpoints are symmetric.
    ``Rbar2 = 2 I (x) (R + R^T)/2``.  The floats are the midpoints of the
    enclosures (elementwise IEEE arithmetic: the same on every machine), the
    errors the distances to the enclosures' ends, rounded up.
    """
    A, B = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(B, float))
    Q, R, Q_f = (np.atleast_2d(np.asarray(M, float)) for M in (Q, R, Q_f))
    N = int(N)
    key = (N, A.shape, B.shape, A.tobytes(), B.tobytes(), Q.tobytes(), R.tobytes(), Q_f.tobytes())
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    d, m = B.shape
    Nm, Nd = N * m, N * d
    Hl, Hh = costate_enclosure(A, B, Q, R, Q_f, N, np.zeros((d, Nm)), np.eye(Nm))
    Hl, Hh = np.maximum(Hl, Hl.T), np.minimum(Hh, Hh.T)
    Fl, Fh = costate_enclosure(A, B, Q, R, Q_f, N, np.eye(d), np.zeros((Nm, d)))
    Gl, Gh = costate_enclosure(A, B, Q, R, Q_f, N, np.zeros((d, Nd)), np.zeros((Nm, Nd)), np.eye(Nd))
    Rl, Rh = _isym(R)
    Rbl, Rbh = np.kron(np.eye(N), 2 * Rl), np.kron(np.eye(N), 2 * Rh)
    (H_f, dH), (Fx_f, dFx), (GQ2_f, dGQ2), (Rbar2_f, dRbar2) = (
        _pinned(lo, hi) for lo, hi in ((Hl, Hh), (Fl, Fh), (-Gh, -Gl), (Rbl, Rbh)))
    out = CondensedQP(N=N, d=d, m=m, H_f=H_f, Fx_f=Fx_f, GQ2_f=GQ2_f, Rbar2_f=Rbar2_f, dH=dH, dFx=dFx,
                      dGQ2=dGQ2, dRbar2=dRbar2, dH_F=norm2_up(dH))
    for M in (out.H_f, out.Fx_f, out.GQ2_f, out.Rbar2_f, out.dH, out.dFx, out.dGQ2, out.dRbar2):
        M.setflags(write=False)
    if len(_CACHE) >= _CACHE_MAX:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = out
    return out


# --------------------------------------------------------------------------- the controller's float law


def reference_error(cqp: CondensedQP, Xr: np.ndarray, Ur: np.ndarray) -> np.ndarray:
    """Upper bounds of ``|fref_f - fref*|`` per entry, for preview columns ``Xr`` (N d, k), ``Ur`` (N m, k).

    ``fref_f = fl(fl(-GQ2_f Xr) - fl(Rbar2_f Ur))`` is what the controller
    computes (in any order), ``fref* = -GQ2 Xr - Rbar2 Ur`` the exact linear
    term of the reference (the float preview taken at its exact value).
    Shape (N m, k).
    """
    aX, aU = np.abs(np.asarray(Xr, float)), np.abs(np.asarray(Ur, float))
    gX, gU = gamma(cqp.N * cqp.d), gamma(cqp.N * cqp.m)
    pX = nonneg_matvec_up(np.abs(cqp.GQ2_f), aX)  # >= |GQ2_f| |Xr|
    pU = nonneg_matvec_up(np.abs(cqp.Rbar2_f), aU)
    dX = nonneg_matvec_up(cqp.dGQ2, aX)  # >= |GQ2_f - GQ2| |Xr|
    dU = nonneg_matvec_up(cqp.dRbar2, aU)
    cX = _up(U_ROUND * _up(1 + gX) + gX)  # the product's own error plus its share of the subtraction's
    cU = _up(U_ROUND * _up(1 + gU) + gU)
    # Products that underflow: at most half a subnormal each, in the controller's sums and in these bounds.
    tiny = (cqp.N * (cqp.d + cqp.m)) * _ETA
    return _up(_up(_up(_up(cX * pX) + dX) + _up(_up(cU * pU) + dU)) + tiny)


def data_error(cqp: CondensedQP, x_abs: np.ndarray, ua_max: np.ndarray, box: np.ndarray, lam_H: float,
               fref_error: np.ndarray | float = 0.0, fref_abs: np.ndarray | float = 0.0):
    """``delta``: proven bounds of ``|v_c - v*|_2`` (the controller's float-data minimiser against the exact one).

    Parameters
    ----------
    cqp : the condensed QP (floats and their errors).
    x_abs : (d,) ``max |x_i|`` over the states considered (e.g. over X).
    ua_max : (m,) ``|u^a_i| <= ua_max_i``.
    box : (N m,) half-widths of the QP's box (``u_max`` for ``v_0``, ``u'`` after); ``|v*|_2 <= |box|_2``
        wherever ``v*`` lies in it.
    lam_H : a proven lower bound of ``lambda_min(H)``.
    fref_error : (N m,) or (N m, k): bounds of ``|fref_f - fref*|`` (:func:`reference_error`; 0 once the
        reference is 0), one column per step.
    fref_abs : same shape: bounds of the controller's ``|fref_f|``.

    Returns
    -------
    float, or (k,) floats for columns: ``delta`` rounded up (``inf`` when ``|H_f - H| >= lambda_min(H)``).
    """
    xa = np.concatenate([np.asarray(x_abs, float), np.asarray(ua_max, float)])
    g = gamma(cqp.d + cqp.m)
    prod = nonneg_matvec_up(np.abs(cqp.Fxa_f), xa)  # >= |Fxa_f| |xa|
    # |fl(fl(Fxa xa) + fref) - f*| <= (u (1 + g) + g) |Fxa||xa| + u |fref_f| + |Fxa_f - Fxa||xa| + |fref_f - fref*|
    c = _up(U_ROUND * _up(1 + g) + g)
    base = _up(_up(c * prod) + nonneg_matvec_up(cqp.dFxa, xa))
    ferr, fabs = np.asarray(fref_error, float), np.asarray(fref_abs, float)
    cols = max(ferr.ndim, fabs.ndim) == 2
    shape = (cqp.N * cqp.m, ferr.shape[1] if ferr.ndim == 2 else fabs.shape[1]) if cols else (cqp.N * cqp.m,)
    ferr, fabs = np.broadcast_to(ferr, shape), np.broadcast_to(fabs, shape)
    base = base[:, None] if cols else base
    df = _up(_up(base + _up(U_ROUND * fabs)) + ferr)
    df = _up(df + (cqp.d + cqp.m) * _ETA)  # underflowing products in the controller's sums
    den = _down(lam_H - cqp.dH_F)
    if not den > 0:
        return np.full(shape[1], np.inf) if cols else math.inf
    num = _up(norm2_up(df, axis=0) + _up(cqp.dH_F * norm2_up(box)))
    out = _up(num / den)
    return out if cols else float(out)
