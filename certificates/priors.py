"""The prior model behind one interface: everything the design and the certificate ask of it.

The paper's system is ``x+ = f(x) + g(x) (u + h(x))`` with a known prior
``f``, ``g``. The stages of ``certify`` (design, prove, simulate, judge) do
not ask which kind of prior they hold: they ask a :class:`Prior` for

- the model the closed loop simulates (:attr:`Prior.model`) and its
  linearisation at the origin (:attr:`Prior.A`, :attr:`Prior.B`);
- the Jacobian bounds ``L_f``, ``L_g``, ``delta_g`` over ``X``
  (:meth:`Prior.lipschitz_constants`) and the disturbance bounds built
  from them (:meth:`Prior.disturbance_bounds`, :meth:`Prior.disturbance_witness`);
- the ingredients of a controller: terminal cost and set, tube, ``X_r``,
  ``U_r`` (:meth:`Prior.ingredients`);
- the reference governor and the tracking MPC (:meth:`Prior.governor`,
  :meth:`Prior.tracking_mpc`);
- the value-function constants ``c``, ``c1``, ``c2``, ``c3``, ``gamma``,
  ``c_bar``, ``c3_hat`` (:meth:`Prior.value_constants`) and the ellipsoid
  that bounds ``V_m`` from below (:meth:`Prior.value_ellipsoid`);
- the norms ``|g(x) v|`` along trajectories (:meth:`Prior.matched_norms`).

Two kinds are implemented: :class:`LinearPrior` (``f(x) = A x``,
``g(x) = B``) and :class:`ControlAffinePrior` (expressions ``f(x)``,
``g(x)``). A third kind (e.g. a prior identified from data) is one more
subclass here, plus its tests.
"""

from __future__ import annotations

import itertools
from abc import ABC, abstractmethod

import numpy as np

from controller import system

from .bounds import DisturbanceBounds, disturbance_bounds
from .constants import Constant, ValueConstants
from .design import Ingredients, build_ingredients
from .verified import norm2_upper

__all__ = ["ControlAffinePrior", "LinearPrior", "Prior", "prior_for"]


