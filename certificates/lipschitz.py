"""Lipschitz constant of the feature map ``x -> z_L(x)`` (hence of ``phi``).

Three numbers, in the 2-norm:

* :func:`spectral_norm_product`: ``prod_k |W_k|_2 * slope_k`` (sound, loose),
  every norm proven (:func:`certificates.matrix_bounds.spectral_norm_upper`);
* :func:`lipsdp_neuron`: LipSDP-Neuron (Fazlyab, Robey, Hassani, Morari,
  Pappas, NeurIPS 2019, Theorem 2) with one multiplier per neuron: a float
  solution (by default the structured interior-point method of
  :mod:`certificates.lipsdp_ipm`) is *repaired* to a point of strict
  feasibility and then *proven* (:func:`verify_lipsdp_certificate`: an
  interval enclosure of the LMI matrix and a float Cholesky factor with a
  rigorous residual bound, :mod:`certificates.float_psd`); sound once
  verified, else the product with the reason;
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
multiplied into their neighbours (in interval arithmetic for the proof,
exactly in rationals for :func:`check_lipsdp_certificate`), so they need no
multiplier.  ``S = -M`` is block tridiagonal over ``(z_0, ..., z_L)``.

The proof (:func:`lipsdp_neuron`)
---------------------------------
1. *Candidate.*  Multipliers ``lambda`` from a float solver (every dual
   iterate of the interior-point method is strictly feasible; a cvxpy
   solution, ``solver="CLARABEL"`` or ``"SCS"``, is clipped at 0).
2. *Repair.*  ``lambda_theta = (1 - theta) lambda + theta lambda_0`` for
   ``theta`` in :data:`REPAIR_MIX` (``lambda_0`` the strictly feasible
   multipliers of the product of norms, :func:`certificates.lipsdp_ipm.feasible_start`;
   ``S`` is affine, so the mix is feasible once the float candidate is only
   slightly infeasible), then ``rho = rho_min (1 + eta)`` for ``eta`` in
   :data:`INFLATIONS`, ``rho_min = lambda_max(S_01 Y^-1 S_10 - S_00)`` the
   least ``rho`` for those multipliers (a float Schur complement).
3. *Check.*  The first ``(rho, lambda_theta)`` for which every matrix of the
   interval enclosure of ``S`` is proven positive definite gives the bound
   ``sqrt(rho)`` rounded up.  The check never trusts the solver, LAPACK or
   the enclosure's midpoint: see :mod:`certificates.float_psd`.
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

#: Relative inflations of ``rho`` above the least ``rho`` of the multipliers, tried in order by the proof.  The
#: first ones suffice for a solved candidate (the check needs a margin of about ``10 n u`` on the scaled matrix);
#: the last ones rescue a poor one at a cost of at most 1 %.
INFLATIONS = (1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2)

#: Weights ``theta`` of the strictly feasible start in the repair ``(1 - theta) lambda + theta lambda_0``, in order.
REPAIR_MIX = (0.0, 1e-9, 1e-7, 1e-5, 1e-3, 1e-1, 1.0)

#: Fixed settings of the cvxpy solvers (their defaults).  Measured on [2, 32, 32, 16]: the repaired SCS solution
#: proves a bound up to 5 % above the optimum (1.6 % with eps 1e-6, at 4x the time); Clarabel's is within 1e-9.
CVXPY_OPTIONS: dict[str, dict] = {"CLARABEL": {}, "SCS": {}}

#: The solvers :func:`lipsdp_neuron` takes: the structured interior-point method, or cvxpy with a named solver.
SOLVERS = ("IPM", "CLARABEL", "SCS")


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


#: Relative margins ``t = s (1 + m)`` above a float SVD value ``s`` tried, in order, by :func:`_spectral_norm_upper`.
_NORM_MARGINS = (1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2)


def _gram_enclosure(G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Floats ``lo <= G^T G <= hi`` (exactly symmetric) for a float matrix ``G`` (``p x n``).

    ``s = sum_k G_k^T G_k`` as a recursive sum of rounded products (numpy
    elementwise, rows in order), so by (R3) of :mod:`certificates.matrix_bounds`
    ``|s_ij - (G^T G)_ij| <= gamma_p sum_k |G_ki| |G_kj| + p 2^-1074 <=
    gamma_p c_i c_j + p 2^-1074`` with ``c_i >= |G e_i|_2`` (Cauchy-Schwarz);
    the error bound and the ends are rounded outward.
    """
    from .float_psd import _fro_upper
    from .matrix_bounds import down, gamma, up

    p, n = G.shape
    s = np.zeros((n, n))
    with np.errstate(all="ignore"):
        for k in range(p):
            s += G[k][:, None] * G[k][None, :]
        c = np.array([_fro_upper(G[:, i]) for i in range(n)])
        err = up(up(gamma(p) * up(c[:, None] * c[None, :])) + p * 2.0**-1074)
        lo, hi = down(s - err), up(s + err)
    return np.maximum(lo, lo.T), np.minimum(hi, hi.T)


