"""Quadratic forms that bound the MPC value function ``V_m`` of ``e:MPC`` (linear prior).

With zero reference (the regulation phase, where Proposition 1 and
Theorem 1 apply) and inputs ``u = (u_0, ..., u_{N-1})``::

    V(x, u) = sum_{i<N} |x_i|_Q^2 + |u_i|_R^2 + |x_N|_{Q_f}^2,
    x_i = A^i x + sum_{j<i} A^{i-1-j} B u_j.

- :func:`riccati_value`: ``P_ric``, the unconstrained optimum
  ``min_u V(x, u) = x^T P_ric x``; the constrained optimum is larger, so
  ``V_m(x) >= x^T P_ric x`` for every ``x`` and every admissible ``u^a``.
- :func:`feedback_value`: ``P_K``, the cost ``V(x, (K x_i)_i) = x^T P_K x`` of
  the terminal feedback; where that feedback is admissible,
  ``V_m(x) <= x^T P_K x``.
- :func:`reference_input_value`: ``M``, the cost of the zero input sequence
  (the governor's reference input once the reference is 0):
  ``V_m(x) <= x^T M x`` for every ``x`` (Lemma ``lem:value_mpc``, ii).
- :func:`gradient_map`: ``grad_x V(x, u) = G x + H u``.

These float functions serve plots and empirical sides.  The sound sides
rest on their proven counterparts (issue #10):

- :func:`riccati_lower_bound`: a float ``P_0`` with ``x^T P_0 x <= V(x, u)``
  for all ``x, u``, proven stage by stage in exact arithmetic;
- :func:`exact_feedback_value`, :func:`exact_reference_input_value`,
  :func:`exact_gradient_map`: the exact ``P_K``, ``M``, ``(G, H)`` as
  :class:`~certificates.verified.Dyadic` matrices (every float at its
  binary value; sums and products of floats are dyadic rationals).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.tracking_mpc import condense

from .verified import Dyadic, ProofFailed, dyadic_psd


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def riccati_value(A, B, Q, R, Q_f, N: int) -> np.ndarray:
    """``P_0`` of the backward Riccati recursion from ``P_N = Q_f`` (no constraints)."""
    P = np.asarray(Q_f, float)
    for _ in range(int(N)):
        BtP = B.T @ P
        P = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(R + BtP @ B, BtP @ A)
        P = _sym(P)
    return P


def feedback_value(A, B, Q, R, Q_f, K, N: int) -> np.ndarray:
    """``sum_{i<N} A_K^{iT} (Q + K^T R K) A_K^i + A_K^{NT} Q_f A_K^N``."""
    AK = A + B @ K
    S = Q + K.T @ R @ K
    P = np.asarray(Q_f, float)
    for _ in range(int(N)):
        P = _sym(S + AK.T @ P @ AK)
    return P


def reference_input_value(A, Q, Q_f, N: int) -> np.ndarray:
    """``sum_{i<N} A^{iT} Q A^i + A^{NT} Q_f A^N`` (cost of the zero input)."""
    P = np.asarray(Q_f, float)
    for _ in range(int(N)):
        P = _sym(Q + A.T @ P @ A)
    return P


def gradient_map(A, B, Q, Q_f, N: int) -> tuple[np.ndarray, np.ndarray]:
    """``(G, H)`` with ``grad_x V(x, u) = G x + H u`` (zero reference), ``u`` stacked ``(N m,)``."""
    d = A.shape[0]
    Phi, Gamma = condense(A, B, N)
    Qbar = np.kron(np.eye(N), Q)
    Qbar[(N - 1) * d :, (N - 1) * d :] = Q_f
    G = 2.0 * (Q + Phi.T @ Qbar @ Phi)
    H = 2.0 * Phi.T @ Qbar @ Gamma
    return _sym(G), H


def generalized_max(Pa: np.ndarray, Pb: np.ndarray) -> float:
    """``max_x (x^T Pa x) / (x^T Pb x)`` for ``Pb > 0``."""
    L = np.linalg.cholesky(Pb)
    Li = np.linalg.inv(L)
    return float(np.linalg.eigvalsh(_sym(Li @ Pa @ Li.T)).max())


# --------------------------------------------------------------------------- proven versions
#
# The float functions above are kept for plots and for the empirical sides.
# The functions below are what the sound sides rest on: exact values (every
# float matrix taken at its exact binary value; sums and products of floats
# are dyadic rationals, kept exactly by certificates.verified.Dyadic) or float
# matrices whose defining matrix inequalities are checked in exact arithmetic.


@dataclass(frozen=True)
class ProvenLowerValue:
    """A float matrix ``P`` with ``x^T P x <= V(x, u)`` for every ``x`` and every input sequence ``u``.

    P          exactly symmetric float matrix (``P_0`` of the proven recursion,
               or ``Q`` for the fallback).
    proven     always True for a returned object (failures raise ProofFailed).
    method     how it was proven.
    shifts     relative ``eps_k`` with ``P_k = Ric(P_{k+1}) - eps_k D_k`` (floats), ``k = N-1 .. 0``,
               ``D_k = diag(|Q + A^T P_{k+1} A|_ii)``.
    P_float    the plain float Riccati recursion (unproven), for comparison.
    """

    P: np.ndarray
    proven: bool
    method: str
    shifts: tuple[float, ...]
    P_float: np.ndarray

    def to_dict(self) -> dict:
        return {"proven": self.proven, "method": self.method,
                "max_shift": max(self.shifts, default=0.0), "stages": len(self.shifts)}


_SHIFTS = (1e-14, 1e-13, 1e-12, 1e-10, 1e-8, 1e-6)


def _float_sym(M: np.ndarray) -> np.ndarray:
    """An exactly symmetric float matrix (``fl(a + b) = fl(b + a)``)."""
    M = np.asarray(M, float)
    return 0.5 * (M + M.T)


def _stage_matrix(Ad: Dyadic, Bd: Dyadic, Qd: Dyadic, Rd: Dyadic, P_next: np.ndarray, P_k: np.ndarray) -> Dyadic:
    """``[[Q + A^T P' A - P_k, A^T P' B], [B^T P' A, R + B^T P' B]]``, exactly."""
    Pn = Dyadic.of(P_next)
    AtP = Ad.T @ Pn
    return Dyadic.block([[Qd + AtP @ Ad - Dyadic.of(P_k), AtP @ Bd],
                         [(AtP @ Bd).T, Rd + Bd.T @ Pn @ Bd]])


def riccati_lower_bound(A, B, Q, R, Q_f, N: int) -> ProvenLowerValue:
    """A proven ``P_0`` with ``x^T P_0 x <= V(x, u)`` for all ``x``, ``u`` (so ``<= V_m(x)``).

    Backward recursion of float matrices from ``P_N`` (``Q_f`` itself when it
    is exactly symmetric): ``P_k = Ric(P_{k+1}) - eps_k D_k`` (``D_k`` the
    diagonal of ``|Q + A^T P_{k+1} A|``, so the shift is relative per
    coordinate) with the smallest tried ``eps_k`` for which the stage inequality

        [[Q + A^T P_{k+1} A - P_k,  A^T P_{k+1} B],
         [B^T P_{k+1} A,            R + B^T P_{k+1} B]] >= 0

    holds in exact rational arithmetic on the exact ``A, B, Q, R`` (symmetric
    parts of ``Q``, ``R``), and ``Q_f - P_N >= 0`` exactly.  The stage
    inequality says ``|x|_Q^2 + |u|_R^2 + |A x + B u|_{P_{k+1}}^2 >= |x|_{P_k}^2``
    for all ``x, u``; by induction from ``|x_N|_{Q_f}^2 >= |x_N|_{P_N}^2``,
    ``V(x, u) >= x^T P_0 x``.

    If some stage cannot be proven, the fallback is ``P = Q`` (``V(x, u) >=
    x^T Q x`` when ``R, Q, Q_f >= 0``, checked exactly); if that fails too,
    :class:`ProofFailed` is raised.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    d, m = B.shape
    Ad, Bd = Dyadic.of(A), Dyadic.of(B)
    Qd, Rd, Qfd = Dyadic.of(Q).sym(), Dyadic.of(R).sym(), Dyadic.of(Q_f).sym()
    Qs, Rs = _float_sym(Q), _float_sym(R)
    P_float = riccati_value(A, B, Qs, Rs, _float_sym(Q_f), N)
    Qf = np.asarray(Q_f, float)
    shifts: list[float] = []
    P = Qf.copy() if np.array_equal(Qf, Qf.T) else _float_sym(Qf)
    ok = dyadic_psd(Qfd - Dyadic.of(P)).holds
    if not ok:
        base = P.copy()
        for rel in _SHIFTS:
            P = base - rel * max(float(np.max(np.abs(base))), 1e-300) * np.eye(d)
            if dyadic_psd(Qfd - Dyadic.of(P)).holds:
                ok = True
                break
    for _ in range(int(N)):
        if not ok:
            break
        BtP = B.T @ P
        Ric = Qs + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(Rs + BtP @ B, BtP @ A)
        Ric = _float_sym(Ric)
        # The shift is diagonal and scaled per coordinate (eps_k diag(|Qs + A^T P A|_ii)): badly scaled
        # coordinates then lose the same relative accuracy as well scaled ones.
        diag = np.abs(np.diag(Qs + A.T @ P @ A))
        diag = np.maximum(diag, 1e-300 + 1e-30 * float(np.max(diag)))
        ok = False
        for rel in _SHIFTS:
            P_k = _float_sym(Ric - np.diag(rel * diag))
            if dyadic_psd(_stage_matrix(Ad, Bd, Qd, Rd, P, P_k)).holds:
                shifts.append(float(rel))
                P, ok = P_k, True
                break
    if ok:
        return ProvenLowerValue(P=P, proven=True, shifts=tuple(shifts), P_float=P_float,
                                method="backward Riccati recursion of float matrices, each moved down by "
                                       "eps_k diag(|Q + A^T P A|_ii); stage inequalities and Q_f - P_N >= 0 checked in exact rational arithmetic")
    if (dyadic_psd(Rd).holds and dyadic_psd(Qd).holds and dyadic_psd(Qfd).holds
            and dyadic_psd(Qd - Dyadic.of(Qs)).holds):
        return ProvenLowerValue(P=Qs, proven=True, shifts=tuple(shifts), P_float=P_float,
                                method="fallback V(x, u) >= x^T Q x (R, Q, Q_f >= 0 checked exactly): "
                                       f"the Riccati stage {N - len(shifts) - 1} could not be proven")
    raise ProofFailed("no proven quadratic lower bound of V: the Riccati stages and the Q fallback failed")


