"""The transient: a proof that the state stays in ``X`` from ``t = 0`` until it is proven inside ``S``.

The direct invariance route (:mod:`certificates.direct`) speaks from an entry
into its robust invariant set ``S`` at some ``t >= N_g``.  This module proves
the steps before it, for one start ``x_0`` and the governor's plan from it
(linear priors; ``docs/DIRECT_ROUTE.md``, "The transient").

At time ``t`` the tracking MPC ``e:MPC`` is a box QP whose data depend on
``t`` only through the reference preview; its unconstrained minimiser is
affine in the state, ``z(x, t) = L x + l_t`` (``l_t = -H^{-1} fref_t``, zero
once the reference has reached 0).  Wherever that minimiser lies in the box
for every admissible ``u^a`` it *is* the MPC's solution, and the closed loop
is

    x_{t+1} = A_0 x_t + B k_t + B (u^a_t + h(x_t) + Delta_t),   A_0 = A + B K_0,  k_t = l_t[:m],

with ``|Delta_t| <= eps_t``: the distance of the float law to the exact-data
law (``eps_L`` for ``L``, ``eps_l,t`` for ``l_t``) plus that of the
controller's float-data minimiser to the exact-data one (``delta_t``,
:func:`certificates.condensed.data_error`).  Let ``xbar`` be the
disturbance-free loop from ``x_0`` (``xbar_{t+1} = A_0 xbar_t + B k_t``); the
error ``e_t = x_t - xbar_t`` then lies in ``F_t = sum_{j<t} A_0^j W``,
``W = {B v : |v_i| <= ua_max_i + h_sup_i + eps}``, as long as the two
premises of each step hold: ``x_t`` in ``X`` (so that ``|h| <= h_sup``) and
the minimiser inside the box.  Both are checked on the whole set
``xbar_t (+) F_t`` with support functions (``F_t`` is a zonotope: its
support in a direction ``c`` is ``sum_{j<t} sum_i r_i |(c A_0^j B)_i|``, a
sum the recursion extends by one term per step):

- ``xbar_t (+) F_t ⊂ X``: every face of the box ``X``;
- no constraint of the QP active: ``|L_j xbar_t + l_{t,j}| + h_{F_t}(L_j) + eps_t <= b_j``
  for every row ``j`` of ``L`` (``b = u_max - ua_max`` for the first input,
  ``u'`` for the later ones);
- ``xbar_T (+) F_T ⊂ S`` at the first ``T >= N_g`` where it holds: the entry
  into ``S`` is proven, and the direct route takes over.

By induction ``x_t`` lies in ``xbar_t (+) F_t`` for every ``t <= T`` and
every disturbance sequence the premises allow.  Support functions rather
than zonotopes: the sets only ever need their supports on a fixed list of
directions (X's faces, the rows of ``L``, the rows of ``S``), and those
grow by one term per step, independent of the start, so one table serves
every run.  Every value is a float enclosure with outward rounding (rows
``c A_0^j`` as intervals about the exact ``A_0``, the nominal ``xbar`` as an
interval vector, each sum and product moved one float outward).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from .condensed import CondensedQP, data_error, gamma, nonneg_matvec_up, norm2_up, reference_error, U_ROUND
from .conditions import CERTIFIED, INCONCLUSIVE
from .rounding import float_down
from .tightening import _rows_times, exact_closed_loop
from .verified import Dyadic

__all__ = ["PREMISES", "TransientLaw", "TransientProof", "transient_law", "prove_transient"]

METHOD = ("support functions of the reachable error sets F_t (zonotopes sum_{j<t} A_0^j W) on X's faces, the rows "
          "of the MPC's law and the rows of S, in outward-rounded interval arithmetic about the exact A_0 = A + B K_0")

PREMISES = [
    "linear prior x+ = A x + B u with the true plant x+ = A x + B (u + h(x)) (constant g = B)",
    "|u^a_i| <= ua_max_i = W_bar_i sigma at every step (the projection e:projection of the adaptive law)",
    "|h_i(x)| <= h_sup_i for x in X (the bound used: proven, or stated as an assumption)",
    ("the QP solver returns the exact minimiser of the QP for the controller's float data "
     "(the law claims along the simulated runs check it)"),
    "the simulated run tracks the reference the proof was made for (checked exactly)",
]


def _up(x):
    return np.nextafter(x, np.inf)


def _down(x):
    return np.nextafter(x, -np.inf)


# --------------------------------------------------------------------------- the law, once per design


@dataclass
class TransientLaw:
    """What the transient proofs of one controller share: the law, its errors and the support table.

    Attributes
    ----------
    cqp : the condensed QP (the controller's float data and their errors).
    L : (N m, d) the float unconstrained law (rows ``u_j`` per input); ``K_0 = L[:m]``.
    eps_L : ``|(L* - L) x|_2 <= eps_L`` on X (:func:`certificates.direct.law_error_bound`).
    lam_H : proven lower bound of ``lambda_min(H)``.
    A0_lo, A0_hi : float bounds of the exact ``A_0 = A + B K_0``.
    b : (N m,) bounds the rows of ``L`` must keep (``u_max - ua_max`` rounded down, then ``u'``).
    box : (N m,) the controller's QP box (``u_max``, then ``u'``).
    rows : (k, d) directions of the support table: X's axes, the rows of L, the rows of S.
    S_F, S_g : the direct route's proven ``S = {S_F x <= S_g}``.
    delta_reg : ``delta`` once the reference has reached 0.
    """

    A: np.ndarray
    B: np.ndarray
    cqp: CondensedQP
    L: np.ndarray
    eps_L: float
    lam_H: float
    A0_lo: np.ndarray
    A0_hi: np.ndarray
    u_max: np.ndarray
    ua_max: np.ndarray
    h_sup: np.ndarray
    b: np.ndarray
    box: np.ndarray
    x_min: np.ndarray
    x_max: np.ndarray
    x_abs: np.ndarray
    S_F: np.ndarray
    S_g: np.ndarray
    delta_reg: float
    state_names: list[str]
    input_names: list[str]
    _table: list = field(default_factory=list, repr=False)
    _rows_state: tuple | None = field(default=None, repr=False)

    @property
    def d(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def N(self) -> int:
        return self.cqp.N

    @property
    def rows(self) -> np.ndarray:
        return np.vstack([np.eye(self.d), self.L, self.S_F])

    def supports(self, t: int) -> np.ndarray:
        """``(k, m)`` upper bounds of ``sum_{j<t} |(c A_0^j B)_i|`` for every row ``c`` of :attr:`rows`."""
        if not self._table:
            rows = self.rows
            self._table.append(np.zeros((len(rows), self.m)))
            self._rows_state = (rows.copy(), rows.copy())
        while len(self._table) <= t:
            rl, rh = self._rows_state
            yl, yh = _rows_times(rl, rh, self.B, self.B)
            mag = np.maximum(np.abs(yl), np.abs(yh))
            self._table.append(_up(self._table[-1] + mag))
            self._rows_state = _rows_times(rl, rh, self.A0_lo, self.A0_hi)
        return self._table[t]


def transient_law(A, B, Q, R, Q_f, N: int, u_max, u_prime, ua_max, h_sup, x_min, x_max, S_F, S_g,
                  state_names=None, input_names=None) -> TransientLaw | str:
    """The shared part of the transient proofs of one controller, or the reason it cannot be built.

    Parameters
    ----------
    A, B, Q, R, Q_f, N : the linear prior and the tracking MPC's weights and horizon.
    u_max, u_prime : (m,) half-widths of ``U`` and ``U'``.
    ua_max, h_sup : (m,) bounds of ``|u^a_i|`` and ``|h_i|`` on X.
    x_min, x_max : (d,) the box X.
    S_F, S_g : the direct route's proven robust invariant set ``S``.
    """
    from .condensed import condensed_qp
    from .direct import law_error_bound, unconstrained_law

    A, B = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(B, float))
    d, m = B.shape
    N = int(N)
    vec = lambda v: np.broadcast_to(np.asarray(v, float).reshape(-1), (m,)).copy()  # noqa: E731
    u_max, u_prime, ua_max, h_sup = vec(u_max), vec(u_prime), vec(ua_max), vec(h_sup)
    x_min, x_max = np.asarray(x_min, float), np.asarray(x_max, float)
    cqp = condensed_qp(A, B, Q, R, Q_f, N)
    try:
        L = unconstrained_law(A, B, Q, R, Q_f, N)
    except np.linalg.LinAlgError as exc:
        return f"the condensed Hessian H is not numerically positive definite ({exc})"
    bound = law_error_bound(A, B, Q, R, Q_f, L, x_min, x_max)
    if bound.eps_L is None or bound.lambda_min_H_lower is None:
        return f"the error of the float law is not proven: {bound.reason}"
    A0 = Dyadic.of(exact_closed_loop(A, B, L[:m]))
    A0_lo, A0_hi = A0.float_bounds()
    first = np.array([float_down(Fraction(float(u)) - Fraction(float(a))) for u, a in zip(u_max, ua_max)])
    b = np.concatenate([first, np.tile(u_prime, N - 1)])
    box = np.concatenate([u_max, np.tile(u_prime, N - 1)])
    x_abs = np.maximum(np.abs(x_min), np.abs(x_max))
    delta_reg = data_error(cqp, x_abs, ua_max, box, bound.lambda_min_H_lower)
    if not math.isfinite(delta_reg):
        return "the controller's float data are too far from the exact QP: |H_f - H| >= lambda_min(H)"
    return TransientLaw(A=A, B=B, cqp=cqp, L=L, eps_L=bound.eps_L, lam_H=bound.lambda_min_H_lower, A0_lo=A0_lo,
                        A0_hi=A0_hi, u_max=u_max, ua_max=ua_max, h_sup=h_sup, b=b, box=box, x_min=x_min,
                        x_max=x_max, x_abs=x_abs, S_F=np.asarray(S_F, float), S_g=np.asarray(S_g, float),
                        delta_reg=delta_reg, state_names=list(state_names or [f"x[{i}]" for i in range(d)]),
                        input_names=list(input_names or [f"u[{i}]" for i in range(m)]))


# --------------------------------------------------------------------------- one start


@dataclass
class TransientProof:
    """The transient of one start and its reference.

    Attributes
    ----------
    verdict : ``certified`` (entry into S proven at ``entry_step``) or ``inconclusive``.
    entry_step : ``T``, the first ``t >= N_g`` with ``xbar_t (+) F_t`` proven inside ``S`` (None if not proven).
    failure : where the proof fails: ``{"step", "kind" (state | input | entry), "row", "lhs", "bound",
        "excess"}``, or None.
    radius : (m,) the disturbance box ``ua_max + h_sup + eps`` of ``F_t``.
    eps : the law's error parts (``eps_L``, the largest ``eps_l`` and ``delta``).
    min_slack : the smallest slack of each kind of check over the proven steps.
    nominal : (T + 1, d) the centre of the enclosure of ``xbar`` (floats; for figures and the claims).
    eps_steps : (T,) ``eps_t`` per step.
    supports_X : (T + 1, d) upper bounds of ``h_{F_t}(e_i)`` (``F_t`` is symmetric).
    offsets : (T, m) ``k_t``, the affine part of the first input.
    """

    verdict: str
    entry_step: int | None
    failure: dict | None
    N_g: int
    radius: np.ndarray
    eps: dict
    min_slack: dict
    nominal: np.ndarray
    eps_steps: np.ndarray
    supports_X: np.ndarray
    offsets: np.ndarray
    reason: str | None = None

    @property
    def proven(self) -> bool:
        return self.verdict == CERTIFIED

    def to_dict(self) -> dict:
        return {
            "verdict": self.verdict, "entry_step": self.entry_step, "failure": self.failure, "N_g": self.N_g,
            "reason": self.reason, "radius": [float(v) for v in self.radius],
            "eps": {k: float(v) for k, v in self.eps.items()},
            "min_slack": {k: (None if v is None else float(v)) for k, v in self.min_slack.items()},
            "steps_proven": int(len(self.eps_steps)),
        }


def _previews(ref, N: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The reference preview of the tracking MPC at ``t = 0 .. steps-1``: ``Xr`` (N d, steps), ``Ur`` (N m, steps)."""
    Xr = np.stack([ref.states(t + 1, N).reshape(-1) for t in range(steps)], axis=1)
    Ur = np.stack([ref.inputs(t, N).reshape(-1) for t in range(steps)], axis=1)
    return Xr, Ur


def _offsets(law: TransientLaw, ref) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``l_t`` (floats, N m per column), ``eps_l,t`` and ``delta_t`` for ``t < N_g`` (zero / delta_reg after)."""
    cqp, Ng = law.cqp, ref.horizon
    Nm = cqp.N * cqp.m
    if Ng == 0:
        return np.zeros((Nm, 0)), np.zeros(0), np.zeros(0)
    Xr, Ur = _previews(ref, cqp.N, Ng)
    fref = -cqp.GQ2_f @ Xr - cqp.Rbar2_f @ Ur
    ferr = reference_error(cqp, Xr, Ur)  # >= |fref (any evaluation) - fref*|
    fabs = _up(np.abs(fref) + _up(2 * ferr))  # >= the controller's |fref_f|
    factor = cho_factor(cqp.H_f)
    ell = -cho_solve(factor, fref)
    # Residual of the candidate against the exact data: H* l + fref* in H_f l + fref (+-) rad.
    Hl = cqp.H_f @ ell
    g = gamma(Nm)
    a_ell = np.abs(ell)
    rad = _up(_up(g * nonneg_matvec_up(np.abs(cqp.H_f), a_ell)) + nonneg_matvec_up(cqp.dH, a_ell))
    rad = _up(_up(rad + ferr) + _up(U_ROUND * _up(np.abs(Hl) + np.abs(fref))))
    centre = np.abs(Hl + fref)
    resid = _up(_up(centre + _up(U_ROUND * centre)) + rad)
    eps_ell = _up(norm2_up(resid, axis=0) / _down(law.lam_H))
    delta = data_error(cqp, law.x_abs, law.ua_max, law.box, law.lam_H, ferr, fabs)
    return ell, eps_ell, delta


def _interval_row_times(xl, xh, M) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of ``M x`` for ``x in [xl, xh]`` (d,) and a float matrix ``M`` (k, d)."""
    lo, hi = _rows_times(xl[None, :], xh[None, :], M.T, M.T)
    return lo[0], hi[0]


def prove_transient(law: TransientLaw, ref, x0, max_extra_steps: int = 1000) -> TransientProof:
    """Prove the transient from ``x0`` along the reference ``ref`` (see the module docstring).

    Parameters
    ----------
    law : :func:`transient_law` of the controller.
    ref : the governor's reference (:class:`controller.governor.Reference`) from ``x0``.
    x0 : (d,) the initial state.
    max_extra_steps : how many steps after ``N_g`` the entry into ``S`` may take.

    Returns
    -------
    TransientProof
        ``certified`` with the entry step, or ``inconclusive`` with the first failing step,
        the kind of check, the row and the excess.
    """
    d, m, Ng = law.d, law.m, ref.horizon
    x0 = np.asarray(x0, float).reshape(d)
    ell, eps_ell, delta = _offsets(law, ref)
    eps_steps_pre = _up(_up(law.eps_L + eps_ell) + delta)
    eps_reg = _up(law.eps_L + law.delta_reg)
    eps_max = float(np.max(eps_steps_pre, initial=eps_reg))
    radius = _up(_up(law.ua_max + law.h_sup) + eps_max)
    eps = {"eps_L": law.eps_L, "eps_offset_max": float(np.max(eps_ell, initial=0.0)),
           "delta_max": float(np.max(delta, initial=law.delta_reg)), "eps_max": eps_max}
    nS = len(law.S_g)
    k_X, k_L = d, law.L.shape[0]
    xl, xh = x0.copy(), x0.copy()
    nominal, eps_steps, supX, offsets = [x0.copy()], [], [], []
    slack = {"state": math.inf, "input": math.inf, "entry": None}

    def result(verdict, T, failure, reason=None):
        for key in ("state", "input"):
            if not math.isfinite(slack[key]):
                slack[key] = None
        return TransientProof(verdict=verdict, entry_step=T, failure=failure, N_g=Ng, radius=radius, eps=eps,
                              min_slack=dict(slack), nominal=np.array(nominal), eps_steps=np.array(eps_steps),
                              supports_X=np.array(supX), offsets=np.array(offsets).reshape(-1, m), reason=reason)

    for t in range(Ng + int(max_extra_steps) + 1):
        h = nonneg_matvec_up(law.supports(t), radius)  # h_{F_t} on every row of law.rows
        hX, hL, hS = h[:k_X], h[k_X:k_X + k_L], h[k_X + k_L:]
        supX.append(hX)
        # x_t in X on the whole set xbar_t (+) F_t.
        up_face, lo_face = _up(xh + hX), _down(xl - hX)
        s_up, s_lo = law.x_max - up_face, lo_face - law.x_min
        worst = min(float(np.min(s_up)), float(np.min(s_lo)))
        slack["state"] = min(slack["state"], worst)
        if worst < 0:
            i_up, i_lo = int(np.argmin(s_up)), int(np.argmin(s_lo))
            if s_up[i_up] <= s_lo[i_lo]:
                fail = _failure(t, "state", f"{law.state_names[i_up]} <= {law.x_max[i_up]:.6g} (x_max)",
                                up_face[i_up], law.x_max[i_up])
            else:
                fail = _failure(t, "state", f"{law.state_names[i_lo]} >= {law.x_min[i_lo]:.6g} (x_min)",
                                -lo_face[i_lo], -law.x_min[i_lo])
            return result(INCONCLUSIVE, None, fail, f"run leaves the proven part of X at step {t}")
        # The entry into S, once the reference has reached 0.
        if t >= Ng:
            _, Sh = _interval_row_times(xl, xh, law.S_F)
            lhs = _up(Sh + hS)
            s = law.S_g - lhs
            slack["entry"] = float(np.min(s)) if nS else None
            if nS and np.all(s >= 0):
                return result(CERTIFIED, t, None)
            if t == Ng + int(max_extra_steps):
                k = int(np.argmin(s))
                return result(INCONCLUSIVE, None, _failure(t, "entry", f"row {k} of S", lhs[k], law.S_g[k]),
                              f"no proven entry into S within {max_extra_steps} steps after N_g = {Ng}")
        # Step t applies the affine law: no constraint of the QP active on xbar_t (+) F_t.
        off = ell[:, t] if t < Ng else np.zeros(k_L)
        eps_t = float(eps_steps_pre[t]) if t < Ng else eps_reg
        vl, vh = _interval_row_times(xl, xh, law.L)
        vl, vh = _down(vl + off), _up(vh + off)
        mag = np.maximum(np.abs(vl), np.abs(vh))
        lhs = _up(_up(mag + hL) + eps_t)
        s = law.b - lhs
        slack["input"] = min(slack["input"], float(np.min(s)))
        if np.any(s < 0):
            j = int(np.argmin(s))
            stage, i = divmod(j, m)
            what = "the first input, with u^a" if stage == 0 else f"the input {stage} steps ahead"
            row = f"|u_(t+{stage}|t)[{law.input_names[i]}]| <= {law.b[j]:.6g} ({what})"
            return result(INCONCLUSIVE, None, _failure(t, "input", row, lhs[j], law.b[j]),
                          f"a constraint of the MPC's QP can be active at step {t}")
        eps_steps.append(eps_t)
        # xbar_{t+1} = A_0 xbar_t + B k_t (enclosed).
        k_t = off[:m]
        offsets.append(k_t)
        al, ah = _rows_times(xl[None, :], xh[None, :], law.A0_lo.T, law.A0_hi.T)  # (A_0 x)^T = x^T A_0^T
        bl, bh = _interval_row_times(k_t, k_t, law.B)
        xl, xh = _down(al[0] + bl), _up(ah[0] + bh)
        nominal.append(0.5 * (xl + xh))
    raise AssertionError("unreachable")  # pragma: no cover - the loop returns at its last step


def _failure(t: int, kind: str, row: str, lhs: float, bound: float) -> dict:
    return {"step": int(t), "kind": kind, "row": row, "lhs": float(lhs), "bound": float(bound),
            "excess": float(_up(float(lhs) - float(bound)))}
