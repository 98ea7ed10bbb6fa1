"""Adaptive law of the output layer (``e:update_law``, ``e:projection``).

``u^a_t = -K_t^T phi_j(x_t)`` (``e:adaptive_control``) and, with
``u_tilde_t = g(x_t)^+ (x_{t+1} - f_bar(x_t, u^m_t))`` (which equals
``u^a_t + h(x_t)``)::

    K_bar_{t+1} = K_t + theta / |phi|^2  phi  u_tilde_t^T        (e:update_law)
    K^(i)_{t+1} = Proj(K_bar^(i)_{t+1}) onto |K^(i)| <= W_bar_i   (e:projection)

For an unchanged ``phi`` the new adaptive input is
``u^a - theta u_tilde``: the residual ``u^a + h`` of a constant ``h``
shrinks by ``(1 - theta)`` per step until a projection is active.

In floats the class projects onto ``W_eff_i = W_bar_i (1 - kappa_n)``
(rounded down), ``kappa_n = projection_margin(n)``: the margin makes
``|K^(i)| <= W_bar_i`` and ``|u^a_i| <= W_bar_i sqrt(n)`` true of the floats
it computes (see ``projection_margin``).
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

#: Unit roundoff of binary64, round to nearest.
_U = Fraction(1, 2**53)
#: The premise of ``projection_margin``: ``2^-300 <= W_bar_i <= 2^300`` (no underflow of ``W_bar_i^2``).
_W_BAR_MIN, _W_BAR_MAX = 2.0**-300, 2.0**300


def projection_margin(n: int) -> Fraction:
    """The relative margin ``kappa_n`` of the projection, exact, for ``n = n_L + 1`` features.

    It protects the certificate's premises ``|K^(i)| <= W_bar_i`` and
    ``|u^a_i| <= W_bar_i sqrt(n)`` (``<= W_bar_i sigma``) against the
    rounding of ``update``, the constructor's projection and ``control``::

        kappa_n = (1 - Q_n) / (1 + Q_n),
        Q_n = (1 - u)^2 (1 - gamma_n) / ((1 + u)^5 (1 + gamma_n)^2),
        gamma_n = n u / (1 - n u),  u = 2^-53,

    about ``(3 n + 7) u / 2`` (``1.7e-14`` at ``n = 101``).

    Notes
    -----
    Model: binary64, round to nearest; ``*``, ``/``, ``sqrt`` correctly
    rounded; a dot product of length ``n`` in any order, with or without FMA,
    has ``|fl(a.b) - a.b| <= gamma_n sum |a_j b_j| + 2 n eta`` (``eta =
    2^-1075`` for gradual underflow).  ``W_eff`` is ``W_bar (1 - kappa_n)``
    rounded down, ``W2 = fl(W_eff^2)``, ``n2 = fl(w.w)``; the class projects
    when ``n2 > W2``, to ``fl(w_j fl(W_eff / fl(sqrt(n2))))``.  With
    ``2^-300 <= W_bar <= 2^300`` and ``n < 2^40`` (both checked) every
    ``eta`` term is below ``2^-400`` relative.

    - Kept (``n2 <= W2 <= (1 + u) W_eff^2``): ``|w|^2 <= n2 / (1 - gamma_n)``
      gives ``|w|^2 <= R_n W_eff^2``, ``R_n = (1 + u)^4 / ((1 - u)^2 (1 -
      gamma_n))``, up to ``2^-400``.
    - Scaled: ``s <= (1 + u) W_eff / ((1 - u) sqrt(n2))`` and ``|w'| <= (1 +
      u) s |w|``, so ``|w'| <= sqrt(R_n) W_eff`` up to ``2^-400`` (``n2 =
      inf`` gives ``w' = 0``).
    - ``control``: ``|fl(phi.w)| <= (1 + gamma_n) sum |w_j| <= (1 + gamma_n)
      sqrt(n) |w|`` for ``|phi_j| <= 1``.

    ``1 - kappa_n = 2 Q_n / (1 + Q_n) <= sqrt(Q_n)`` (harmonic <= geometric
    mean), hence ``(1 + gamma_n) sqrt(R_n) W_eff <= W_bar / sqrt(1 + u)``:
    ``|fl(phi.w)| <= W_bar sqrt(n)`` and ``|w| <= W_bar``, the factor
    ``1 / sqrt(1 + u) < 1 - u / 4`` absorbing the ``2^-400`` terms.
    """
    n = int(n)
    if not 1 <= n < 2**40:
        raise ValueError(f"the margin needs 1 <= n < 2^40 features, got {n}")
    gamma = n * _U / (1 - n * _U)
    q = (1 - _U) ** 2 * (1 - gamma) / ((1 + _U) ** 5 * (1 + gamma) ** 2)
    return (1 - q) / (1 + q)


def _float_down(q: Fraction) -> float:
    """The largest float ``<= q`` (``q > 0`` in the normal range)."""
    f = float(q)  # nearest
    return math.nextafter(f, 0.0) if Fraction(f) > q else f


def project_columns(K: np.ndarray, W_bar: np.ndarray) -> np.ndarray:
    """Scale each column ``K^(i)`` onto the ball ``|K^(i)| <= W_bar_i`` (``e:projection``).

    The paper's projection in plain floats: the result may exceed ``W_bar_i``
    by a few ulps (``AdaptiveLaw`` projects onto a shrunk bound instead).
    """
    norms = np.sqrt(np.einsum("ij,ij->j", K, K))
    scale = np.ones_like(norms)
    over = norms > W_bar
    scale[over] = W_bar[over] / norms[over]
    return K * scale


class AdaptiveLaw:
    """State of the output layer ``K_t``, shape ``(n_L + 1, m)``.

    Parameters
    ----------
    n_features : ``n_L + 1``.
    m : number of inputs.
    theta : learning rate, ``0 < theta < 1``.
    W_bar : (m,) bounds ``W_bar_i`` of the columns, ``2^-300 <= W_bar_i <= 2^300``.
    K0 : initial weights (default 0, which satisfies the bounds).

    Notes
    -----
    The columns are projected onto ``W_eff_i = W_bar_i (1 - kappa_n)``
    rounded down (``projection_margin``), so that every column ``K^(i)`` of
    ``update`` and of the constructor has the real norm ``<= W_bar_i`` and
    ``|control(phi)_i| <= W_bar_i sqrt(n)`` for every float ``phi`` with
    ``|phi_j| <= 1``.
    """

    def __init__(self, n_features: int, m: int, theta: float, W_bar, K0: np.ndarray | None = None) -> None:
        if not 0.0 < theta < 1.0:
            raise ValueError(f"theta must lie in (0, 1), got {theta}")
        self.theta = float(theta)
        self.W_bar = np.broadcast_to(np.asarray(W_bar, float), (m,)).copy()
        if np.any(self.W_bar <= 0):
            raise ValueError("every W_bar_i must be positive")
        if not np.all((self.W_bar >= _W_BAR_MIN) & (self.W_bar <= _W_BAR_MAX)):
            raise ValueError(f"every W_bar_i must lie in [2^-300, 2^300] (the rounding margin of the projection), "
                             f"got {self.W_bar.tolist()}")
        K = np.zeros((n_features, m)) if K0 is None else np.array(K0, float)
        # Exact once here, floats per step: W_eff_i = W_bar_i (1 - kappa_n) rounded down, W2 its float square.
        shrink = 1 - projection_margin(n_features)
        self._W_eff = np.array([_float_down(Fraction(float(w)) * shrink) for w in self.W_bar])
        self._W2 = self._W_eff**2
        self._single = m == 1
        if self._single:  # Python floats for the one-input path
            self._W_eff0, self._W2_0 = float(self._W_eff[0]), float(self._W2[0])
        self.K = K
        self._project()

    # The state is kept as W = -K, the network's output layer (the paper's
    # training freezes W_L = -K_{T_k}): u^a = W^T phi is then a single product.

    @property
    def K(self) -> np.ndarray:
        """The output layer ``K_t``, shape ``(n_L + 1, m)`` (a copy)."""
        return -self._W

    @K.setter
    def K(self, value: np.ndarray) -> None:
        self._W = -np.array(value, dtype=float)
        self._w = self._W[:, 0]  # a view of the single column, for the one-input path

    def control(self, phi: np.ndarray) -> np.ndarray:
        """``u^a = -K^T phi`` (``e:adaptive_control``)."""
        return phi.dot(self._W)

    def update(self, phi: np.ndarray, u_tilde: np.ndarray) -> None:
        """One step of ``e:update_law`` followed by ``e:projection`` (``K_t`` becomes ``K_{t+1}``)."""
        if self._single:
            # One input: the same arithmetic on the single column, its scalars as Python floats (the same
            # IEEE operations as on numpy scalars, without their overhead).
            w = self._w
            pp = float(phi.dot(phi))
            c = self.theta / pp if pp != 0.0 else float(np.float64(self.theta) / np.float64(pp))
            w -= (c * float(u_tilde[0])) * phi
            n2 = float(w.dot(w))
            if n2 > self._W2_0:
                w *= self._W_eff0 / math.sqrt(n2)
            return
        c = self.theta / phi.dot(phi)
        self._W -= np.multiply.outer(phi, u_tilde * c)
        self._project()

    def _project(self) -> None:
        """``e:projection`` onto ``W_eff`` in place, with the float operations ``projection_margin`` analyses."""
        W = self._W
        n2 = np.einsum("ij,ij->j", W, W)
        over = n2 > self._W2
        if over.any():
            W *= np.where(over, self._W_eff / np.sqrt(np.where(over, n2, 1.0)), 1.0)

    def column_norms(self) -> np.ndarray:
        return np.sqrt(np.einsum("ij,ij->j", self._W, self._W))
