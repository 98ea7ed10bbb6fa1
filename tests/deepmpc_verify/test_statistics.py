"""Statistical bounds for what is not proven: the Clopper-Pearson bound, the runs a claim counts, the certificate.

``clopper_pearson_upper`` is checked against an independent computation:
the binomial distribution function summed term by term in mpmath at 50
digits (``mp.binomial``, round to nearest), the bound found by bisection on
it (or, where bisection would be slow, by evaluating it at the result and
just below it). The result must never be below the exact bound and at most
``1e-12`` relative above it.
"""

from __future__ import annotations

import math

import mpmath as mp
import numpy as np
import pytest
import yaml

import deepmpc_verify
from deepmpc_verify import statistics
from deepmpc_verify.claims import Claim, verdict_statistics
from deepmpc_verify.statistics import clopper_pearson_upper, format_up, run_bound
from tests.conftest import EXAMPLES

DIGITS = 50
RTOL = 1e-12


def _cdf(k: int, n: int, p, digits: int = DIGITS) -> mp.mpf:
    """``P(Binomial(n, p) <= k)`` at ``digits`` digits, summed over the shorter tail.

    The terms by the ratio of consecutive terms, from ``q^n`` (or ``p^n`` for
    the upper tail), in mpmath's round-to-nearest arithmetic; checked against
    ``mp.binomial(n, i) p^i q^(n-i)`` in :func:`test_the_reference_cdf_is_the_binomial_sum`.
    """
    with mp.workdps(digits + 10):
        p = mp.mpf(p)
        q = 1 - p
        if k + 1 <= n - k:
            return +_tail(k, n, p, q)
        return +(1 - _tail(n - k - 1, n, q, p))


def _tail(k: int, n: int, p, q):
    """``sum_{i <= k} C(n, i) p^i q^(n-i)`` (caller's precision)."""
    if q == 0:
        return mp.mpf(1) if k >= n else mp.mpf(0)
    term = q**n
    terms = [term]
    ratio = p / q
    for i in range(k):
        term = term * ratio * (n - i) / (i + 1)
        terms.append(term)
    return mp.fsum(terms)


def _cdf_by_binomials(k: int, n: int, p) -> mp.mpf:
    with mp.workdps(DIGITS):
        p = mp.mpf(p)
        return mp.fsum(mp.binomial(n, i) * p**i * (1 - p) ** (n - i) for i in range(k + 1))


def _delta(confidence: float) -> mp.mpf:
    with mp.workdps(DIGITS):
        return 1 - mp.mpf(confidence)


def _exact_by_bisection(k: int, n: int, confidence: float) -> mp.mpf:
    """The ``p`` with ``P(Binomial(n, p) <= k) = delta``: bisection on ``[0, 1]`` to 25 digits (the upper end)."""
    delta = _delta(confidence)
    with mp.workdps(DIGITS):
        lo, hi = mp.mpf(0), mp.mpf(1)
        while hi - lo > hi * mp.mpf(10) ** -25:
            mid = (lo + hi) / 2
            if _cdf(k, n, mid) > delta:
                lo = mid
            else:
                hi = mid
        return hi


CASES = [(k, n, c) for c in (0.5, 0.9, 0.99, 0.999999)
         for k, n in ((0, 1), (1, 1), (0, 2), (1, 2), (0, 20), (1, 20), (3, 20), (10, 20), (19, 20), (20, 20),
                      (0, 100), (7, 100), (50, 100), (99, 100), (0, 1000), (3, 1000), (500, 1000), (998, 1000),
                      (0, 100000), (1, 100000), (10, 100000), (99990, 100000), (99999, 100000), (100000, 100000))]


def test_the_reference_cdf_is_the_binomial_sum():
    for k, n, p in ((0, 1, 0.3), (3, 20, 0.42), (10, 20, 0.5), (19, 20, 0.9), (7, 300, 0.01), (250, 300, 0.8)):
        with mp.workdps(DIGITS):
            assert abs(_cdf(k, n, p) - _cdf_by_binomials(k, n, p)) <= mp.mpf(10) ** -45


