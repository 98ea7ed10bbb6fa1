"""Lipschitz constant of the feature map ``x -> z_L(x)`` (hence of ``phi``).

Three numbers, in the 2-norm:

* :func:`spectral_norm_product`: ``prod_k |W_k|_2 * slope_k`` (sound, loose);
* :func:`lipsdp_neuron`: LipSDP-Neuron (Fazlyab, Robey, Hassani, Morari,
  Pappas, NeurIPS 2019, Theorem 2) with one multiplier per neuron, solved
  with Clarabel and then re-checked in exact rational arithmetic after a
  small inflation of ``rho = L^2`` (sound once verified);
* :func:`empirical_lipschitz`: the largest Jacobian norm found at points of
  the box (a lower bound of the Lipschitz constant on the box).

``phi = [1; z_L]`` has the same Lipschitz constant as ``z_L``.  The two
upper bounds are global (over ``R^d``), so they also bound the constant on
any box; the empirical value is for the box it was given.

The LMI
-------
Let ``zeta = [z_0; z_1; ...; z_L]`` (``z_0 = x``), ``v = A zeta`` the stacked
pre-activations with ``A = [blkdiag(W_1, ..., W_L), 0]`` and ``B zeta =
[z_1; ...; z_L]`` with ``B = [0, I]``.  Each neuron's activation is slope
restricted to ``[alpha_i, beta_i]``, so for the increments of two inputs
``(dz_i - alpha_i dv_i)(beta_i dv_i - dz_i) >= 0``; with ``T = diag(lambda)
>= 0``::

    M(rho, lambda) = [A; B]^T [[-2 alpha beta T, (alpha + beta) T],
                               [(alpha + beta) T, -2 T        ]] [A; B]
                     - rho E_0^T E_0 + E_L^T C^T C E_L   <=  0

(``E_k`` selects ``z_k``, ``C`` is the output map, the identity here) implies
``|dz_L|^2 <= rho |dx|^2``.  Layers with the identity activation are first
multiplied into their neighbours (exactly, in rational arithmetic for the
check), so they need no multiplier.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Sequence

import numpy as np

from controller.network import ACTIVATIONS, LEAKY_SLOPE, Weights

#: Slope bounds ``[alpha, beta]`` of each activation (its derivative's range).
SLOPES: dict[str, tuple[float, float]] = {
    "relu": (0.0, 1.0),
    "tanh": (0.0, 1.0),
    "sigmoid": (0.0, 0.25),
    "softplus": (0.0, 1.0),
    "elu": (0.0, 1.0),
    "leaky_relu": (LEAKY_SLOPE, 1.0),
    "identity": (1.0, 1.0),
}

#: Relative inflations of rho tried, in order, by the exact post-check.
INFLATIONS = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2)

_EPS = float(np.finfo(float).eps)


def _check(weights: Weights, activations: Sequence[str]) -> None:
    if len(weights) != len(activations):
        raise ValueError(f"{len(weights)} layers but {len(activations)} activations")
    unknown = [a for a in activations if a not in ACTIVATIONS or a not in SLOPES]
    if unknown:
        raise ValueError(f"unknown activation(s) {unknown}; known: {sorted(SLOPES)}")


# ---------------------------------------------------------------------------
# Exact arithmetic helpers
# ---------------------------------------------------------------------------


def _to_fraction_matrix(M: np.ndarray) -> np.ndarray:
    M = np.asarray(M)
    if M.dtype == object:
        return np.vectorize(Fraction, otypes=[object])(M) if M.size else M
    out = np.empty(M.shape, dtype=object)
    for idx, val in np.ndenumerate(M):
        out[idx] = Fraction(float(val))
    return out


def _exact_psd_local(M: np.ndarray) -> tuple[bool, Fraction | None]:
    """Is the rational symmetric matrix ``M`` positive semidefinite?

    Symmetric Gaussian elimination (``LDL^T`` without pivoting) in exact
    rational arithmetic: a negative pivot refutes, a zero pivot requires the
    rest of its row to be zero (true for every PSD matrix), and a matrix that
    passes is ``L D L^T`` with ``D >= 0``.  Returns ``(holds, min_pivot)``.
    """
    A = [[Fraction(x) for x in row] for row in np.asarray(M, dtype=object)]
    n = len(A)
    for i in range(n):
        for j in range(i):
            if A[i][j] != A[j][i]:
                raise ValueError("matrix is not exactly symmetric")
    min_pivot: Fraction | None = None
    for k in range(n):
        p = A[k][k]
        min_pivot = p if min_pivot is None else min(min_pivot, p)
        if p < 0:
            return False, min_pivot
        if p == 0:
            if any(A[k][j] != 0 for j in range(k + 1, n)):
                return False, min_pivot
            continue
        row = A[k]
        for i in range(k + 1, n):
            f = A[i][k]
            if f == 0:
                continue
            f = f / p
            Ai = A[i]
            for j in range(i, n):
                if row[j]:
                    Ai[j] -= f * row[j]
            for j in range(i + 1, n):
                A[j][i] = Ai[j]
    return True, min_pivot


def _exact_psd(M: np.ndarray) -> bool:
    """Is the rational symmetric matrix ``M`` positive semidefinite (exactly)?

    Uses ``certificates.exact.exact_psd`` (the project's shared checker) when
    that module is importable, else the local rational ``LDL^T`` above (the
    same algorithm).
    """
    try:
        from certificates.exact import exact_psd  # type: ignore[import-not-found]
    except ImportError:  # pragma: no cover - depends on the checkout
        return _exact_psd_local(M)[0]
    return bool(exact_psd(M).holds)


def _exact_nsd(M: np.ndarray) -> bool:
    """Is the rational symmetric matrix ``M`` negative semidefinite (exactly)?"""
    return _exact_psd(-np.asarray(M, dtype=object))


def _exact_nsd_local(M: np.ndarray) -> bool:
    return _exact_psd_local(-np.asarray(M, dtype=object))[0]


# ---------------------------------------------------------------------------
# Spectral-norm product
# ---------------------------------------------------------------------------


def _spectral_norm_upper(W: np.ndarray, exact_max_dim: int = 40) -> float:
    """An upper bound of ``|W|_2``, checked exactly for small matrices.

    The SVD value is inflated by ``8 (n + m) eps`` (the backward error of a
    stable SVD); for matrices whose smaller side is at most
    ``exact_max_dim`` the inflated value ``s`` is then certified exactly
    (``s^2 I - W W^T >= 0`` in rationals), and doubled-inflated until it is.
    """
    W = np.asarray(W, dtype=float)
    if W.size == 0:
        return 0.0
    s = float(np.linalg.norm(W, 2))
    s = s * (1.0 + 8.0 * sum(W.shape) * _EPS) + np.finfo(float).tiny
    if min(W.shape) > exact_max_dim:
        return s
    Wf = _to_fraction_matrix(W if W.shape[0] <= W.shape[1] else W.T)
    G = Wf @ Wf.T
    rel = 8.0 * sum(W.shape) * _EPS
    for _ in range(60):
        S2 = Fraction(s) ** 2
        M = -G.copy()
        for i in range(M.shape[0]):
            M[i, i] += S2
        if _exact_psd(M):
            return s
        rel *= 2.0
        s = s * (1.0 + rel)
    raise RuntimeError("could not certify a spectral-norm bound")  # pragma: no cover


def spectral_norm_product(weights: Weights, activations: Sequence[str]) -> float:
    """Sound upper bound ``prod_k |W_k|_2 max|act_k'|`` of Lip(``z_L``)."""
    _check(weights, activations)
    value = 1.0
    for (W, _), act in zip(weights, activations):
        value *= _spectral_norm_upper(W) * SLOPES[act][1]
    # rounding of the product itself (L multiplications)
    return float(value * (1.0 + 2.0 * (len(weights) + 1) * _EPS))


# ---------------------------------------------------------------------------
# LipSDP-Neuron
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _Collapsed:
    """Network with identity layers multiplied into their neighbours."""

    layers: tuple[np.ndarray, ...]  # W of each non-identity layer (float)
    layers_exact: tuple[np.ndarray, ...]  # the same, exact rationals
    slopes: tuple[tuple[float, float], ...]
    out: np.ndarray  # output map C (float)
    out_exact: np.ndarray
    d: int


def _collapse(weights: Weights, activations: Sequence[str]) -> _Collapsed:
    d = np.asarray(weights[0][0]).shape[1]
    pend = np.eye(d)
    pend_x = _to_fraction_matrix(np.eye(d))
    layers, layers_x, slopes = [], [], []
    for (W, _), act in zip(weights, activations):
        W = np.asarray(W, dtype=float)
        cur = W @ pend
        cur_x = _to_fraction_matrix(W) @ pend_x
        if act == "identity":
            pend, pend_x = cur, cur_x
            continue
        layers.append(cur)
        layers_x.append(cur_x)
        slopes.append(SLOPES[act])
        n = W.shape[0]
        pend, pend_x = np.eye(n), _to_fraction_matrix(np.eye(n))
    return _Collapsed(tuple(layers), tuple(layers_x), tuple(slopes), pend, pend_x, d)


def _lmi_blocks(net: _Collapsed, exact: bool):
    """Constant pieces of ``M``: ``A``, ``B``, per-neuron alpha/beta, ``E_0``, out."""
    Ws = net.layers_exact if exact else net.layers
    sizes = [W.shape[0] for W in Ws]
    N = sum(sizes)
    n_in = [net.d] + sizes[:-1]
    dim = net.d + N
    zero = Fraction(0) if exact else 0.0
    dtype = object if exact else float
    A = np.full((N, dim), zero, dtype=dtype)
    r = c = 0
    for W, ni in zip(Ws, n_in):
        A[r : r + W.shape[0], c : c + ni] = W
        r += W.shape[0]
        c += ni
    B = np.full((N, dim), zero, dtype=dtype)
    for i in range(N):
        B[i, net.d + i] = Fraction(1) if exact else 1.0
    alpha = [a for (a, _), n in zip(net.slopes, sizes) for _ in range(n)]
    beta = [b for (_, b), n in zip(net.slopes, sizes) for _ in range(n)]
    C = net.out_exact if exact else net.out
    n_last = C.shape[1]
    Pout = np.full((dim, dim), zero, dtype=dtype)
    Pout[dim - n_last :, dim - n_last :] = C.T @ C
    return A, B, alpha, beta, Pout, dim, N


def _lmi_exact(net: _Collapsed, rho: Fraction, lam: Sequence[Fraction]) -> np.ndarray:
    A, B, alpha, beta, Pout, dim, N = _lmi_blocks(net, exact=True)
    M = Pout.copy()
    for i in range(net.d):
        M[i, i] -= rho
    for i in range(N):
        li = lam[i]
        if li == 0:
            continue
        a = Fraction(alpha[i])
        b = Fraction(beta[i])
        ai = A[i]
        # li * (-2ab a a^T + (a+b)(a b^T + b a^T) - 2 b b^T)
        nzA = [j for j in range(dim) if ai[j] != 0]
        k = net.d + i  # the only nonzero of b_i
        if a * b != 0:
            coef = -2 * a * b * li
            for p in nzA:
                for q in nzA:
                    M[p, q] += coef * ai[p] * ai[q]
        coef = (a + b) * li
        for p in nzA:
            M[p, k] += coef * ai[p]
            M[k, p] += coef * ai[p]
        M[k, k] -= 2 * li
    return M


def _neuron_matrices(A: np.ndarray, alpha, beta, d: int, dim: int):
    """Sparse ``(dim^2, N)`` matrix whose column ``i`` is ``vec(G_i)``,

    ``G_i = -2 a b a_i a_i^T + (a + b)(a_i e_k^T + e_k a_i^T) - 2 e_k e_k^T``
    with ``a_i`` the row of ``A`` for neuron ``i`` and ``k = d + i`` (its
    output coordinate); each ``G_i`` is symmetric, so the vec order is moot.
    """
    import scipy.sparse as sp

    rows, cols, vals = [], [], []
    for i in range(A.shape[0]):
        a, b = alpha[i], beta[i]
        nz = np.flatnonzero(A[i])
        ai = A[i, nz]
        k = d + i
        entries: dict[tuple[int, int], float] = {}
        if a * b != 0.0:
            outer = -2.0 * a * b * np.outer(ai, ai)
            for p, q in np.ndindex(outer.shape):
                entries[(nz[p], nz[q])] = entries.get((nz[p], nz[q]), 0.0) + outer[p, q]
        for p, v in zip(nz, ai):
            entries[(p, k)] = entries.get((p, k), 0.0) + (a + b) * v
            entries[(k, p)] = entries.get((k, p), 0.0) + (a + b) * v
        entries[(k, k)] = entries.get((k, k), 0.0) - 2.0
        for (p, q), v in entries.items():
            rows.append(q * dim + p)  # column-major vec
            cols.append(i)
            vals.append(v)
    return sp.csc_matrix((vals, (rows, cols)), shape=(dim * dim, A.shape[0]))


def lmi_matrix(
    weights: Weights, activations: Sequence[str], rho: float, multipliers: Sequence[float]
) -> np.ndarray:
    """The LipSDP-Neuron matrix ``M(rho, lambda)`` in floating point.

    ``multipliers`` has one entry per neuron of the non-identity layers (in
    layer order).  ``M <= 0`` certifies ``Lip(z_L) <= sqrt(rho)``.
    """
    net = _collapse(weights, activations)
    A, B, alpha, beta, Pout, dim, N = _lmi_blocks(net, exact=False)
    lam = np.asarray(multipliers, dtype=float)
    al, be = np.asarray(alpha), np.asarray(beta)
    M = (
        A.T @ np.diag(-2 * al * be * lam) @ A
        + A.T @ np.diag((al + be) * lam) @ B
        + B.T @ np.diag((al + be) * lam) @ A
        + B.T @ np.diag(-2 * lam) @ B
        + Pout
    )
    M[: net.d, : net.d] -= rho * np.eye(net.d)
    return M


def check_lipsdp_certificate(
    weights: Weights, activations: Sequence[str], rho: float, multipliers: Sequence[float]
) -> bool:
    """Exact check: is ``M(rho, lambda) <= 0`` in rational arithmetic?

    The weights, ``rho`` and the multipliers are read as the exact rationals
    of their float values; negative multipliers make the check fail (they
    would not give a valid quadratic constraint).
    """
    _check(weights, activations)
    lam = [Fraction(float(v)) for v in multipliers]
    if any(v < 0 for v in lam):
        return False
    net = _collapse(weights, activations)
    N = sum(W.shape[0] for W in net.layers)
    if len(lam) != N:
        raise ValueError(f"{len(lam)} multipliers for {N} neurons")
    M = _lmi_exact(net, Fraction(float(rho)), lam)
    return _exact_nsd(M)


@dataclass(frozen=True)
class LipSDPResult:
    """Outcome of :func:`lipsdp_neuron`.

    ``bound`` is sound: ``sqrt(rho_verified)`` when the exact check passed
    (``verified``), otherwise the spectral-norm product.  ``raw`` is the
    solver's ``sqrt(rho)`` before inflation (not proven).
    """

    bound: float
    verified: bool
    raw: float | None
    rho: float | None
    inflation: float | None
    multipliers: tuple[float, ...]
    solve_time_s: float
    verify_time_s: float
    status: str
    method: str
    product: float = field(default=float("nan"))

    def to_dict(self) -> dict:
        return {
            "bound": float(self.bound),
            "verified": bool(self.verified),
            "raw": None if self.raw is None else float(self.raw),
            "rho": None if self.rho is None else float(self.rho),
            "inflation": None if self.inflation is None else float(self.inflation),
            "multipliers": [float(v) for v in self.multipliers],
            "solve_time_s": float(self.solve_time_s),
            "verify_time_s": float(self.verify_time_s),
            "status": self.status,
            "method": self.method,
            "product": float(self.product),
        }


def _sqrt_up(rho: float) -> float:
    """A float ``L`` with ``L^2 >= rho`` exactly."""
    L = math.sqrt(rho)
    R = Fraction(rho)
    while Fraction(L) ** 2 < R:
        L = math.nextafter(L, math.inf)
    return L


def lipsdp_neuron(
    weights: Weights,
    activations: Sequence[str],
    inflations: Sequence[float] = INFLATIONS,
    solver: str = "CLARABEL",
) -> LipSDPResult:
    """LipSDP-Neuron bound of Lip(``z_L``), post-verified exactly.

    Minimises ``rho`` over ``rho`` and ``lambda >= 0`` (one multiplier per
    neuron) subject to ``M(rho, lambda) <= 0`` (module docstring).  The
    solution is only approximately feasible, so ``rho`` is inflated by the
    relative factors ``inflations`` in turn until ``M`` with the inflated
    ``rho`` and the solver's multipliers (clipped at 0) is negative
    semidefinite in exact rational arithmetic.  If none passes (or the solver
    fails) the bound falls back to :func:`spectral_norm_product`.
    """
    import cvxpy as cp
    from controller.cvx import solve

    _check(weights, activations)
    product = spectral_norm_product(weights, activations)
    net = _collapse(weights, activations)
    A, B, alpha, beta, Pout, dim, N = _lmi_blocks(net, exact=False)

    t0 = time.perf_counter()
    rho = cp.Variable(nonneg=True)
    E0 = np.zeros((dim, dim))
    E0[: net.d, : net.d] = np.eye(net.d)
    if N:
        lam = cp.Variable(N, nonneg=True)
        # M = sum_i lam_i G_i + const, with vec(G_i) the columns of a sparse
        # matrix: far cheaper for cvxpy to compile than A^T diag(lam) A.
        G = _neuron_matrices(A, alpha, beta, net.d, dim)
        M = cp.reshape(G @ lam, (dim, dim), order="F") + Pout - rho * E0
    else:
        lam = None
        M = Pout - rho * E0
    M = 0.5 * (M + M.T)
    prob = cp.Problem(cp.Minimize(rho), [-M >> 0])
    status = "not solved"
    try:
        solve(prob, solver)
        status = str(prob.status)
    except cp.error.SolverError as exc:  # pragma: no cover - solver failure
        status = f"solver error: {exc}"
    solve_time = time.perf_counter() - t0

    t1 = time.perf_counter()
    rho_val = None if rho.value is None else float(rho.value)
    if lam is None:
        lam_val = np.zeros(0)
    elif lam.value is None:
        lam_val = None
    else:
        lam_val = np.maximum(np.asarray(lam.value, dtype=float), 0.0)

    if rho_val is None or lam_val is None or not np.isfinite(rho_val):
        return LipSDPResult(
            bound=product, verified=False, raw=None, rho=None, inflation=None,
            multipliers=(), solve_time_s=solve_time,
            verify_time_s=time.perf_counter() - t1, status=status,
            method=f"LipSDP-Neuron ({solver}) gave no solution ({status}); "
            "bound is the spectral-norm product",
            product=product,
        )

    rho_val = max(rho_val, 0.0)
    raw = math.sqrt(rho_val)
    lam_x = [Fraction(float(v)) for v in lam_val]
    # Scale-aware floor so that a zero rho can still be inflated.
    scale = max(rho_val, 1e-300)
    for infl in inflations:
        rho_try = scale * (1.0 + infl)
        M_x = _lmi_exact(net, Fraction(rho_try), lam_x)
        if _exact_nsd(M_x):
            bound = _sqrt_up(rho_try)
            return LipSDPResult(
                bound=bound, verified=True, raw=raw, rho=rho_try, inflation=infl,
                multipliers=tuple(float(v) for v in lam_val), solve_time_s=solve_time,
                verify_time_s=time.perf_counter() - t1, status=status,
                method=f"LipSDP-Neuron ({solver}), rho inflated by {infl:g} relative, "
                "M <= 0 checked by exact rational LDL^T",
                product=product,
            )
    return LipSDPResult(
        bound=product, verified=False, raw=raw, rho=None, inflation=None,
        multipliers=tuple(float(v) for v in lam_val), solve_time_s=solve_time,
        verify_time_s=time.perf_counter() - t1, status=status,
        method=f"LipSDP-Neuron ({solver}) not verified up to inflation "
        f"{max(inflations, default=0.0):g}; bound is the spectral-norm product",
        product=product,
    )


# ---------------------------------------------------------------------------
# Empirical (lower) bound
# ---------------------------------------------------------------------------


def _act_derivative(name: str, pre: np.ndarray) -> np.ndarray:
    if name == "relu":
        return (pre > 0.0).astype(float)
    if name == "tanh":
        t = np.tanh(pre)
        return 1.0 - t * t
    if name == "sigmoid":
        s = 0.5 * (1.0 + np.tanh(0.5 * pre))
        return s * (1.0 - s)
    if name == "softplus":
        return 0.5 * (1.0 + np.tanh(0.5 * pre))
    if name == "elu":
        return np.where(pre > 0.0, 1.0, np.exp(np.minimum(pre, 0.0)))
    if name == "leaky_relu":
        return np.where(pre > 0.0, 1.0, LEAKY_SLOPE)
    if name == "identity":
        return np.ones_like(pre)
    raise ValueError(f"unknown activation {name!r}")


#: Activations whose derivative jumps at 0 (the Jacobian there is one-sided).
_KINKED = frozenset({"relu", "leaky_relu"})


def jacobians(
    weights: Weights, activations: Sequence[str], x: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians ``dz_L/dx`` at the rows of ``x`` (shape ``(n, n_L, d)``).

    Also returns a mask of the points where every kinked activation
    (relu, leaky_relu) has a nonzero pre-activation, i.e. where ``z_L`` is
    differentiable and the Jacobian is a true derivative.
    """
    _check(weights, activations)
    z = np.atleast_2d(np.asarray(x, dtype=float))
    n, d = z.shape
    J = np.broadcast_to(np.eye(d), (n, d, d)).copy()
    smooth = np.ones(n, dtype=bool)
    for (W, b), act in zip(weights, activations):
        W = np.asarray(W, dtype=float)
        pre = z @ W.T + np.asarray(b, dtype=float)
        D = _act_derivative(act, pre)
        J = D[:, :, None] * np.einsum("ij,njk->nik", W, J)
        z = ACTIVATIONS[act](pre)
        if act in _KINKED:
            smooth &= np.all(pre != 0.0, axis=1)
    return J, smooth


def _jac_norms(weights, activations, x) -> np.ndarray:
    J, smooth = jacobians(weights, activations, x)
    norms = np.linalg.norm(J, ord=2, axis=(1, 2))
    return np.where(smooth, norms, 0.0)


def empirical_lipschitz(
    weights: Weights,
    activations: Sequence[str],
    lo: np.ndarray,
    hi: np.ndarray,
    n_samples: int = 2000,
    n_ascent: int = 20,
    seed: int = 0,
) -> float:
    """Lower bound of Lip(``z_L``) on the box ``[lo, hi]``.

    The largest ``|J(x)|_2`` over ``n_samples`` uniform points, the box
    centre and its vertices (up to 2^10 of them), then local ascent
    (L-BFGS-B on ``-|J(x)|_2`` with the box as bounds) from the
    ``n_ascent`` best points.  Only points inside the box where ``z_L`` is
    differentiable count, so every value is ``|J(x)|_2 <= Lip`` on the box.
    """
    from scipy.optimize import minimize

    lo = np.asarray(lo, dtype=float).ravel()
    hi = np.asarray(hi, dtype=float).ravel()
    d = lo.size
    if hi.size != d or np.any(lo > hi):
        raise ValueError("need lo <= hi of the same length")
    rng = np.random.default_rng(seed)
    pts = [lo + (hi - lo) * rng.random((n_samples, d)), (0.5 * (lo + hi))[None, :]]
    if d <= 10:
        corners = np.array(np.meshgrid(*[[l, h] for l, h in zip(lo, hi)], indexing="ij"))
        pts.append(corners.reshape(d, -1).T)
    X = np.vstack(pts)
    norms = _jac_norms(weights, activations, X)
    best = float(norms.max())

    order = np.argsort(-norms)[: max(0, n_ascent)]
    bounds = list(zip(lo, hi))

    def neg(x: np.ndarray) -> float:
        x = np.clip(x, lo, hi)
        return -float(_jac_norms(weights, activations, x[None, :])[0])

    for i in order:
        res = minimize(neg, X[i], method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": 100})
        x = np.clip(res.x, lo, hi)
        best = max(best, -neg(x))
    return best


# ---------------------------------------------------------------------------
# Summary
# ---------------------------------------------------------------------------


def network_lipschitz(
    weights: Weights,
    activations: Sequence[str],
    lo: np.ndarray,
    hi: np.ndarray,
    n_samples: int = 2000,
    n_ascent: int = 20,
    seed: int = 0,
) -> dict:
    """Both sides of Lip(``phi``) (= Lip(``z_L``)) on the box, JSON-ready.

    Keys: ``sound`` (min of the verified LipSDP bound and the product),
    ``empirical``, ``product``, ``lipsdp`` (verified bound or ``None``),
    ``lipsdp_raw``, ``verified``, ``inflation``, ``solve_time_s``, ``method``.
    """
    sdp = lipsdp_neuron(weights, activations)
    product = sdp.product
    emp = empirical_lipschitz(weights, activations, lo, hi, n_samples, n_ascent, seed)
    if sdp.verified and sdp.bound <= product:
        sound, method = sdp.bound, sdp.method
    elif sdp.verified:
        sound, method = product, "spectral-norm product (below the verified LipSDP bound)"
    else:
        sound, method = product, "spectral-norm product (" + sdp.method + ")"
    return {
        "sound": float(sound),
        "empirical": float(emp),
        "product": float(product),
        "lipsdp": float(sdp.bound) if sdp.verified else None,
        "lipsdp_raw": None if sdp.raw is None else float(sdp.raw),
        "verified": bool(sdp.verified),
        "inflation": None if sdp.inflation is None else float(sdp.inflation),
        "solve_time_s": float(sdp.solve_time_s),
        "method": method,
    }
