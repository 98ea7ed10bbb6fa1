"""A structured interior-point solver for LipSDP-Neuron: candidates only, nothing here is trusted.

:mod:`certificates.lipschitz` proves a bound ``Lip(z_L) <= sqrt(rho)`` from
multipliers ``lambda >= 0`` with ``S(rho, lambda) >= 0`` (its module
docstring has the LMI; ``S = -M``).  This module only *finds* good
``(rho, lambda)``: every number it returns is re-proven by the caller, so a
bug or a rounding error here can make a bound loose or unproven, never
wrong.

The problem and its structure
-----------------------------
Over ``zeta = (z_0, z_1, ..., z_L)`` (``z_0 = x``, orders ``d, n_1, ...,
n_L``), with ``T_k = diag(lambda_k)`` and the slope bounds ``[a_k, b_k]`` of
layer ``k``::

    S(rho, lambda) = rho E_0 - E_L^T C^T C E_L
        + sum_k [ 2 a_k b_k W_k^T T_k W_k          on block (k-1, k-1)
                  -(a_k + b_k) T_k W_k             on block (k, k-1) and its transpose
                  2 T_k                            on block (k, k) ]

is block tridiagonal, and each multiplier enters through a matrix of rank
two, ``H_i = V_i C_i V_i^T`` with ``V_i = [a_i, e_i]`` (``a_i`` the row of
neuron ``i`` in ``W_k``, placed on ``z_{k-1}``; ``e_i`` its own coordinate)
and ``C_i = [[2ab, -(a+b)], [-(a+b), 2]]``.  The Schur complement of a
primal-dual step, ``M_ij = tr(H_i X H_j S^-1)``, is then a sum of four
Hadamard products of ``N x N`` matrices ``U X U^T`` and ``U S^-1 U^T``
(``U = [A; B]``, ``A`` the stacked rows ``a_i``, ``B`` the coordinates
``e_i``), formed from the block rows of ``A`` without ever building the
``N`` rank-two matrices: one iteration costs a few dense products of order
``d + N`` instead of the ``N (d + N)^2`` of a generic solver, which is what
lets a 256-neuron network be solved in about a second.

The method
----------
The dual form ``max -rho`` s.t. ``S(rho, lambda) >= 0``, ``lambda >= 0``
(a semidefinite block and a linear block) and its primal are solved by the
infeasible primal-dual path-following method with the HKM direction and
Mehrotra's predictor-corrector (Helmberg, Rendl, Vanderbei, Wolkowicz 1996;
Todd, Toh, Tutuncu 1998), started from a strictly feasible dual point (the
multipliers of the product of norms, :func:`feasible_start`), so every
dual iterate is strictly feasible: any iterate is a valid candidate and the
last one is only the best of them.  The steps stay a fraction ``0.9 + 0.09
min(alpha_p, alpha_d)`` inside the cone (SDPT3's rule).

Before the solve the coordinates are scaled by powers of two (exact):
block ``k`` by ``2^{e_k}`` with ``e_k - e_{k-1} ~ log2 |W_k|_2`` and the
whole matrix by ``2^{-2 f}`` with ``2^f ~ |C|_2 2^{e_L}``, so that every
scaled layer has norm about 1 and the scaled ``rho`` is about
``(LipSDP / product of norms)^2``; the result is mapped back by the same
powers of two.

Determinism: only numpy and LAPACK on fixed data with fixed settings, no
randomness and no time limits, so the same network gives the same floats on
the same machine and libraries.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
from dataclasses import dataclass
from typing import Iterator, Sequence

import numpy as np
import scipy.linalg as sla

__all__ = ["Problem", "IPMResult", "feasible_start", "lmi_float", "best_rho", "solve", "blas_single_thread"]

#: Relative duality gap and primal infeasibility at which the interior-point method stops.
TOL = 1e-7
#: Primal infeasibility accepted at the end: the dual value is then within about this much (scaled) of the optimum.
PRIMAL_TOL = 1e-7
MAX_ITER = 80


@dataclass(frozen=True)
class Problem:
    """LipSDP-Neuron data of a network whose identity layers are multiplied into their neighbours.

    d       input size
    layers  ``W_k``, shape ``(n_k, n_{k-1})`` (floats), the non-identity layers in order
    slopes  ``(a_k, b_k)``, the slope bounds of layer ``k``'s activation
    C       the output map after the last non-identity layer, shape ``(p, n_L)`` (``n_0 = d`` without layers)
    """

    d: int
    layers: tuple[np.ndarray, ...]
    slopes: tuple[tuple[float, float], ...]
    C: np.ndarray

    @property
    def sizes(self) -> tuple[int, ...]:
        return tuple(W.shape[0] for W in self.layers)

    @property
    def neurons(self) -> int:
        return int(sum(self.sizes))

    @property
    def order(self) -> int:
        return self.d + self.neurons

    def per_neuron(self, values: Sequence[float]) -> np.ndarray:
        return np.concatenate([np.full(n, v, dtype=float) for v, n in zip(values, self.sizes)]) if self.layers \
            else np.zeros(0)


@dataclass(frozen=True)
class IPMResult:
    """A strictly feasible dual point of the interior-point method (floats, unproven).

    rho, multipliers   the last iterate, mapped back to the problem's coordinates
    iterations         interior-point iterations done
    gap                relative duality gap ``(<X, S> + x^T s) / rho`` at the end (scaled problem)
    infeasibility      primal infeasibility at the end (scaled problem)
    status             ``"optimal"`` (both below ``TOL``), ``"stalled"`` or ``"iteration limit"``
    """

    rho: float
    multipliers: np.ndarray
    iterations: int
    gap: float
    infeasibility: float
    status: str


# --------------------------------------------------------------------------- BLAS threads


def _openblas_libraries() -> list[ctypes.CDLL]:
    """The OpenBLAS libraries loaded in this process (numpy's and scipy's each bundle one), Linux only."""
    try:
        with open("/proc/self/maps") as fh:
            paths = sorted({line.split()[-1] for line in fh if "openblas" in line.lower() and "/" in line})
    except OSError:
        return []
    libs = []
    for path in paths:
        try:
            libs.append(ctypes.CDLL(path))
        except OSError:
            continue
    return libs


@contextlib.contextmanager
def blas_single_thread() -> Iterator[None]:
    """OpenBLAS runs on the calling thread only inside the block (``openblas_set_num_threads_local``).

    Why: on a shared machine OpenBLAS's worker threads spin for cores that
    other processes hold (measured: a 15-order solve 20x slower at a load of
    15 on 2 cores), and one thread makes the order of every floating-point
    sum independent of the thread count.  The setting is the calling
    thread's own (OpenBLAS >= 0.3.27) and is restored on exit; with an older
    or another BLAS the block does nothing.
    """
    restore = []
    for lib in _openblas_libraries():
        fn = getattr(lib, "openblas_set_num_threads_local", None)
        if fn is None:
            continue
        fn.argtypes, fn.restype = [ctypes.c_int], ctypes.c_int
        restore.append((fn, fn(1)))
    try:
        yield
    finally:
        for fn, prev in reversed(restore):
            fn(prev)


# --------------------------------------------------------------------------- structure


class _Structure:
    """Block offsets and per-neuron coefficients of a :class:`Problem`; the products that use the blocks."""

    def __init__(self, p: Problem) -> None:
        self.p = p
        self.d = p.d
        self.N = p.neurons
        self.n = p.order
        # z_0 at [0, d); z_k at [off[k], off[k] + n_k)
        off = [0, p.d]
        for n_k in p.sizes:
            off.append(off[-1] + n_k)
        self.off = off
        a = p.per_neuron([s[0] for s in p.slopes])
        b = p.per_neuron([s[1] for s in p.slopes])
        self.caa = 2.0 * a * b
        self.cae = -(a + b)
        self.cee = np.full(self.N, 2.0)
        self.quadratic = [2.0 * s[0] * s[1] != 0.0 for s in p.slopes]
        C = np.asarray(p.C, dtype=float)
        self.CtC = C.T @ C

    def rows(self, k: int) -> slice:
        """Rows of layer ``k`` (1-based) among the ``N`` neurons."""
        return slice(self.off[k] - self.d, self.off[k + 1] - self.d)

    def block(self, k: int) -> slice:
        """Coordinates of ``z_k`` (``k = 0``: the input)."""
        return slice(self.off[k], self.off[k + 1])

    def lin(self, rho: float, lam: np.ndarray) -> np.ndarray:
        """The part of ``S`` linear in ``(rho, lambda)`` (dense, symmetric)."""
        n, d = self.n, self.d
        S = np.zeros((n, n))
        S[np.arange(d), np.arange(d)] += rho
        for k, (W, (a, b)) in enumerate(zip(self.p.layers, self.p.slopes), start=1):
            lk = lam[self.rows(k)]
            prev, cur = self.block(k - 1), self.block(k)
            if self.quadratic[k - 1]:
                S[prev, prev] += (2.0 * a * b) * (W.T @ (lk[:, None] * W))
            off = (-(a + b) * lk)[:, None] * W
            S[cur, prev] += off
            S[prev, cur] += off.T
            idx = np.arange(cur.start, cur.stop)
            S[idx, idx] += 2.0 * lk
        return S

    def lin_times(self, rho: float, lam: np.ndarray, Z: np.ndarray) -> np.ndarray:
        """``lin(rho, lambda) @ Z`` from the blocks (``Z`` of ``n`` rows)."""
        d = self.d
        out = np.zeros((self.n, Z.shape[1]))
        out[:d] = rho * Z[:d]
        for k, (W, (a, b)) in enumerate(zip(self.p.layers, self.p.slopes), start=1):
            lk = lam[self.rows(k)]
            prev, cur = self.block(k - 1), self.block(k)
            WZ = W @ Z[prev]
            c = -(a + b) * lk
            out[cur] += c[:, None] * WZ + (2.0 * lk)[:, None] * Z[cur]
            out[prev] += W.T @ (c[:, None] * Z[cur])
            if self.quadratic[k - 1]:
                out[prev] += (2.0 * a * b) * (W.T @ (lk[:, None] * WZ))
        return out

    def S(self, rho: float, lam: np.ndarray) -> np.ndarray:
        S = self.lin(rho, lam)
        nl = self.CtC.shape[0]
        S[self.n - nl:, self.n - nl:] -= self.CtC
        return S

    def A_times(self, Z: np.ndarray) -> np.ndarray:
        """``A Z`` (``N x n``) from the block rows of ``A``."""
        out = np.empty((self.N, Z.shape[1]))
        for k, W in enumerate(self.p.layers, start=1):
            out[self.rows(k)] = W @ Z[self.block(k - 1)]
        return out

    def times_At(self, Y: np.ndarray) -> np.ndarray:
        """``Y A^T`` for ``Y`` of ``n`` columns (``rows x N``)."""
        out = np.empty((Y.shape[0], self.N))
        for k, W in enumerate(self.p.layers, start=1):
            out[:, self.rows(k)] = Y[:, self.block(k - 1)] @ W.T
        return out

    def products(self, Z: np.ndarray):
        """``(K_aa, K_ae, K_ee, G_a, G_e, AZ)``: the blocks of ``U Z U^T`` and of ``U Z E_0``."""
        d = self.d
        AZ = self.A_times(Z)
        Kaa = self.times_At(AZ)
        return Kaa, AZ[:, d:], Z[d:, d:], AZ[:, :d], Z[d:, :d], AZ

    def h_inner(self, G: np.ndarray, AG: np.ndarray | None = None) -> np.ndarray:
        """``<H_i, G>`` for every neuron ``i`` (``G`` symmetric)."""
        d = self.d
        if AG is None:
            AG = self.A_times(G)
        idx = np.arange(self.N)
        v = self.cee * np.diag(G)[d:] + 2.0 * self.cae * AG[idx, d + idx]
        if any(self.quadratic):
            quad = np.zeros(self.N)
            for k, W in enumerate(self.p.layers, start=1):
                if self.quadratic[k - 1]:
                    r = self.rows(k)
                    quad[r] = np.einsum("ij,ij->i", AG[r][:, self.block(k - 1)], W)
            v = v + self.caa * quad
        return v

    def constraint_values(self, X: np.ndarray, AX: np.ndarray | None = None) -> np.ndarray:
        """``<A_j, X>`` of the dual form: ``-tr X_00`` and ``-<H_i, X>``."""
        return np.concatenate([[-np.trace(X[: self.d, : self.d])], -self.h_inner(X, AX)])

    def schur(self, X: np.ndarray, Si: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``M_jk = tr(A_j X A_k S^-1)`` (order ``N + 1``), and ``A X``, ``A S^-1``."""
        d, N = self.d, self.N
        Xaa, Xae, Xee, Xga, Xge, AX = self.products(X)
        Saa, Sae, See, Sga, Sge, ASi = self.products(Si)
        caa, cae, cee = self.caa, self.cae, self.cee
        # Y = Cb KS Cb with Cb = [[diag(caa), diag(cae)], [diag(cae), diag(cee)]]
        Sea = Sae.T
        Ta_a = caa[:, None] * Saa + cae[:, None] * Sea
        Ta_e = caa[:, None] * Sae + cae[:, None] * See
        Te_a = cae[:, None] * Saa + cee[:, None] * Sea
        Te_e = cae[:, None] * Sae + cee[:, None] * See
        Yaa = Ta_a * caa[None, :] + Ta_e * cae[None, :]
        Yae = Ta_a * cae[None, :] + Ta_e * cee[None, :]
        Yea = Te_a * caa[None, :] + Te_e * cae[None, :]
        Yee = Te_a * cae[None, :] + Te_e * cee[None, :]
        H = Xaa * Yaa + Xae * Yae + Xae.T * Yea + Xee * Yee
        M = np.empty((N + 1, N + 1))
        M[0, 0] = np.sum(X[:d, :d] * Si[:d, :d])
        Gt_a = caa[:, None] * Sga + cae[:, None] * Sge
        Gt_e = cae[:, None] * Sga + cee[:, None] * Sge
        h0 = np.einsum("ij,ij->i", Xga, Gt_a) + np.einsum("ij,ij->i", Xge, Gt_e)
        M[0, 1:] = h0
        M[1:, 0] = h0
        M[1:, 1:] = 0.5 * (H + H.T)
        return M, AX, ASi


