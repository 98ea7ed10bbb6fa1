"""Statistical bounds for what is not proven: the exact Clopper-Pearson bound on a per-run probability.

The Monte Carlo runs are independent (their seeds, initial states and noise
are drawn independently, DESIGN section 4). For an event a run either shows
or not (a claim violated at some step), ``k`` of ``n`` runs showing it bound
the probability ``p`` that a run drawn the same way shows it: with
confidence ``1 - delta``, ``p <= p_u``, where ``p_u`` is the exact one-sided
Clopper-Pearson bound

.. math:: P(\\mathrm{Binomial}(n, p_u) \\le k) = \\delta, \\qquad
          p_u = \\mathrm{Beta}^{-1}(1 - \\delta;\\ k + 1,\\ n - k),\\quad p_u = 1 \\text{ for } k = n.

It is a statement about the distribution the runs are sampled from, not a
worst case. Soundness here means ``p_u`` is never below the exact value: the
floating-point candidate (``scipy.stats.beta.ppf``) is checked by an upper
bound on the binomial distribution function at that exact ``p`` computed
with directed rounding (every operation rounded up, so the bound is
rigorous, not only accurate), and moved up until the check holds.
"""

from __future__ import annotations

import math
from decimal import ROUND_CEILING, Context, Decimal
from functools import lru_cache

from mpmath.libmp import (
    from_float,
    from_int,
    mpf_add,
    mpf_div,
    mpf_le,
    mpf_mul,
    mpf_sub,
    round_ceiling,
    round_floor,
)

__all__ = ["binomial_cdf_upper", "check_confidence", "clopper_pearson_upper", "run_bound", "statement"]

#: Working precision (bits) of the directed-rounding evaluation; the bound loses at most ~log2(n) + 60 bits.
PRECISION = 256
_ONE = from_int(1)


def check_confidence(confidence: float, name: str = "confidence") -> float:
    """``confidence`` as a float in the open interval (0, 1); else ``ValueError`` naming ``name``."""
    try:
        value = float(confidence)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a number between 0 and 1 (exclusive), got {confidence!r}") from None
    if isinstance(confidence, bool) or not 0.0 < value < 1.0:
        raise ValueError(f"{name}: must be between 0 and 1 (exclusive), got {confidence!r}")
    return value


def _pow_round(x: tuple, n: int, rnd: str) -> tuple:
    """``x ** n`` (``x >= 0``, ``n >= 0``) by squaring, every product rounded the same way (``rnd``)."""
    out, base = _ONE, x
    while n:
        if n & 1:
            out = mpf_mul(out, base, PRECISION, rnd)
        n >>= 1
        if n:
            base = mpf_mul(base, base, PRECISION, rnd)
    return out


def _lower_sum(k: int, n: int, p: tuple, q: tuple, rnd: str) -> tuple:
    """``sum_{i <= k} C(n, i) p^i q^(n-i)`` with every operation rounded in the direction ``rnd``.

    All terms are nonnegative and every operation is monotone in its operands,
    so rounding each one up (down) gives an upper (lower) bound on the exact sum.
    """
    term = _pow_round(q, n, rnd)
    ratio = mpf_div(p, q, PRECISION, rnd)
    total = term
    for i in range(k):
        term = mpf_mul(term, ratio, PRECISION, rnd)
        term = mpf_mul(term, from_int(n - i), PRECISION, rnd)
        term = mpf_div(term, from_int(i + 1), PRECISION, rnd)
        total = mpf_add(total, term, PRECISION, rnd)
    return total


def binomial_cdf_upper(k: int, n: int, p: float) -> tuple:
    """A rigorous upper bound on ``P(Binomial(n, p) <= k)`` at the exact binary value of ``p`` (an mpmath ``mpf`` tuple).

    Sums the shorter tail: the ``k + 1`` terms up to ``k`` (rounded up), or
    ``1`` minus the ``n - k`` terms above ``k`` (those rounded down).
    """
    if k >= n:
        return _ONE
    pm = from_float(p)
    qm = mpf_sub(_ONE, pm)  # exact (no precision given)
    if p == 0.0:
        return _ONE
    if p == 1.0:
        return from_int(0)
    if k + 1 <= n - k:
        return _lower_sum(k, n, pm, qm, round_ceiling)
    # P(X <= k) = 1 - P(Y <= n - k - 1) with Y = n - X ~ Binomial(n, 1 - p).
    rest = _lower_sum(n - k - 1, n, qm, pm, round_floor)
    return mpf_sub(_ONE, rest, PRECISION, round_ceiling)


