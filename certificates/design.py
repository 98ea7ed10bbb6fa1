"""Design ingredients of one controller: ``U'``, terminal cost and set, tube, ``X_r``, ``U_r``.

These are what the controller needs (``Q_f``, ``U'``, the governor's
tightened sets) and what the certificate reports. When the tube does not
fit (``X_r`` or ``U_r`` empty), the governor falls back to the untightened
sets ``X_r = X``, ``U_r = U'`` (DESIGN section 4): the simulation still
runs, the ingredients say so, and the tube claims are not certified.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from .bounds import DisturbanceBounds
from .terminal import TerminalIngredients, dare_terminal, lmi_terminal
from .rounding import float_up
from .tightening import (Ball, MatchedBox, RPISet, Tightened, exact_closed_loop, minimal_rpi_outer, tighten_box,
                         tighten_inputs)


class DesignError(ValueError):
    """A valid config whose design cannot be built (e.g. an empty ``U'``); reason in numbers."""


@dataclass
class Ingredients:
    """What one controller is built from.

    Attributes
    ----------
    name : ``tube``, ``shallow`` or ``deep``.
    bounds : disturbance bounds (``u^a_max``, ``w'_max``, ``U'``).
    u_prime : (m,) half-widths of ``U'`` used by the MPC.
    terminal : ``K``, ``Q_f``, ``alpha`` and the exact check.
    W : the disturbance set of the error dynamics, or None.
    Z : the tube cross-section (outer mRPI approximation), or None.
    x_tight, u_tight : the tightening results, or None (``tightening: none``).
    X_r_lo, X_r_hi : the box the governor uses.
    U_r : (m,) the input bound the governor uses.
    tightening_feasible : whether the tube fits; False also when not computed.
    notes : choices made, stated for the report.
    """

    name: str
    bounds: DisturbanceBounds
    u_prime: np.ndarray
    terminal: TerminalIngredients
    W: object | None
    Z: RPISet | None
    x_tight: Tightened | None
    u_tight: Tightened | None
    X_r_lo: np.ndarray
    X_r_hi: np.ndarray
    U_r: np.ndarray
    tightening: str
    tightening_feasible: bool
    tightening_reason: str | None
    notes: list[str] = field(default_factory=list)

    def governor_sets(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``X_r = {F x <= g}`` and ``u_r_max`` for the governor."""
        d = self.X_r_lo.size
        F = np.vstack([np.eye(d), -np.eye(d)])
        g = np.concatenate([self.X_r_hi, -self.X_r_lo])
        return F, g, self.U_r


def tube_sets(name, Z, x_min, x_max, u_prime, K, notes, state_names=None, input_names=None, reason=None):
    """``X_r = X (-) Z`` and ``U_r = U' (-) K Z``, and the sets the governor uses.

    Returns ``(x_tight, u_tight, feasible, reason, (lo, hi, U_r))``; when the
    tube does not fit (or ``reason`` says why there is none, ``Z`` None),
    the governor's sets are ``X`` and ``U'`` and a note says so.
    """
    x_t = u_t = None
    if Z is not None:
        x_t = tighten_box(x_min, x_max, Z, names=state_names)
        u_t = tighten_inputs(u_prime, K, Z, names=input_names)
        reason = "; ".join(r for r in (x_t.reason, u_t.reason) if r) or None
    feasible = Z is not None and bool(x_t.feasible and u_t.feasible)
    if feasible:
        return x_t, u_t, True, None, (x_t.lo, x_t.hi, u_t.u_max)
    notes.append(f"{name}: the tube does not fit ({reason}); the governor uses the untightened "
                 f"sets X_r = X, U_r = U' and the tube claims are not certified")
    return x_t, u_t, False, reason, (np.asarray(x_min, float), np.asarray(x_max, float), np.asarray(u_prime, float).copy())


def build_ingredients(
    name: str,
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    x_min: np.ndarray,
    x_max: np.ndarray,
    bounds: DisturbanceBounds,
    terminal: str = "dare",
    tightening: str | dict = "rpi",
    disturbance_set: str = "matched",
    rpi_eps: float = 1e-3,
    state_names: list[str] | None = None,
    input_names: list[str] | None = None,
) -> Ingredients:
    """Compute the ingredients of one controller (DESIGN sections 3, 4).

    Raises
    ------
    DesignError
        When ``U'`` is empty (``u^a_max >= u_max``): no design exists.
    """
    notes: list[str] = []
    u_prime = np.asarray(bounds.u_prime, float)
    if np.any(u_prime <= 0):
        i = int(np.argmin(u_prime))
        raise DesignError(
            f"U' is empty for {name}: u_max[{i}] - W_bar_{i} sigma = {u_prime[i]:.4g} <= 0 "
            f"(u^a_max_{i} = {bounds.ua_max_i[i]:.4g}); lower adaptive.W_bar or raise constraints.u_max"
        )
    if terminal == "lmi":
        term = lmi_terminal(A, B, Q, R, u_prime)
    else:
        term = dare_terminal(A, B, Q, R, u_prime)
        if term.details.get("backoff", {}).get("chosen", {}).get("form", "as solved") == "as solved":
            notes.append("terminal cost Q_f = (1 + 1e-6) P_DARE, so that the decrease of Assumption 1 holds strictly")

    W = Z = x_t = u_t = None
    if isinstance(tightening, dict):
        lo = np.asarray(x_min, float) + np.asarray(tightening["x_margin"], float)
        hi = np.asarray(x_max, float) - np.asarray(tightening["x_margin"], float)
        U_r = u_prime - np.asarray(tightening["u_margin"], float)
        feasible = bool(np.all(hi > lo) and np.all(U_r > 0))
        reason = None if feasible else "explicit margins leave an empty X_r or U_r"
        kind = "margins"
        if not feasible:
            lo, hi, U_r = np.asarray(x_min, float), np.asarray(x_max, float), u_prime.copy()
            notes.append(f"{name}: {reason}; the governor uses X_r = X, U_r = U'")
        notes.append("tightening by explicit margins from the config: no tube guarantee is derived from them")
    elif tightening == "none":
        lo, hi, U_r = np.asarray(x_min, float), np.asarray(x_max, float), u_prime.copy()
        feasible, reason, kind = False, "tightening: none (the governor uses X and U')", "none"
        notes.append("no tightening: the governor uses X_r = X and U_r = U'")
    else:
        kind = "rpi"
        # |u^a_i + h_i| <= ua_max_i + sup|h_i|, the sum rounded up.
        radius = np.array([float_up(Fraction(float(a)) + Fraction(float(h))) for a, h in zip(bounds.ua_max_i, bounds.h_bound)])
        if disturbance_set == "ball":
            W = Ball(bounds.w_prime_max, A.shape[0])
        else:
            W = MatchedBox(B, radius)
        # The RPI proof is about the true error dynamics A + B K, not its rounding.
        Z = minimal_rpi_outer(exact_closed_loop(A, B, term.K), W, eps=rpi_eps)
        x_t, u_t, feasible, reason, (lo, hi, U_r) = tube_sets(name, Z, x_min, x_max, u_prime, term.K, notes,
                                                              state_names, input_names)
    return Ingredients(
        name=name,
        bounds=bounds,
        u_prime=u_prime,
        terminal=term,
        W=W,
        Z=Z,
        x_tight=x_t,
        u_tight=u_t,
        X_r_lo=np.asarray(lo, float),
        X_r_hi=np.asarray(hi, float),
        U_r=np.asarray(U_r, float),
        tightening=kind,
        tightening_feasible=feasible,
        tightening_reason=reason,
        notes=notes,
    )