# --------------------------------------------------------------------------- scaling


def _norm_estimate(W: np.ndarray, steps: int = 30) -> float:
    """An estimate of ``|W|_2`` by power iteration on ``W^T W`` from a fixed start (not a bound; scaling only)."""
    W = np.asarray(W, dtype=float)
    if W.size == 0 or not np.any(W):
        return 0.0
    v = _start_vector(W.shape[1]).copy()
    est = 0.0
    for _ in range(steps):
        u = W @ v
        v = W.T @ u
        nv = float(np.linalg.norm(v))
        if nv == 0.0 or not math.isfinite(nv):
            break
        est = math.sqrt(nv)
        v /= nv
    return est


def _pow2_exponent(x: float) -> int:
    """``e`` with ``2^e`` within a factor ``sqrt 2`` of ``x > 0`` (0 for ``x <= 0`` or not finite)."""
    if not (x > 0.0 and math.isfinite(x)):
        return 0
    return int(round(math.log2(x)))


def _scaling(p: Problem) -> tuple[Problem, list[int], int]:
    """The problem in coordinates scaled by powers of two, the block exponents ``e_k`` and ``f`` (module docstring)."""
    e = [0]
    layers = []
    for W in p.layers:
        e.append(e[-1] + _pow2_exponent(_norm_estimate(W)))
        layers.append(np.ldexp(W, e[-2] - e[-1]))
    cnorm = _norm_estimate(p.C)
    f = e[-1] + _pow2_exponent(cnorm)
    C = np.ldexp(np.asarray(p.C, dtype=float), e[-1] - f)
    scaled = Problem(p.d, tuple(layers), p.slopes, C)
    exact = all(np.array_equal(np.ldexp(Ws, e[k] - e[k + 1]), W) for k, (Ws, W) in enumerate(zip(layers, p.layers))) \
        and np.array_equal(np.ldexp(C, f - e[-1]), np.asarray(p.C, dtype=float))
    if not exact or not all(np.all(np.isfinite(W)) for W in layers) or not np.all(np.isfinite(C)):
        return p, [0] * (len(p.layers) + 1), 0
    return scaled, e, f


