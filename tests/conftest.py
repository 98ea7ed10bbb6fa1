"""Shared fixtures: the paper's plant and small random plants."""

from __future__ import annotations

import contextlib
import os
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "deepmpc_verify" / "examples"
FIGURES_ENV = "DEEPMPC_FIGURES"


def pytest_configure(config):
    """Ctrl-C as a terminal delivers it, whatever started the tests.

    A shell without job control starts a background job (``cmd &``, ``nohup``)
    with SIGINT ignored, every subprocess inherits that (``SIG_IGN`` survives
    exec, and Python then installs no KeyboardInterrupt handler), and the tests
    that press Ctrl-C on the real CLI would see their certify ignore it and
    run to the end. The tests' own process takes Python's handler back, so the
    children start with SIGINT at its default, as in a terminal.
    """
    import signal

    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    # Figures are drawn in the report's own tests only (those use ``figures_drawn``): a job's figures cost
    # seconds, and every other test reads the JSON files, the report's text and the exit code.
    os.environ[FIGURES_ENV] = "0"


@contextlib.contextmanager
def figures_drawn():
    """``DEEPMPC_FIGURES=1`` inside (this process and the CLI processes it starts), the session's ``0`` after."""
    saved = os.environ.get(FIGURES_ENV)
    os.environ[FIGURES_ENV] = "1"
    try:
        yield
    finally:
        os.environ[FIGURES_ENV] = saved if saved is not None else "0"


@pytest.fixture(scope="module", autouse=True)
def _figures_of_the_module(request):
    """A module with ``DRAWS_FIGURES = True`` (the report's own tests) has its figures drawn, its module-scoped
    jobs included (an autouse fixture of a scope is set up before that scope's other fixtures)."""
    if getattr(request.module, "DRAWS_FIGURES", False):
        with figures_drawn():
            yield
    else:
        yield


@pytest.fixture
def figures_on():
    """Figures drawn for one test."""
    with figures_drawn():
        yield


@pytest.fixture(autouse=True)
def _mpmath_precision_stays_with_its_test():
    """mpmath's working precision is global: a test that sets it must not change it for the next test (which
    one runs next depends on the order and on the split over pytest-xdist workers)."""
    import mpmath

    prec = mpmath.mp.prec
    yield
    mpmath.mp.prec = prec


@pytest.fixture(autouse=True)
def _signal_dispositions_stay_with_their_test():
    """A test that leaves SIGINT or SIGTERM ignored would make every later subprocess of that worker ignore it too
    (``SIG_IGN`` is inherited across exec), and a Ctrl-C test of the real CLI then sees its certify run to the end."""
    import signal

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    ignored = _ignored_signals()
    yield
    changed = {s.name: signal.getsignal(s) for s, h in before.items() if signal.getsignal(s) is not h}
    now_ignored = _ignored_signals() - ignored  # set below Python (a C library's sigaction): getsignal cannot see it
    for s, h in before.items():
        signal.signal(s, h)
    assert not changed and not now_ignored, f"the test left signal handlers changed: {changed}, ignored: {now_ignored}"


def _ignored_signals() -> set:
    """The signal numbers this process ignores at the OS level (``SigIgn`` of /proc/self/status; empty elsewhere)."""
    try:
        with open("/proc/self/status") as fh:
            mask = int(next(line for line in fh if line.startswith("SigIgn:")).split()[1], 16)
    except (OSError, StopIteration, ValueError):
        return set()
    return {k + 1 for k in range(64) if mask >> k & 1}


def small_config(folder: Path, steps: int = 40, runs: int = 2, controllers=("deep",), name: str = "cfg.yaml") -> Path:
    """The shipped ``wing-rock-small`` shortened (``steps``, ``runs``, ``controllers``), written into ``folder``."""
    import yaml

    data = yaml.safe_load((EXAMPLES / "wing-rock-small.yaml").read_text())
    data["simulation"].update(steps=steps, controllers=list(controllers))
    data["monte_carlo"]["runs"] = runs
    path = Path(folder) / name
    path.write_text(yaml.safe_dump(data))
    return path