@pytest.mark.parametrize("k,n,confidence", CASES)
def test_clopper_pearson_is_sound_and_tight_against_bisection(k, n, confidence):
    got = clopper_pearson_upper(k, n, confidence)
    if k == n:
        assert got == 1.0
        return
    exact = _exact_by_bisection(k, n, confidence)
    with mp.workdps(DIGITS):
        assert _cdf(k, n, got) <= _delta(confidence), "below the exact bound: P(Bin(n, p) <= k) > delta there"
        assert mp.mpf(got) >= exact * (1 - mp.mpf(10) ** -24)
        assert (mp.mpf(got) - exact) / exact <= RTOL


@pytest.mark.parametrize("n", [1, 2, 5, 20, 137, 1000, 100000])
@pytest.mark.parametrize("confidence", [0.5, 0.9, 0.99, 0.999999])
def test_no_violation_is_the_closed_form_one_minus_delta_to_the_1_over_n(n, confidence):
    got = clopper_pearson_upper(0, n, confidence)
    with mp.workdps(DIGITS):
        exact = 1 - _delta(confidence) ** (mp.mpf(1) / n)
        assert mp.mpf(got) >= exact
        assert (mp.mpf(got) - exact) / exact <= RTOL


@pytest.mark.parametrize("confidence", [0.5, 0.9, 0.99, 0.999999, 1e-9, 1 - 2**-40])
def test_one_run_without_violation_is_the_confidence_itself(confidence):
    # P(Bin(1, p) <= 0) = 1 - p = delta exactly at p = 1 - delta = confidence (a float): nothing to round.
    assert clopper_pearson_upper(0, 1, confidence) == confidence


@pytest.mark.parametrize("k", [25000, 50000, 75000])
@pytest.mark.parametrize("confidence", [0.9, 0.999999])
def test_many_runs_with_many_violations(k, confidence):
    """n = 100000, k far from both ends: the bound at the result and 1e-12 below it (bisection would be slow)."""
    n = 100000
    got = clopper_pearson_upper(k, n, confidence)
    delta = _delta(confidence)
    with mp.workdps(DIGITS):
        assert _cdf(k, n, got) <= delta
        assert _cdf(k, n, mp.mpf(got) * (1 - mp.mpf(RTOL))) > delta


def test_a_low_float_candidate_is_stepped_up_until_it_is_sound(monkeypatch):
    """scipy's quantile (the candidate, ``statistics.beta_ppf``) made too small on purpose: the directed-rounding
    check moves it up to a sound value."""
    k, n, confidence = 3, 50, 0.99
    true = clopper_pearson_upper.__wrapped__(k, n, confidence)
    real_ppf = statistics.beta_ppf
    monkeypatch.setattr(statistics, "beta_ppf", lambda *a: real_ppf(*a) * (1 - 1e-9))
    got = clopper_pearson_upper.__wrapped__(k, n, confidence)
    with mp.workdps(DIGITS):
        assert _cdf(k, n, got) <= _delta(confidence)
    assert true <= got <= true * (1 + 1e-8)
    monkeypatch.setattr(statistics, "beta_ppf", lambda *a: 0.0)
    assert clopper_pearson_upper.__wrapped__(k, n, confidence) >= true


def test_binomial_cdf_upper_bounds_the_exact_value():
    for k, n, p in ((0, 10, 0.3), (4, 10, 0.3), (9, 10, 0.3), (3, 1000, 0.001), (600, 1000, 0.55)):
        sign, man, exp, _ = statistics.binomial_cdf_upper(k, n, p)
        with mp.workdps(120):
            bound = mp.mpf(man) * mp.mpf(2) ** exp
            exact = _cdf(k, n, p, 120)
            assert sign == 0 and exact * (1 - mp.mpf(10) ** -110) <= bound <= exact * (1 + mp.mpf(10) ** -65)


@pytest.mark.parametrize("args", [(-1, 5, 0.9), (6, 5, 0.9), (0, 0, 0.9), (1.5, 5, 0.9), (True, 5, 0.9),
                                  (0, 5, 0.0), (0, 5, 1.0), (0, 5, float("nan")), (0, 5, 1.5), (0, 5, -0.1)])
def test_bad_arguments_are_value_errors(args):
    with pytest.raises(ValueError):
        clopper_pearson_upper(*args)