def _unscale(p: Problem, e: list[int], f: int, rho: float, lam: np.ndarray) -> tuple[float, np.ndarray]:
    """``rho = rho^ 2^{2f}``, ``lambda_k = lambda^_k 2^{2f - 2 e_k}`` (exact unless they leave the float range)."""
    lam_out = lam.copy()
    st = _Structure(p)
    for k in range(1, len(p.layers) + 1):
        lam_out[st.rows(k)] = np.ldexp(lam[st.rows(k)], 2 * f - 2 * e[k])
    return float(math.ldexp(rho, 2 * f)), lam_out


# --------------------------------------------------------------------------- public helpers


def lmi_float(p: Problem, rho: float, lam: Sequence[float]) -> np.ndarray:
    """``S(rho, lambda)`` in floating point (``S >= 0`` certifies ``Lip <= sqrt(rho)``; not a proof)."""
    return _Structure(p).S(float(rho), np.asarray(lam, dtype=float))


#: Safety factor on the power-iteration norm estimates of :func:`feasible_start` (they approach the norm from below).
_START_SAFETY = 1.25


def feasible_start(p: Problem) -> tuple[float, np.ndarray]:
    """A strictly feasible point: ``T_k = c_k I``, ``rho`` about ``2^{L+1} |C|^2 prod_k b_k^2 |W_k|^2``.

    With ``2 |z_k^T W z_{k-1}| <= |z_k|^2 + |W|^2 |z_{k-1}|^2`` the quadratic
    form of ``S`` is at least ``(rho - c_1 s_1^2) |z_0|^2 + sum_k (c_k -
    c_{k+1} s_{k+1}^2) |z_k|^2 + (c_L - |C|^2) |z_L|^2`` (``s_k = b_k |W_k|``,
    the terms with ``a_k b_k >= 0`` dropped), so ``c_L = 2 |C|^2``, ``c_k = 2
    c_{k+1} s_{k+1}^2`` and ``rho = 2 c_1 s_1^2`` (each floored at a tiny
    positive number) leave a margin of half of every diagonal block.  The
    norms are power-iteration estimates times ``_START_SAFETY`` (the start
    needs no proof: the solver checks it by a Cholesky factorisation).
    """
    L = len(p.layers)
    tiny = 1e-150
    cn = (_START_SAFETY * _norm_estimate(p.C)) ** 2
    if L == 0:
        return 2.0 * max(cn, tiny), np.zeros(0)
    s2 = [(_START_SAFETY * _norm_estimate(W) * b) ** 2 for W, (_, b) in zip(p.layers, p.slopes)]
    c = [0.0] * L
    c[L - 1] = 2.0 * max(cn, tiny)
    for k in range(L - 2, -1, -1):
        c[k] = 2.0 * c[k + 1] * max(s2[k + 1], tiny)
    rho = 2.0 * c[0] * max(s2[0], tiny)
    return rho, p.per_neuron(c)