class Prior(ABC):
    """What the certificate and the design need of a prior ``f``, ``g`` (see the module docstring)."""

    #: ``"linear"`` or ``"nonlinear"`` (the kind written in reports).
    kind: str

    def __init__(self, model) -> None:
        self.model = model
        self.d, self.m = model.d, model.m

    # ---- the model ---------------------------------------------------------------------------------

    @property
    @abstractmethod
    def A(self) -> np.ndarray:
        """``df/dx`` at the origin."""

    @property
    @abstractmethod
    def B(self) -> np.ndarray:
        """``g(0)``."""

    @property
    @abstractmethod
    def constant_g(self) -> bool:
        """Whether ``g`` does not depend on the state (then ``g = B``)."""

    # ---- bounds over X -----------------------------------------------------------------------------

    @abstractmethod
    def lipschitz_constants(self, x_min: np.ndarray, x_max: np.ndarray) -> dict[str, Constant]:
        """``L_f``, ``L_g``, ``delta_g`` over ``X`` and ``delta_g_hat`` on ``X_c_hat(0)``."""

    def disturbance_bounds(self, u_max, W_bar, sigma, h_bound, x_min, x_max) -> DisturbanceBounds:
        """``u^a_max``, ``w_max``, ``w'_max``, ``U'`` for a learning controller (or tube MPC: ``W_bar=None``)."""
        if self.constant_g:
            return disturbance_bounds(self.B, u_max, W_bar, sigma, h_bound)
        delta_g = self.lipschitz_constants(x_min, x_max)["delta_g"].sound
        return disturbance_bounds(None, u_max, W_bar, sigma, h_bound, delta_g=delta_g)

    def disturbance_witness(self, x_min, x_max, radius) -> float:
        """A witness of ``max |g(x) v|`` over ``X`` and the box ``|v_i| <= radius_i`` (empirical side)."""
        from .bounds import _max_norm_box

        if self.constant_g:
            return _max_norm_box(np.asarray(self.B, float), np.asarray(radius, float))
        n = max(2, int(round(2000 ** (1 / self.d))))
        axes = [np.linspace(a, b, n) for a, b in zip(x_min, x_max)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, self.d)
        corners = np.array(list(itertools.product(*[(-r, r) for r in radius])))
        return float(max(np.max(np.linalg.norm(corners @ self.model.g(x).T, axis=1)) for x in grid))

    def matched_norms(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``|g(x_t) v_t|_2`` per step (``x`` may have one row more than ``v``; NaN rows give NaN)."""
        if self.constant_g:
            return np.linalg.norm(v @ self.B.T, axis=-1)
        xs = x[..., : v.shape[-2], :]
        flat_x, flat_v = xs.reshape(-1, xs.shape[-1]), v.reshape(-1, v.shape[-1])
        out = np.full(flat_v.shape[0], np.nan)
        for k, (xk, vk) in enumerate(zip(flat_x, flat_v)):
            if np.all(np.isfinite(xk)) and np.all(np.isfinite(vk)):
                out[k] = np.linalg.norm(self.model.g(xk) @ vk)
        return out.reshape(v.shape[:-1])

    # ---- design -------------------------------------------------------------------------------------

    @abstractmethod
    def ingredients(self, name: str, Q, R, x_min, x_max, bounds: DisturbanceBounds, *, terminal: str = "dare",
                    tightening: str | dict = "rpi", disturbance_set: str = "matched", rpi_eps: float = 1e-3,
                    state_names=None, input_names=None) -> Ingredients:
        """Terminal cost and set, tube, ``X_r``, ``U_r`` of one controller (raises ``DesignError``)."""

    @abstractmethod
    def governor(self, Q, R, x0, N: int, F, g, u_r):
        """The reference governor's plan from ``x0`` under ``F x^r <= g``, ``|u^r| <= u_r`` (``GovernorInfeasible``)."""

    @abstractmethod
    def tracking_mpc(self, Q, R, Q_f, N: int, u_max, u_prime, reference, solver: str | None = None):
        """The tracking MPC ``e:MPC`` (``solver`` names the QP solver where the prior uses one)."""

    # ---- value-function constants --------------------------------------------------------------------

    @abstractmethod
    def value_ellipsoid(self, Q, R, Q_f, N: int) -> np.ndarray:
        """A matrix ``P`` with ``V_m(x) >= x^T P x`` proven (the outer ellipsoid of ``X_c(0)``)."""

    @abstractmethod
    def value_constants(self, Q, R, N: int, u_max, ingredients: Ingredients, x_min, x_max,
                        w_prime: tuple[float, float, float]) -> ValueConstants:
        """``c``, ``c1``, ``c2``, ``c3``, ``gamma``, ``c_bar``, ``c3_hat`` (``w_prime``: sound, empirical, paper)."""

    # ---- the direct route -----------------------------------------------------------------------------

    @abstractmethod
    def direct_route(self, Q, R, N: int, u_max, ingredients: Ingredients, h_sup, x_min, x_max):
        """The direct invariance route (:mod:`certificates.direct`) of the closed loop with these ingredients."""

    @abstractmethod
    def transient_law(self, Q, R, N: int, u_max, ingredients: Ingredients, h_sup, x_min, x_max, S_F, S_g,
                      state_names=None, input_names=None):
        """What the transient proofs of this controller share (:func:`certificates.transient.transient_law`),
        handing over to the direct route's set ``S = {S_F x <= S_g}``; or a string saying why there is none."""

    # ---- words --------------------------------------------------------------------------------------

    def describe(self, terminal: str, tightening, disturbance_set: str) -> tuple[str, str]:
        """The report's lines on the terminal ingredients and the tightening of this prior."""
        term = f"terminal ingredients: {terminal}" + (
            " with Q_f = (1 + 1e-6) P_DARE so that the decrease holds strictly" if terminal == "dare" else "")
        kind = tightening if isinstance(tightening, str) else "explicit margins"
        return term, f"tightening: {kind} with the {disturbance_set} disturbance set W'"


def _attained_norm(M: np.ndarray) -> float:
    """``|M v|_2`` at the float top right singular vector ``v`` (a witness of ``|M|_2``)."""
    M = np.atleast_2d(np.asarray(M, float))
    if M.size == 0:
        return 0.0
    v = np.linalg.svd(M)[2][0]
    return float(np.linalg.norm(M @ v) / np.linalg.norm(v))


class LinearPrior(Prior):
    """``f(x) = A x``, ``g(x) = B`` (a :class:`controller.system.LinearPrior`)."""

    kind = "linear"

    def __init__(self, model: system.LinearPrior) -> None:
        super().__init__(model)
        self._lipschitz = None

    @property
    def A(self) -> np.ndarray:
        return self.model.A

    @property
    def B(self) -> np.ndarray:
        return self.model.B

    @property
    def constant_g(self) -> bool:
        return True

    def lipschitz_constants(self, x_min, x_max) -> dict[str, Constant]:
        if self._lipschitz is None:
            L_f, L_f_emp = norm2_upper(self.A), _attained_norm(self.A)
            delta_g, delta_g_emp = norm2_upper(self.B), _attained_norm(self.B)
            proof = "sound: a float candidate s proven by s^2 I - M^T M >= 0 in exact rational arithmetic; " \
                    "empirical: |M v| at the computed top right singular vector v"
            self._lipschitz = {
                "L_f": Constant(L_f, L_f_emp, L_f_emp, f"|A|_2 (linear prior f(x) = A x); {proof}"),
                "L_g": Constant(0.0, 0.0, 0.0, "closed form: g(x) = B is constant"),
                "delta_g": Constant(delta_g, delta_g_emp, delta_g_emp, f"|B|_2 (g(x) = B); {proof}"),
                "delta_g_hat": Constant(delta_g, delta_g_emp, delta_g_emp, "|g(x)| on X_c_hat(0): |B|_2 (g constant)"),
            }
        return {k: Constant(c.sound, c.empirical, c.paper, c.method, c.role, dict(c.details))
                for k, c in self._lipschitz.items()}

    def ingredients(self, name, Q, R, x_min, x_max, bounds, *, terminal="dare", tightening="rpi",
                    disturbance_set="matched", rpi_eps=1e-3, state_names=None, input_names=None) -> Ingredients:
        return build_ingredients(name, self.A, self.B, Q, R, x_min, x_max, bounds, terminal=terminal,
                                 tightening=tightening, disturbance_set=disturbance_set, rpi_eps=rpi_eps,
                                 state_names=state_names, input_names=input_names)

    def governor(self, Q, R, x0, N, F, g, u_r):
        from controller.governor import solve_governor

        return solve_governor(self.A, self.B, Q, R, x0, N, F, g, u_r)

    def tracking_mpc(self, Q, R, Q_f, N, u_max, u_prime, reference, solver=None):
        """The tracking MPC on the exact condensed data rounded to nearest (:func:`certificates.condensed.condensed_qp`):
        the law the transient proof and the direct route bound is the law this controller computes."""
        from controller.tracking_mpc import TrackingMPC

        from .condensed import condensed_qp

        data = condensed_qp(self.A, self.B, Q, R, Q_f, N).floats()
        if solver is None:
            return TrackingMPC(self.A, self.B, Q, R, Q_f, N, u_max, u_prime, reference, condensed=data)
        return TrackingMPC(self.A, self.B, Q, R, Q_f, N, u_max, u_prime, reference, solver=solver,
                           fallback="osqp" if solver != "osqp" else "daqp", condensed=data)

    def value_ellipsoid(self, Q, R, Q_f, N) -> np.ndarray:
        from .value_function import riccati_lower_bound

        return riccati_lower_bound(self.A, self.B, Q, R, Q_f, N).P

    def value_constants(self, Q, R, N, u_max, ingredients, x_min, x_max, w_prime) -> ValueConstants:
        from .constants import value_constants

        return value_constants(self.A, self.B, Q, R, N, u_max, ingredients, x_min, x_max, w_prime)

    def direct_route(self, Q, R, N, u_max, ingredients, h_sup, x_min, x_max):
        from .direct import direct_invariance

        return direct_invariance(self.A, self.B, Q, R, ingredients.terminal.Q_f, N, u_max, ingredients.u_prime,
                                 ingredients.bounds.ua_max_i, h_sup, x_min, x_max)

    def transient_law(self, Q, R, N, u_max, ingredients, h_sup, x_min, x_max, S_F, S_g, state_names=None,
                      input_names=None):
        from .transient import transient_law

        return transient_law(self.A, self.B, Q, R, ingredients.terminal.Q_f, N, u_max, ingredients.u_prime,
                             ingredients.bounds.ua_max_i, h_sup, x_min, x_max, S_F, S_g, state_names, input_names)


class ControlAffinePrior(Prior):
    """Expressions ``f(x)``, ``g(x)`` (a :class:`controller.system.NonlinearPrior`), analysed over ``X``.

    The terminal ingredients come from the linearisation at the origin with
    ``alpha`` proven for the nonlinear prior by interval arithmetic; the
    tube is a Lipschitz-based ellipsoid; the constants rest on the proven
    Jacobian bounds (:func:`certificates.nonlinear.lipschitz_constants`,
    computed once per box ``X`` and kept).
    """

    kind = "nonlinear"

    def __init__(self, model: system.NonlinearPrior) -> None:
        super().__init__(model)
        self._A, self._B = model.linearize()
        self._lipschitz: dict[tuple, dict] = {}

    @property
    def A(self) -> np.ndarray:
        return self._A

    @property
    def B(self) -> np.ndarray:
        return self._B

    @property
    def constant_g(self) -> bool:
        return bool(self.model.constant_g)

    def lipschitz_bounds(self, x_min, x_max) -> dict:
        """``{L_f, L_g, delta_g: {sound, empirical, method}}`` over the box ``X`` (proven once, then kept)."""
        key = (tuple(map(float, x_min)), tuple(map(float, x_max)))
        if key not in self._lipschitz:
            from .nonlinear import lipschitz_constants

            f, g, syms = self.model.sympy()
            self._lipschitz[key], _ = lipschitz_constants(f, g, syms, np.asarray(x_min, float), np.asarray(x_max, float))
        return self._lipschitz[key]

    def lipschitz_constants(self, x_min, x_max) -> dict[str, Constant]:
        lip = self.lipschitz_bounds(x_min, x_max)
        out = {key: Constant(lip[key]["sound"], lip[key]["empirical"], None, f"over X: {lip[key]['method']}")
               for key in ("L_f", "L_g", "delta_g")}
        out["delta_g_hat"] = Constant(lip["delta_g"]["sound"], lip["delta_g"]["empirical"], None,
                                      "|g(x)| on X_c_hat(0): bounded by delta_g over X")
        return out

    def ingredients(self, name, Q, R, x_min, x_max, bounds, *, terminal="dare", tightening="rpi",
                    disturbance_set="matched", rpi_eps=1e-3, state_names=None, input_names=None) -> Ingredients:
        from .nonlinear_design import nonlinear_ingredients

        return nonlinear_ingredients(name, self.model, Q, R, x_min, x_max, bounds, tightening=tightening,
                                     state_names=state_names, input_names=input_names)

    def governor(self, Q, R, x0, N, F, g, u_r):
        from controller.nmpc import solve_nonlinear_governor

        return solve_nonlinear_governor(self.model, Q, R, x0, N, F, g, u_r)

    def tracking_mpc(self, Q, R, Q_f, N, u_max, u_prime, reference, solver=None):
        from controller.nmpc import NonlinearTrackingMPC

        return NonlinearTrackingMPC(self.model, Q, R, Q_f, N, u_max, u_prime, reference)

    def value_ellipsoid(self, Q, R, Q_f, N) -> np.ndarray:
        # V_m(x) >= l(x, u_0) >= x^T Q x: X_c(0) lies in {x : x^T Q x <= c}.
        return np.asarray(Q, float)

    def value_constants(self, Q, R, N, u_max, ingredients, x_min, x_max, w_prime) -> ValueConstants:
        from .nonlinear_constants import nonlinear_value_constants

        consts, samples, timings = nonlinear_value_constants(self.model, Q, R, N, u_max, ingredients, x_min, x_max,
                                                             w_prime, self.lipschitz_bounds(x_min, x_max))
        return ValueConstants(constants=consts, matrices={"P_ric": self.value_ellipsoid(Q, R, None, N)},
                              samples=samples, timings=timings)

    def direct_route(self, Q, R, N, u_max, ingredients, h_sup, x_min, x_max):
        from .direct import nonlinear_not_covered

        return nonlinear_not_covered(
            "the direct route needs the MPC law to be linear where no constraint is active, which holds for a "
            "linear prior only; for a nonlinear prior it is not proven (no analogue is implemented)")

    def transient_law(self, Q, R, N, u_max, ingredients, h_sup, x_min, x_max, S_F, S_g, state_names=None,
                      input_names=None):
        return ("the transient proof needs the MPC's unconstrained law to be affine in the state, which holds for a "
                "linear prior only; for a nonlinear prior it is not proven (no analogue is implemented)")

    def describe(self, terminal, tightening, disturbance_set) -> tuple[str, str]:
        term = ("terminal ingredients: DARE on the linearisation at 0 with the stage weight Q + lambda_min(Q) I; alpha "
                "the largest level where the nonlinear decrease is proven by interval arithmetic")
        if tightening == "rpi":
            return term, "tightening: a Lipschitz-based ellipsoidal tube (contraction of the error map in the P-norm over X x U')"
        return term, super().describe(terminal, tightening, disturbance_set)[1]


def prior_for(model) -> Prior:
    """The :class:`Prior` of a controller-level model (a linear or a control-affine prior)."""
    if isinstance(model, Prior):
        return model
    if isinstance(model, system.LinearPrior):
        return LinearPrior(model)
    if isinstance(model, system.NonlinearPrior):
        return ControlAffinePrior(model)
    raise TypeError(f"no certificate interface for a prior of type {type(model).__name__}")