#: Relative margins ``t = s (1 + m)`` above a float estimate ``s`` of the norm tried, in order, by
#: :func:`_spectral_norm_upper`, as multiples of ``(n + 3) u`` (the proof needs about ten of them).
_NORM_MARGINS = (16.0, 256.0, 4096.0, 2.0**20, 2.0**30, 2.0**40)


def _spectral_norm_upper(W: np.ndarray) -> float:
    """A proven upper bound of ``|W|_2``.

    The candidate ``t = s (1 + m)`` from a float value ``s`` (the root of the
    largest eigenvalue of the Gram matrix) is proven by ``t^2 I - W^T W > 0``
    (the smaller Gram matrix): ``W^T W`` enclosed by :func:`_gram_enclosure`,
    ``t^2`` by the two roundings of ``t t``, the interval matrix proven
    positive definite by :func:`certificates.float_psd.prove_psd`; if no
    margin works, the Frobenius norm rounded up (always a bound).
    """
    import scipy.linalg as sla

    from .float_psd import _fro_upper, prove_psd
    from .matrix_bounds import down, interval_add, up

    W = np.asarray(W, dtype=float)
    if W.size == 0 or not np.any(W):
        return 0.0
    if not np.all(np.isfinite(W)):
        return math.inf
    fro = _fro_upper(W)
    G = W if W.shape[0] >= W.shape[1] else W.T  # |W|_2 = |W^T|_2; the Gram matrix of the smaller order
    n = G.shape[1]
    if n == 1:
        return fro
    g_lo, g_hi = _gram_enclosure(G)
    F = G.T @ G
    top = float(sla.eigh(0.5 * (F + F.T), eigvals_only=True, subset_by_index=[n - 1, n - 1])[0])
    s = math.sqrt(max(top, 0.0))
    idx = np.arange(n)
    for factor in _NORM_MARGINS:
        t = float(up(s * (1.0 + factor * (n + 3) * 2.0**-53)))
        if not t < fro:
            break
        lo, hi = -g_hi, -g_lo
        lo[idx, idx], hi[idx, idx] = interval_add(lo[idx, idx], hi[idx, idx], float(down(t * t)), float(up(t * t)))
        if prove_psd(lo, hi).holds:
            return t
    return fro


def spectral_norm_product(weights: Weights, activations: Sequence[str]) -> float:
    """Sound upper bound ``prod_k |W_k|_2 max|act_k'|`` of Lip(``z_L``)."""
    from .rounding import mul_up

    from .lipsdp_ipm import blas_single_thread

    _check(weights, activations)
    factors = []
    with blas_single_thread():  # the float candidates, hence the bound's last bits, independent of the threads
        for (W, _), act in zip(weights, activations):
            factors += [_spectral_norm_upper(W), SLOPES[act][1]]
    if 0.0 in factors:
        return 0.0
    if not all(math.isfinite(f) for f in factors):
        return math.inf
    return mul_up(*factors)  # the exact product of the proven factors, rounded up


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