def exact_feedback_value(A, B, Q, R, Q_f, K, N: int) -> Dyadic:
    """The exact ``P_K = sum_{i<N} A_K^{iT} (Q + K^T R K) A_K^i + A_K^{NT} Q_f A_K^N``, ``A_K = A + B K`` exact.

    ``V(x, (K x_i)_i) = x^T P_K x`` exactly (symmetric parts of ``Q, R, Q_f``).
    Pass ``K = None`` for the cost of the zero input (``A_K = A``).
    """
    Ad = Dyadic.of(np.asarray(A, float))
    S = Dyadic.of(Q).sym()
    if K is None:
        AK = Ad
    else:
        Bd, Kd = Dyadic.of(np.asarray(B, float)), Dyadic.of(np.atleast_2d(np.asarray(K, float)))
        AK = Ad + Bd @ Kd
        S = S + Kd.T @ Dyadic.of(R).sym() @ Kd
    P = Dyadic.of(Q_f).sym()
    for _ in range(int(N)):
        P = S + AK.T @ P @ AK
    return P


def exact_reference_input_value(A, Q, Q_f, N: int) -> Dyadic:
    """The exact ``M = sum_{i<N} A^{iT} Q A^i + A^{NT} Q_f A^N`` (cost of the zero input)."""
    return exact_feedback_value(A, None, Q, None, Q_f, None, N)