def _best_rho_scaled(st: _Structure, lam: np.ndarray) -> float | None:
    """The least ``rho`` with ``S(rho, lambda) >= 0`` in floats (Schur complement), None if ``Y(lambda)`` is not PD."""
    d = st.d
    S = st.S(0.0, lam)
    Y = S[d:, d:]
    S01 = S[:d, d:]
    if Y.shape[0]:
        try:
            LY = np.linalg.cholesky(Y)
        except np.linalg.LinAlgError:
            return None
        G = sla.solve_triangular(LY, S01.T, lower=True)
        F = G.T @ G - S[:d, :d]
    else:
        F = -S[:d, :d]
    return float(np.linalg.eigvalsh(0.5 * (F + F.T)).max())


def best_rho(p: Problem, lam: Sequence[float]) -> float | None:
    """``lambda_max(S_01 Y^-1 S_10 - S_00)``: the least ``rho`` for these multipliers (floats, not a proof).

    ``None`` when ``Y(lambda)`` (the block of ``S`` without ``z_0``) is not
    positive definite in floats, for then no ``rho`` makes ``S >= 0``.
    Computed in the scaled coordinates of the module docstring.
    """
    lam = np.asarray(lam, dtype=float)
    ps, e, f = _scaling(p)
    st = _Structure(ps)
    lam_s = lam.copy()
    for k in range(1, len(p.layers) + 1):
        lam_s[st.rows(k)] = np.ldexp(lam[st.rows(k)], 2 * e[k] - 2 * f)
    r = _best_rho_scaled(st, lam_s)
    return None if r is None else float(math.ldexp(r, 2 * f))