# ---------------------------------------------------------------------------
# The network in floats and in intervals
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _IntervalNet:
    """The network with identity layers multiplied into their neighbours, in interval arithmetic.

    ``layers[k] = (lo, hi)`` encloses the exact product of the layer's own
    weights and those of the identity layers before it (a point ``lo is hi``
    when there are none); ``out = (lo, hi)`` the output map, or ``None`` for
    the identity.  ``problem`` holds the midpoints, for the solver.
    """

    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    slopes: tuple[tuple[float, float], ...]
    out: tuple[np.ndarray, np.ndarray] | None
    d: int
    problem: "Problem"


def _interval_collapse(weights: Weights, activations: Sequence[str]) -> _IntervalNet:
    from .lipsdp_ipm import Problem
    from .matrix_bounds import interval_matmul

    d = np.asarray(weights[0][0]).shape[1]
    pend: tuple[np.ndarray, np.ndarray] | None = None  # None: the identity
    layers, slopes = [], []
    for (W, _), act in zip(weights, activations):
        W = np.asarray(W, dtype=float)
        cur = (W, W) if pend is None else interval_matmul(W, W, pend[0], pend[1])
        if act == "identity":
            pend = cur
            continue
        layers.append(cur)
        slopes.append(SLOPES[act])
        pend = None
    mid = lambda lh: lh[0] if lh[0] is lh[1] else 0.5 * lh[0] + 0.5 * lh[1]  # noqa: E731
    n_last = layers[-1][0].shape[0] if layers else d
    C = np.eye(n_last) if pend is None else mid(pend)
    problem = Problem(d, tuple(mid(w) for w in layers), tuple(slopes), C)
    return _IntervalNet(tuple(layers), tuple(slopes), pend, d, problem)


def _exact_interval(q: Fraction) -> tuple[float, float]:
    from .rounding import float_down, float_up

    return float_down(q), float_up(q)


def _with_rho(base: tuple[np.ndarray, np.ndarray], d: int, rho: float) -> tuple[np.ndarray, np.ndarray]:
    """``base + rho E_0``, rounded outward (``base`` encloses ``S(0, lambda)``)."""
    from .matrix_bounds import interval_add

    lo, hi = base[0].copy(), base[1].copy()
    idx = np.arange(d)
    lo[idx, idx], hi[idx, idx] = interval_add(lo[idx, idx], hi[idx, idx], rho, rho)
    return lo, hi