def exact_solve(M, rhs) -> list[list[Fraction]]:
    """``M^{-1} rhs`` in exact rationals by Gauss-Jordan elimination (``M`` square, ``rhs`` rows; entries anything
    ``Fraction`` takes exactly: ints, floats, Fractions)."""
    n = len(M)
    aug = [[Fraction(x) for x in M[i]] + [Fraction(x) for x in rhs[i]] for i in range(n)]
    for c in range(n):
        p = next(r for r in range(c, n) if aug[r][c] != 0)
        aug[c], aug[p] = aug[p], aug[c]
        piv = aug[c][c]
        aug[c] = [v / piv for v in aug[c]]
        for r in range(n):
            if r != c and aug[r][c] != 0:
                f = aug[r][c]
                aug[r] = [vr - f * vc for vr, vc in zip(aug[r], aug[c])]
    return [row[n:] for row in aug]


@pytest.fixture
def paper_plant():
    """Wing-rock prior of the paper's Section 4."""
    A = np.array([[1.0, 0.05], [0.0, 1.0]])
    B = np.array([[0.0], [0.05]])
    return A, B


def random_stabilisable(rng: np.random.Generator, d: int, m: int):
    """A random plant with a controllable pair (A, B), spectral radius near 1."""
    while True:
        A = rng.standard_normal((d, d))
        A = A / max(abs(np.linalg.eigvals(A))) * rng.uniform(0.8, 1.1)
        B = rng.standard_normal((d, m))
        C = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(d)])
        if np.linalg.matrix_rank(C) == d and np.linalg.cond(C) < 1e4:
            return A, B


@pytest.fixture
def wing_rock_path() -> Path:
    return EXAMPLES / "wing-rock.yaml"


def smallest_float_above(t: float, q: Fraction) -> bool:
    """``t`` is the smallest float ``>= q`` (exact Fractions): a bound rounded up, and as tight as a float can be."""
    import math

    return Fraction(t) >= q and Fraction(math.nextafter(t, -math.inf)) < q


def largest_float_below(t: float, q: Fraction) -> bool:
    """``t`` is the largest float ``<= q`` (exact Fractions)."""
    import math

    return Fraction(t) <= q and Fraction(math.nextafter(t, math.inf)) > q


def mp_matrix(M):
    """An mpmath matrix of the exact values of ``M`` (floats, Fractions or a ``certificates.verified.Dyadic``).

    Uses the caller's mpmath precision (the tests set 50 digits).
    """
    import mpmath as mp

    from certificates.verified import Dyadic

    if isinstance(M, Dyadic):
        M = M.to_fractions()
    M = np.atleast_2d(np.asarray(M, dtype=object))
    out = mp.matrix(M.shape[0], M.shape[1])
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            v = M[i, j]
            out[i, j] = mp.mpf(v.numerator) / v.denominator if isinstance(v, Fraction) else mp.mpf(float(v))
    return out


def mp_gradient_map(A, B, Q, Qf, N):
    """``G, H`` of ``grad_x V(x, u) = G x + H u`` (zero reference) written out in mpmath.

    ``V = sum_{i<N} x_i^T Q x_i + u_i^T R u_i + x_N^T Q_f x_N``, ``x_i = A^i x +
    sum_{j<i} A^(i-1-j) B u_j``: an independent summation over the prediction,
    not the condensation the code under test uses.
    """
    import mpmath as mp

    d, m = np.asarray(B).shape
    A_, B_ = mp_matrix(A), mp_matrix(B)
    Qs, Qfs = (mp_matrix(Q) + mp_matrix(Q).T) / 2, (mp_matrix(Qf) + mp_matrix(Qf).T) / 2
    pw = [mp.eye(d)]
    for _ in range(N):
        pw.append(A_ * pw[-1])
    G = 2 * Qs
    H = mp.zeros(d, N * m)
    for i in range(1, N + 1):
        Qi = Qfs if i == N else Qs
        G += 2 * pw[i].T * Qi * pw[i]
        for j in range(i):
            blk = 2 * pw[i].T * Qi * pw[i - 1 - j] * B_
            for r in range(d):
                for c in range(m):
                    H[r, j * m + c] += blk[r, c]
    return G, H