# --------------------------------------------------------------------------- the solver


#: Lanczos steps of a step-length estimate (at most; fewer once the smallest Ritz value is within
#: ``LANCZOS_TOL`` of converged), for the corrector and for the predictor (which only sets the centring).
LANCZOS_STEPS = 24
LANCZOS_STEPS_PREDICTOR = 12
LANCZOS_TOL = 1e-2


def _max_step(Li: np.ndarray, D: np.ndarray, steps: int = LANCZOS_STEPS) -> float:
    """An estimate of the largest ``alpha`` with ``P + alpha D >= 0``, ``Li = L^-1`` for ``P = L L^T``.

    ``-1 / lambda_min(L^-1 D L^-T)`` (``inf`` if that is ``>= 0``) with
    ``lambda_min`` from Lanczos (full reorthogonalisation, a fixed start
    vector) on ``v -> Li D Li^T v``: three matrix-vector products a step
    instead of a dense eigenvalue decomposition.  The smallest Ritz value
    minus its residual bound is taken; an estimate that still overshoots is
    caught by the caller's Cholesky test of the new iterate.
    """
    n = Li.shape[0]
    if n == 0:
        return math.inf
    k_max = min(n, steps)
    Q = np.zeros((k_max + 1, n))
    alpha = np.zeros(k_max)
    beta = np.zeros(k_max)
    Q[0] = _start_vector(n)
    theta, bound = 0.0, 0.0
    LiT = Li.T
    for j in range(k_max):
        w = Li @ (D @ (LiT @ Q[j]))
        alpha[j] = Q[j] @ w
        Qj = Q[: j + 1]
        w -= (Qj @ w) @ Qj
        w -= (Qj @ w) @ Qj
        beta[j] = np.linalg.norm(w)
        last = j == k_max - 1 or beta[j] <= 1e-14 * max(float(np.abs(alpha[: j + 1]).max()), 1e-300)
        if last or (j >= 5 and j % 2 == 1):
            T = np.diag(alpha[: j + 1]) + np.diag(beta[:j], 1) + np.diag(beta[:j], -1)
            vals, vecs = np.linalg.eigh(T)
            theta = float(vals[0])
            bound = float(abs(beta[j] * vecs[-1, 0]))
            if last or bound <= LANCZOS_TOL * max(abs(theta), 1e-300):
                break
        Q[j + 1] = w / beta[j]
    low = theta - bound
    return math.inf if low >= 0 else -1.0 / low