def _holds(k: int, n: int, p: float, delta: tuple) -> bool:
    return bool(mpf_le(binomial_cdf_upper(k, n, p), delta))


def _above(p: float, ulps: int) -> float:
    """A float at least ``ulps`` units in the last place above ``p`` (at most 1)."""
    return min(1.0, math.nextafter(p + (ulps - 1) * math.ulp(p), math.inf))


def beta_ppf(q: float, a: float, b: float) -> float:
    """``scipy.stats.beta.ppf(q, a, b)`` for ``0 < q < 1``, ``a, b > 0``: the ufunc it calls (the same float),
    without importing ``scipy.stats`` (0.4 s in every process); ``scipy.stats`` itself where that ufunc is not
    there (another scipy). Only a candidate: :func:`clopper_pearson_upper` checks it rigorously."""
    from scipy.special import _ufuncs

    f = getattr(_ufuncs, "_beta_ppf", None)
    if f is None:
        from scipy.stats import beta

        return float(beta.ppf(q, a, b))
    return float(f(q, a, b))


@lru_cache(maxsize=4096)
def clopper_pearson_upper(k: int, n: int, confidence: float) -> float:
    """The exact one-sided Clopper-Pearson upper bound on a probability, rounded up to a float.

    Parameters
    ----------
    k : int
        Observed events (violating runs), ``0 <= k <= n``.
    n : int
        Independent trials (runs), ``n >= 1``.
    confidence : float
        ``1 - delta``, in (0, 1).

    Returns
    -------
    float
        The smallest float found with ``P(Binomial(n, p) <= k) <= delta`` checked
        rigorously (so never below the exact bound ``Beta^{-1}(1 - delta; k + 1, n - k)``);
        1.0 when ``k = n``.

    Examples
    --------
    >>> round(clopper_pearson_upper(0, 20, 0.99), 6)  # 1 - 0.01 ** (1 / 20)
    0.205672
    """
    confidence = check_confidence(confidence)
    if isinstance(k, bool) or isinstance(n, bool) or int(k) != k or int(n) != n or n < 1 or not 0 <= k <= n:
        raise ValueError(f"clopper_pearson_upper: need integers 0 <= k <= n, n >= 1; got k = {k!r}, n = {n!r}")
    k, n = int(k), int(n)
    if k == n:
        return 1.0
    delta = mpf_sub(_ONE, from_float(confidence))  # exact
    p = float(beta_ppf(confidence, k + 1, n - k))
    if not math.isfinite(p) or p <= 0.0:
        p = math.ulp(0.0)
    p = min(p, 1.0)
    ulps = 1
    while not _holds(k, n, p, delta):
        p = _above(p, ulps)
        ulps *= 2
    return p


def statement(confidence: float, upper: float | None, violating: int | None, runs: int, controller: str,
              what: str = "violates this claim") -> str:
    """The bound in words: a statement about the sampled runs, not a worst case."""
    if upper is None:
        return f"no bound: the claim is not checked on any of the {runs} runs of {controller}"
    return (f"with confidence {format_percent(confidence)}, the probability that a run drawn from the sampled "
            f"distribution of initial states and noise {what} is at most {format_up(upper)} "
            f"({violating} of {runs} independent runs of {controller} did; exact one-sided Clopper-Pearson); "
            "not a worst-case statement")


def run_bound(violating: int | None, runs: int, confidence: float, controller: str,
              what: str = "violates this claim") -> dict:
    """``{runs, violating_runs, confidence, violation_probability_upper, statement}`` of ``violating`` of ``runs``.

    ``violating`` None: the event was never checked on these runs (no bound).
    """
    upper = None if violating is None or runs < 1 else clopper_pearson_upper(violating, runs, confidence)
    return {
        "runs": int(runs),
        "violating_runs": None if violating is None else int(violating),
        "confidence": float(confidence),
        "violation_probability_upper": upper,
        "statement": statement(confidence, upper, violating, runs, controller, what),
    }


def format_percent(confidence: float) -> str:
    """``0.99`` as ``99%``, ``0.999999`` as ``99.9999%``."""
    return f"{float(Decimal(repr(confidence)) * 100):.10g}%"


def format_up(x: float, digits: int = 4) -> str:
    """``x`` with ``digits`` significant digits, rounded up (a printed upper bound stays an upper bound)."""
    d = Context(prec=digits, rounding=ROUND_CEILING).plus(Decimal(x))
    return f"{d.normalize():g}"