def _lmi_enclosure(net: _IntervalNet, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float matrices ``lo <= S(0, lambda) <= hi`` (exactly symmetric) for the exact weights, ``S = -M``.

    Every product and sum is rounded outward (:mod:`certificates.matrix_bounds`); ``lambda`` is taken at its
    exact float value.  :func:`_with_rho` adds ``rho E_0``.
    """
    from .matrix_bounds import interval_add, interval_matmul, interval_mul

    sizes = [lh[0].shape[0] for lh in net.layers]
    d = net.d
    n = d + sum(sizes)
    off = [0, d]
    for n_k in sizes:
        off.append(off[-1] + n_k)
    lo = np.zeros((n, n))
    hi = np.zeros((n, n))
    r = 0
    for k, ((Wl, Wh), (a, b)) in enumerate(zip(net.layers, net.slopes), start=1):
        lk = lam[r : r + sizes[k - 1]]
        r += sizes[k - 1]
        prev, cur = slice(off[k - 1], off[k]), slice(off[k], off[k + 1])
        # -(a + b) lambda_i W_ij on block (k, k-1) and its transpose
        c_lo, c_hi = _exact_interval(-(Fraction(a) + Fraction(b)))
        t_lo, t_hi = interval_mul(c_lo, c_hi, lk, lk)
        o_lo, o_hi = interval_mul(t_lo[:, None], t_hi[:, None], Wl, Wh)
        lo[cur, prev], hi[cur, prev] = o_lo, o_hi
        lo[prev, cur], hi[prev, cur] = o_lo.T, o_hi.T
        # 2 lambda_i on the diagonal of block k (exact)
        idx = np.arange(off[k], off[k + 1])
        bl, bh = interval_add(lo[idx, idx], hi[idx, idx], 2.0 * lk, 2.0 * lk)
        lo[idx, idx], hi[idx, idx] = bl, bh
        if a * b != 0.0:
            # 2 a b W^T diag(lambda) W on block (k-1, k-1)
            q_lo, q_hi = _exact_interval(2 * Fraction(a) * Fraction(b))
            ql, qh = interval_mul(q_lo, q_hi, lk, lk)
            D_lo, D_hi = interval_mul(ql[:, None], qh[:, None], Wl, Wh)
            P_lo, P_hi = interval_matmul(Wl.T, Wh.T, D_lo, D_hi)
            bl, bh = interval_add(lo[prev, prev], hi[prev, prev], P_lo, P_hi)
            lo[prev, prev], hi[prev, prev] = bl, bh
    last = slice(off[-2], off[-1]) if net.layers else slice(0, d)
    if net.out is None:
        idx = np.arange(last.start, last.stop)
        bl, bh = interval_add(lo[idx, idx], hi[idx, idx], -1.0, -1.0)
        lo[idx, idx], hi[idx, idx] = bl, bh
    else:
        Cl, Ch = net.out
        P_lo, P_hi = interval_matmul(Cl.T, Ch.T, Cl, Ch)
        bl, bh = interval_add(lo[last, last], hi[last, last], -P_hi, -P_lo)
        lo[last, last], hi[last, last] = bl, bh
    # The exact matrix is symmetric: each entry lies in both of its enclosures.
    return np.maximum(lo, lo.T), np.minimum(hi, hi.T)


def verify_lipsdp_certificate(
    weights: Weights, activations: Sequence[str], rho: float, multipliers: Sequence[float]
):
    """Proof that ``M(rho, lambda) < 0`` for the exact weights (:class:`certificates.float_psd.PSDProof`).

    Fast and rigorous: the interval enclosure of ``S = -M`` (every rounding
    outward) is proven positive definite by a float Cholesky factor and a
    rigorous residual bound (:func:`certificates.float_psd.prove_psd`).  The
    weights, ``rho`` and the multipliers are read at their exact float
    values; a negative or non-finite multiplier fails.  ``M < 0`` implies
    ``Lip(z_L) <= sqrt(rho)``.  It may fail to prove a true but barely
    feasible certificate (a margin of about ``10 n u`` is needed), never the
    other way round.
    """
    from .float_psd import PSDProof, prove_psd

    _check(weights, activations)
    net = _interval_collapse(weights, activations)
    lam = np.asarray(multipliers, dtype=float).ravel()
    N = net.problem.neurons
    if lam.size != N:
        raise ValueError(f"{lam.size} multipliers for {N} neurons")
    if not (np.all(np.isfinite(lam)) and np.all(lam >= 0) and math.isfinite(float(rho))):
        return PSDProof(False, math.nan, "a multiplier is negative or not finite, or rho is not finite")
    from .lipsdp_ipm import blas_single_thread

    with blas_single_thread():
        return prove_psd(*_with_rho(_lmi_enclosure(net, lam), net.d, float(rho)))


def lmi_matrix(
    weights: Weights, activations: Sequence[str], rho: float, multipliers: Sequence[float]
) -> np.ndarray:
    """The LipSDP-Neuron matrix ``M(rho, lambda)`` in floating point.

    ``multipliers`` has one entry per neuron of the non-identity layers (in
    layer order).  ``M <= 0`` certifies ``Lip(z_L) <= sqrt(rho)``.
    """
    from .lipsdp_ipm import lmi_float

    _check(weights, activations)
    net = _interval_collapse(weights, activations)
    return -lmi_float(net.problem, float(rho), np.asarray(multipliers, dtype=float))


def check_lipsdp_certificate(
    weights: Weights, activations: Sequence[str], rho: float, multipliers: Sequence[float]
) -> bool:
    """Exact check: is ``M(rho, lambda) <= 0`` in rational arithmetic?

    The weights, ``rho`` and the multipliers are read as the exact rationals
    of their float values; negative multipliers make the check fail (they
    would not give a valid quadratic constraint).  Independent of
    :func:`verify_lipsdp_certificate` (no float step at all) and slow: meant
    for small networks and for the tests.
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

    ``bound`` is sound: ``sqrt(rho)`` rounded up when the proof passed
    (``verified``), otherwise the spectral-norm product.  ``raw`` is the
    solver's ``sqrt(rho)`` before the repair (not proven); ``inflation`` the
    relative step of ``rho`` above the least ``rho`` of the multipliers and
    ``mix`` the weight of the strictly feasible start in them (the repair).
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
    mix: float | None = None

    def to_dict(self) -> dict:
        return {
            "bound": float(self.bound),
            "verified": bool(self.verified),
            "raw": None if self.raw is None else float(self.raw),
            "rho": None if self.rho is None else float(self.rho),
            "inflation": None if self.inflation is None else float(self.inflation),
            "mix": None if self.mix is None else float(self.mix),
            "multipliers": [float(v) for v in self.multipliers],
            "solve_time_s": float(self.solve_time_s),
            "verify_time_s": float(self.verify_time_s),
            "status": self.status,
            "method": self.method,
            "product": float(self.product),
        }


def _sqrt_up(rho: float) -> float:
    """A float ``L`` with ``L^2 >= rho`` exactly (``rho >= 0``)."""
    from .rounding import sqrt_up

    return sqrt_up(Fraction(max(float(rho), 0.0)))


def _cvxpy_candidate(problem, solver: str) -> tuple[float | None, np.ndarray | None, str]:
    """``(rho, lambda, status)`` of LipSDP-Neuron solved by cvxpy with the named solver (floats, unproven)."""
    import cvxpy as cp

    from controller.cvx import solve

    from .lipsdp_ipm import _Structure

    st = _Structure(problem)
    d, N, dim = st.d, st.N, st.n
    A = np.zeros((N, dim))
    for k, W in enumerate(problem.layers, start=1):
        A[st.rows(k), st.block(k - 1)] = W
    alpha = problem.per_neuron([sl[0] for sl in problem.slopes])
    beta = problem.per_neuron([sl[1] for sl in problem.slopes])
    Pout = np.zeros((dim, dim))
    Pout[dim - st.CtC.shape[0]:, dim - st.CtC.shape[0]:] = st.CtC
    rho = cp.Variable(nonneg=True)
    E0 = np.zeros((dim, dim))
    E0[:d, :d] = np.eye(d)
    if N:
        lam = cp.Variable(N, nonneg=True)
        # M = sum_i lam_i G_i + const, with vec(G_i) the columns of a sparse
        # matrix: far cheaper for cvxpy to compile than A^T diag(lam) A.
        G = _neuron_matrices(A, alpha, beta, d, dim)
        M = cp.reshape(G @ lam, (dim, dim), order="F") + Pout - rho * E0
    else:
        lam = None
        M = Pout - rho * E0
    M = 0.5 * (M + M.T)
    prob = cp.Problem(cp.Minimize(rho), [-M >> 0])
    try:
        solve(prob, getattr(cp, solver), **CVXPY_OPTIONS[solver])
        status = str(prob.status)
    except cp.error.SolverError as exc:  # pragma: no cover - solver failure
        return None, None, f"solver error: {exc}"
    if rho.value is None or (lam is not None and lam.value is None) or not np.isfinite(float(rho.value)):
        return None, None, status
    lam_val = np.zeros(0) if lam is None else np.maximum(np.asarray(lam.value, dtype=float), 0.0)
    return float(rho.value), lam_val, status


def _candidate(problem, solver: str) -> tuple[float | None, np.ndarray | None, str]:
    """``(rho, lambda, status)`` from the named solver; the interior-point method by default."""
    if solver == "IPM":
        from .lipsdp_ipm import solve

        try:
            res = solve(problem)
        except np.linalg.LinAlgError as exc:
            return None, None, f"interior point: {exc}"
        return res.rho, res.multipliers, f"interior point: {res.status} after {res.iterations} iterations"
    if solver in SOLVERS:
        return _cvxpy_candidate(problem, solver)
    raise ValueError(f"unknown solver {solver!r}; known: {', '.join(SOLVERS)}")


def lipsdp_neuron(
    weights: Weights,
    activations: Sequence[str],
    inflations: Sequence[float] = INFLATIONS,
    solver: str = "IPM",
) -> LipSDPResult:
    """LipSDP-Neuron bound of Lip(``z_L``), repaired and proven (module docstring, "The proof").

    Minimises ``rho`` over ``rho`` and ``lambda >= 0`` (one multiplier per
    neuron) subject to ``M(rho, lambda) <= 0`` with ``solver`` (``"IPM"``:
    :mod:`certificates.lipsdp_ipm`; ``"CLARABEL"`` or ``"SCS"``: cvxpy),
    then repairs the float solution (:data:`REPAIR_MIX`, ``inflations``)
    until :func:`verify_lipsdp_certificate` proves it.  If nothing is proven
    (or the solver fails) the bound falls back to
    :func:`spectral_norm_product`, and ``method`` says why.  Deterministic:
    the same network gives the same bytes (fixed solver settings, one BLAS
    thread for the interior-point method).
    """
    from .float_psd import prove_psd
    from .lipsdp_ipm import best_rho, blas_single_thread, feasible_start

    _check(weights, activations)
    product = spectral_norm_product(weights, activations)
    net = _interval_collapse(weights, activations)
    problem = net.problem

    t0 = time.perf_counter()
    finite = all(np.all(np.isfinite(np.asarray(W, dtype=float))) for W, _ in weights)
    with blas_single_thread():
        rho_c, lam_c, status = _candidate(problem, solver) if finite else (None, None, "a weight is not finite")
    solve_time = time.perf_counter() - t0
    name = "interior point" if solver == "IPM" else solver

    t1 = time.perf_counter()

    def fallback(why: str, raw=None, lam=()) -> LipSDPResult:
        return LipSDPResult(
            bound=product, verified=False, raw=raw, rho=None, inflation=None,
            multipliers=tuple(float(v) for v in lam), solve_time_s=solve_time,
            verify_time_s=time.perf_counter() - t1, status=status,
            method=f"LipSDP-Neuron ({name}) {why}; bound is the spectral-norm product", product=product,
        )

    if rho_c is None or lam_c is None:
        return fallback(f"gave no solution ({status})")
    raw = math.sqrt(max(rho_c, 0.0))
    with blas_single_thread():
        _, lam0 = feasible_start(problem)
        lam_c = np.maximum(np.asarray(lam_c, dtype=float), 0.0)
        tried = 0
        for mix in REPAIR_MIX:
            lam = lam_c if mix == 0.0 else (1.0 - mix) * lam_c + mix * lam0
            rho_min = best_rho(problem, lam)
            if rho_min is None or not math.isfinite(rho_min):
                continue
            # A scale for a zero (or negative) least rho: the network's own, so that a constant map still gets a
            # tiny proven bound.
            scale = abs(rho_min) if rho_min > 0 else 1e-300
            base = None
            for infl in inflations:
                rho_try = rho_min + infl * scale
                if not rho_try > 0:
                    continue
                tried += 1
                if base is None:
                    base = _lmi_enclosure(net, lam)  # S(0, lambda): the same for every rho
                proof = prove_psd(*_with_rho(base, net.d, rho_try))
                if proof.holds:
                    repair = "" if mix == 0.0 else f", mixed with {mix:g} of the product's multipliers"
                    return LipSDPResult(
                        bound=_sqrt_up(rho_try), verified=True, raw=raw, rho=float(rho_try), inflation=float(infl),
                        multipliers=tuple(float(v) for v in lam), solve_time_s=solve_time,
                        verify_time_s=time.perf_counter() - t1, status=status,
                        method=f"LipSDP-Neuron ({name}{repair}), rho {infl:g} relative above the least rho of its "
                        "multipliers, M < 0 proven by a float Cholesky factor with a rigorous residual bound "
                        "on an outward-rounded enclosure",
                        product=product, mix=float(mix),
                    )
    if not tried:
        return fallback("not repaired (no inflation tried)" if not inflations else
                        "not repaired (no mixture of the multipliers is positive definite in floats)",
                        raw, lam_c)
    return fallback(f"not proven up to inflation {max(inflations):g} and mix {max(REPAIR_MIX):g}", raw, lam_c)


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
        # W J for the whole stack as one matrix product (an einsum here is a slow generic loop)
        n_in = J.shape[1]
        WJ = (W @ J.transpose(1, 0, 2).reshape(n_in, -1)).reshape(W.shape[0], n, d).transpose(1, 0, 2)
        J = D[:, :, None] * WJ
        z = ACTIVATIONS[act](pre)
        if act in _KINKED:
            smooth &= np.all(pre != 0.0, axis=1)
    return J, smooth


def _jac_norms(weights, activations, x) -> np.ndarray:
    J, smooth = jacobians(weights, activations, x)
    # |J|_2 from the largest eigenvalue of the smaller Gram matrix (a batched SVD of tall J is several times slower)
    G = np.matmul(np.swapaxes(J, 1, 2), J) if J.shape[1] >= J.shape[2] else np.matmul(J, np.swapaxes(J, 1, 2))
    norms = np.sqrt(np.maximum(np.linalg.eigvalsh(G)[:, -1], 0.0)) if G.shape[1] else np.zeros(J.shape[0])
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
    (L-BFGS-B on ``-|J(x)|_2`` with the box as bounds, its gradient by
    central differences of the ``2 d`` neighbours in one batched Jacobian
    evaluation) from the ``n_ascent`` best points.  Only points inside the
    box where ``z_L`` is differentiable count, so every value is ``|J(x)|_2
    <= Lip`` on the box.
    """
    from .lipsdp_ipm import blas_single_thread

    lo = np.asarray(lo, dtype=float).ravel()
    hi = np.asarray(hi, dtype=float).ravel()
    if hi.size != lo.size or np.any(lo > hi):
        raise ValueError("need lo <= hi of the same length")
    # Thousands of small products: one BLAS thread (others' spinning threads cost more than they give).
    with blas_single_thread():
        return _empirical(weights, activations, lo, hi, n_samples, n_ascent, seed)


def _empirical(weights, activations, lo, hi, n_samples, n_ascent, seed) -> float:
    from scipy.optimize import minimize

    d = lo.size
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

    # Central differences: the step a small part of the box (or of the point's size), the 2 d neighbours and the
    # point itself in one call, so one gradient costs one batched evaluation instead of d + 1 separate ones.
    h = np.maximum(1e-7 * (hi - lo), 1e-9)
    eye_h = np.diag(h)

    def neg_and_grad(x: np.ndarray) -> tuple[float, np.ndarray]:
        x = np.clip(x, lo, hi)
        vals = _jac_norms(weights, activations, np.vstack([x[None, :], x + eye_h, x - eye_h]))
        return -float(vals[0]), -(vals[1 : d + 1] - vals[d + 1 :]) / (2.0 * h)

    for i in order:
        res = minimize(neg_and_grad, X[i], jac=True, method="L-BFGS-B", bounds=bounds,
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