_START: dict[int, np.ndarray] = {}


def _start_vector(n: int) -> np.ndarray:
    """A fixed unit vector of length ``n`` (the same every run: the estimates are deterministic)."""
    if n not in _START:
        q = np.random.default_rng(0).standard_normal(n)
        _START[n] = q / np.linalg.norm(q)
    return _START[n]


def _lp_step(v: np.ndarray, dv: np.ndarray) -> float:
    neg = dv < 0
    return float(np.min(-v[neg] / dv[neg])) if np.any(neg) else math.inf


def _chol(S: np.ndarray) -> np.ndarray | None:
    try:
        return np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return None


def solve(p: Problem, tol: float = TOL, max_iter: int = MAX_ITER) -> IPMResult:
    """``min rho`` s.t. ``S(rho, lambda) >= 0``, ``lambda >= 0`` by the method of the module docstring.

    Returns the last (strictly feasible) dual iterate mapped back to the
    coordinates of ``p``; raises ``np.linalg.LinAlgError`` only if the start
    is not positive definite in floats (a network whose norms under- or
    overflow).  Runs with one BLAS thread (:func:`blas_single_thread`).
    """
    # Overflow or 0/0 in an iterate only makes it a poor candidate (the caller proves whatever comes back).
    with blas_single_thread(), np.errstate(all="ignore"):
        return _solve(p, tol, max_iter)