def test_printed_bounds_are_rounded_up():
    for x in (0.205672, 0.9, 1 / 3, 3.3e-9, 0.99999999, 1.0):
        shown = float(format_up(x))
        assert shown >= x and shown <= x * (1 + 1e-3)
    entry = run_bound(0, 20, 0.99, "deep")
    assert entry["statement"].startswith("with confidence 99%, the probability that a run drawn from the sampled "
                                         "distribution of initial states and noise violates this claim is at most 0.2057")
    assert entry["statement"].endswith("not a worst-case statement")
    assert math.isclose(entry["violation_probability_upper"], 1 - 0.01 ** (1 / 20), rel_tol=1e-12)
    none = run_bound(None, 20, 0.99, "tube")
    assert none["violating_runs"] is None and none["violation_probability_upper"] is None
    assert "not checked" in none["statement"]


# --------------------------------------------------------------------------- the runs a claim counts


def _claim(holds: bool = True) -> Claim:
    return Claim("c", "x <= 1", [("a premise", holds)], ["a step premise"])


def test_claim_counts_the_runs_it_is_violated_in():
    claim = _claim()
    violating = {2, 5, 7}
    for run in range(10):
        slack = np.full(30, 0.5)
        if run in violating:
            slack[[3, 4, 20]] = -1.0  # three violated steps in one run still make one violating run
        certified_at = np.arange(30) >= 10  # the first steps are not certified (a step premise fails there)
        claim.add("deep", run, np.arange(30), slack, 1e-9, certified_at)
    claim.add("deep", 5, np.arange(2), [0.1, -2.0], 1e-9)  # a second call for run 5 counts once
    claim.add("tube", 0, np.arange(3), [0.1, 0.2, 0.3], 1e-9, False)
    assert claim.violating_run_count("deep") == 3 and claim.run_count("deep") == 10
    assert claim.defect  # step 20 is certified and violated
    d = claim.to_dict(0.99, "deep")
    st = d["statistical"]
    assert st["runs"] == 10 and st["violating_runs"] == 3 and st["confidence"] == 0.99
    assert st["violation_probability_upper"] == clopper_pearson_upper(3, 10, 0.99)
    assert st["runs_not_all_certified"] == 10
    assert d["per_controller"]["deep"]["statistical"] == st
    assert d["per_controller"]["tube"]["statistical"]["violating_runs"] == 0
    assert d["per_controller"]["tube"]["statistical"]["runs"] == 1


def test_runs_where_the_claim_never_applies_count_as_runs_without_violation():
    claim = _claim()
    claim.note_runs("deep", 8)
    claim.add("deep", 0, [], [], 1e-9, False)
    claim.add("deep", 1, [0, 1], [-1.0, 1.0], 1e-9, False)
    st = claim.to_dict(0.9, "deep")["statistical"]
    assert st["runs"] == 8 and st["violating_runs"] == 1
    # Never checked on any run of shallow: no bound, and the statement says so.
    st = claim.statistical("shallow", 0.9)
    assert st["violating_runs"] is None and st["violation_probability_upper"] is None


def test_a_claim_proven_at_every_step_has_no_statistical_bound():
    claim = _claim()
    for run in range(4):
        claim.add("deep", run, np.arange(5), np.ones(5), 1e-9)
    assert not claim.needs_statistics
    assert "statistical" not in claim.to_dict(0.99, "deep")
    unproven = _claim(holds=False)
    unproven.add("deep", 0, np.arange(5), np.ones(5), 1e-9)
    assert unproven.needs_statistics and unproven.to_dict(0.99, "deep")["statistical"]["violating_runs"] == 0
    assert "statistical" not in unproven.to_dict()  # without a confidence: the claim as before


def test_a_verdict_that_is_not_certified_gets_the_bound_of_its_claims():
    claims = {n: _claim(holds=False) for n in ("x_in_X", "proposition1_i", "proposition1_ii")}
    bad = {"x_in_X": {1}, "proposition1_i": {1, 3}, "proposition1_ii": set()}
    for name, claim in claims.items():
        claim.note_runs("deep", 6)
        for run in range(6):
            claim.add("deep", run, [0], [-1.0 if run in bad[name] else 1.0], 1e-9)
    cert = {"controller": "deep", "conditions": {"proposition1": {"verdict": "inconclusive"}}}
    st = verdict_statistics(cert, claims, 0.99)["proposition1"]
    assert st["runs"] == 6 and st["violating_runs"] == 2
    assert st["violation_probability_upper"] == clopper_pearson_upper(2, 6, 0.99)
    assert st["claims"] == ["x_in_X", "proposition1_i", "proposition1_ii"]
    cert["conditions"]["proposition1"]["verdict"] = "certified"
    assert verdict_statistics(cert, claims, 0.99) == {}