def exact_gradient_map(A, B, Q, Q_f, N: int) -> tuple[Dyadic, Dyadic]:
    """The exact ``(G, H)`` with ``grad_x V(x, u) = G x + H u`` (``u`` stacked ``(N m,)``).

    ``G = 2 M`` (:func:`exact_reference_input_value`) and ``H``'s block ``j``
    is ``2 T_{j+1} B`` with ``T_i = sum_{k=i}^{N} A^{kT} Qbar_k A^{k-i}``
    (``Qbar_k = Q`` for ``k < N``, ``Q_f`` for ``k = N``), by the exact
    recursion ``T_N = A^{NT} Q_f``, ``T_i = A^{iT} Q + T_{i+1} A``.
    """
    Ad, Bd = Dyadic.of(np.asarray(A, float)), Dyadic.of(np.asarray(B, float))
    Qd, Qfd = Dyadic.of(Q).sym(), Dyadic.of(Q_f).sym()
    N = int(N)
    powers = [Dyadic.eye(Ad.shape[0])]
    for _ in range(N):
        powers.append(powers[-1] @ Ad)
    T = powers[N].T @ Qfd
    blocks = [None] * N
    blocks[N - 1] = T @ Bd
    for i in range(N - 1, 0, -1):
        T = powers[i].T @ Qd + T @ Ad
        blocks[i - 1] = T @ Bd
    M = exact_reference_input_value(A, Q, Q_f, N)
    G = M + M
    H = Dyadic.hstack(blocks)
    return G, H + H