def _solve(p: Problem, tol: float, max_iter: int) -> IPMResult:
    ps, e, f = _scaling(p)
    st = _Structure(ps)
    n, N, d = st.n, st.N, st.d
    rho, lam = feasible_start(ps)
    b = np.zeros(N + 1)
    b[0] = -1.0
    S = st.S(rho, lam)
    LS = _chol(S)
    if LS is None:
        raise np.linalg.LinAlgError("the start of the interior-point method is not positive definite")
    # Primal start: xi diag(S)^-1, x = xi / lambda, with xi = rho / d, so that tr X_00 = 1 and each block is
    # scaled like the inverse of S's diagonal (invariant under the diagonal scalings that do not change the problem).
    xi = rho / d
    X = np.diag(xi / np.diag(S))
    x = xi / lam
    LX = np.diag(np.sqrt(np.diag(X)))
    eye = np.eye(n)
    status, it, gap, pinf = "iteration limit", 0, math.inf, math.inf
    stalls = 0
    history: list[float] = []
    for it in range(max_iter + 1):
        s = lam
        LSi = sla.solve_triangular(LS, eye, lower=True, check_finite=False)
        Si = LSi.T @ LSi
        M, AX, ASi = st.schur(X, Si)
        Rp = b - (st.constraint_values(X, AX) - np.concatenate([[0.0], x]))
        XS = float(np.sum(X * S))
        comp = XS + float(x @ s)
        mu = comp / (n + N)
        gap = comp / max(rho, 1e-300)
        pinf = float(np.linalg.norm(Rp)) / (1.0 + float(np.linalg.norm(b)))
        if gap <= tol and pinf <= PRIMAL_TOL:
            status = "optimal"
            break
        history.append(rho)
        if gap <= 100 * tol and len(history) > 3 and history[-4] - rho <= 1e-12 * rho:
            status = "optimal"  # rho no longer moves: the primal side cannot become more feasible in floats
            break
        if it == max_iter or stalls >= 3:
            status = "stalled" if stalls >= 3 else "iteration limit"
            break
        M[np.arange(1, N + 1), np.arange(1, N + 1)] += x / s
        dg = np.sqrt(np.diag(M))
        if not np.all(np.isfinite(dg)) or np.any(dg <= 0):
            status = "stalled"
            break
        try:
            Mf = sla.cho_factor(M / dg[:, None] / dg[None, :], lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            status = "stalled"
            break
        LXi = sla.solve_triangular(LX, eye, lower=True, check_finite=False)
        ASinv = np.concatenate([[-np.trace(Si[:d, :d])], -st.h_inner(Si, ASi) - 1.0 / s])

        def direction(sig: float, G: np.ndarray | None, gx: np.ndarray | None):
            h = b - sig * mu * ASinv
            if G is not None:
                Gs = 0.5 * (G + G.T)
                h = h + np.concatenate([[-np.trace(Gs[:d, :d])], -st.h_inner(Gs) - gx])
            dy = sla.cho_solve(Mf, h / dg, check_finite=False) / dg
            dS = st.lin(dy[0], dy[1:])
            ds = dy[1:]
            dSSi = st.lin_times(dy[0], dy[1:], Si)
            dX = sig * mu * Si - X - X @ dSSi
            dx = sig * mu / s - x - x * ds / s
            if G is not None:
                dX -= G
                dx -= gx
            dX = 0.5 * (dX + dX.T)
            return dy, dS, ds, dX, dx, dSSi

        def steps(dX, dx, dS, ds, k):
            ap = min(1.0, _max_step(LXi, dX, k), _lp_step(x, dx))
            ad = min(1.0, _max_step(LSi, dS, k), _lp_step(s, ds))
            return ap, ad

        dy, dS, ds, dX, dx, dSSi = direction(0.0, None, None)
        ap, ad = steps(dX, dx, dS, ds, LANCZOS_STEPS_PREDICTOR)
        mu_aff = (XS + ap * float(np.sum(dX * S)) + ad * float(np.sum(X * dS)) + ap * ad * float(np.sum(dX * dS))
                  + float((x + ap * dx) @ (s + ad * ds))) / (n + N)
        sig = min(1.0, max(0.0, mu_aff / mu)) ** 3
        G = dX @ dSSi
        dy, dS, ds, dX, dx, _ = direction(sig, G, dx * ds / s)
        ap, ad = steps(dX, dx, dS, ds, LANCZOS_STEPS)
        gamma = 0.9 + 0.09 * min(ap, ad)
        ap, ad = min(1.0, gamma * ap), min(1.0, gamma * ad)
        # Both steps must keep their matrices positive definite in floats: back off until the Cholesky factors exist.
        for _ in range(30):
            lam_n = lam + ad * dy[1:]
            rho_n = rho + ad * dy[0]
            S_n = st.S(rho_n, lam_n)
            LS_n = _chol(S_n) if np.all(lam_n > 0) else None
            if LS_n is not None:
                break
            ad *= 0.8
        else:
            status = "stalled"
            break
        for _ in range(30):
            X_n = X + ap * dX
            x_n = x + ap * dx
            LX_n = _chol(X_n) if np.all(x_n > 0) else None
            if LX_n is not None:
                break
            ap *= 0.8
        else:
            status = "stalled"
            break
        stalls = stalls + 1 if max(ap, ad) < 1e-8 else 0
        X, x, LX = X_n, x_n, LX_n
        rho, lam, S, LS = rho_n, lam_n, S_n, LS_n
    rho_u, lam_u = _unscale(p, e, f, rho, lam)
    return IPMResult(rho=rho_u, multipliers=lam_u, iterations=it, gap=float(gap), infeasibility=float(pinf),
                     status=status)