# --------------------------------------------------------------------------- the certificate


def _paper_config(steps: int = 90) -> dict:
    cfg = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    cfg["simulation"]["steps"] = steps
    return cfg


@pytest.fixture(scope="module")
def paper_cert():
    """The paper's design (not certified: its claims are only observed), 3 short runs."""
    return deepmpc_verify.certify(_paper_config(), runs=3, workers=1, confidence=0.9)


def test_every_claim_that_is_not_proven_gets_a_bound_over_the_runs(paper_cert):
    data = paper_cert.data
    assert data["simulation"]["statistics"]["confidence"] == 0.9
    ctrl = data["controller"]
    claims = data["simulation"]["claims"]
    uncertified = [n for n, c in claims.items() if not c["certified"] or c["certified_steps"] < c["checked"]]
    assert any(not claims[n]["certified"] for n in uncertified), "the paper's design has claims whose premises fail"
    for name, c in claims.items():
        if name not in uncertified:
            assert "statistical" not in c, name
            continue
        st = c["statistical"]
        assert st["runs"] == 3 and st["confidence"] == 0.9, name
        if ctrl in c["per_controller"]:
            k = c["per_controller"][ctrl]["violating_runs"]
            assert st["violating_runs"] == k and st["violation_probability_upper"] == clopper_pearson_upper(k, 3, 0.9)
            assert "with confidence 90%" in st["statement"] and "not a worst-case statement" in st["statement"]
        else:
            assert st["violation_probability_upper"] is None, name
        for pc in c["per_controller"].values():
            assert pc["statistical"]["runs"] == 3
    p1 = data["simulation"]["verdict_statistics"]["proposition1"]
    assert data["conditions"]["proposition1"]["verdict"] != "certified" and p1["runs"] == 3


def test_the_report_lists_the_bounds_and_the_requirement(paper_cert, tmp_path):
    deepmpc_verify.report(paper_cert, tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "## Required for exit 0" in md and "`--require safety`" in md and "**not met** (exit 1)" in md
    table = md.split("## Statistical bounds (not proven)", 1)[1].split("\n## ", 1)[0]
    assert "| x_in_X | deep | 3 |" in table and "90%" in table
    assert "Statistical bounds (not proven)" in (tmp_path / "report.html").read_text()


def test_the_quantile_candidates_are_scipy_stats_own_floats_and_no_process_imports_scipy_stats():
    """``beta_ppf`` and the Student-t quantile of ``ablation.mean_ci`` give scipy.stats' floats bit for bit (over
    the k, n, confidences and sample sizes the tool meets), and a certify process never imports scipy.stats."""
    import subprocess
    import sys

    from scipy import stats

    from deepmpc_verify.ablation import mean_ci

    for n in (1, 2, 3, 20, 99, 1000, 100_000):
        for k in sorted({0, 1, n // 3, n - 1}):
            if 0 <= k < n:
                for c in (0.5, 0.9, 0.95, 0.99, 0.999999):
                    assert statistics.beta_ppf(c, k + 1, n - k) == float(stats.beta.ppf(c, k + 1, n - k)), (k, n, c)
    rng = np.random.default_rng(3)
    for n in (2, 3, 7, 50, 1000):
        v = rng.standard_normal(n)
        for level in (0.9, 0.95, 0.99):
            sd = float(v.std(ddof=1))
            half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * sd / np.sqrt(n)
            assert mean_ci(v, level)["ci"] == [float(v.mean()) - half, float(v.mean()) + half]
    code = ("import sys; from tests.conftest import small_config; from pathlib import Path; import deepmpc_verify;"
            f"deepmpc_verify.certify(small_config(Path(sys.argv[1]), steps=20, runs=2), out=sys.argv[1] + '/out', "
            "workers=1); assert 'scipy.stats' not in sys.modules, 'scipy.stats imported'")
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([sys.executable, "-c", code, tmp], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
