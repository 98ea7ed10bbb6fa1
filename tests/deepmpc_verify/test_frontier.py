"""The certification frontier (deepmpc_verify/frontier.py) and the scale it searches (``uncertainty.scale``).

- the scale's semantics: the simulated h, W_bar in the design and the adaptive law, the sound bound of sup|h|;
- the search on a fake evaluator with a known threshold (brackets contain it, the grid, non-monotone flags);
- frontier() end to end with an injected evaluator (frontier.json, frontier.png, the sensitivity table);
- a real frontier of a tiny linear design, checked by proving at 0.9 s and 1.1 s.
"""

from __future__ import annotations

import copy
import json
import math
import re

import numpy as np
import pytest
import yaml

from certificates.rounding import mul_up
from controller.uncertainty import ScaledUncertainty
from deepmpc_verify import frontier as fr
from deepmpc_verify.build import make_controller, make_uncertainty, run_seeds
from deepmpc_verify.config import (
    Config,
    ConfigError,
    Design,
    config_sha256,
    config_text,
    load_config,
)
from deepmpc_verify.montecarlo import Task, run_task
from deepmpc_verify.pipeline import Reporter, design, prove
from tests.conftest import EXAMPLES

#: A small linear 2-state design: one controller, a 3-neuron network, short horizons (a proof takes ~1 s).
TINY = {
    "name": "tiny double integrator (frontier tests)",
    "seed": 0,
    "system": {"dt": 0.1, "states": ["p", "v"], "inputs": ["u"], "A": [[1, 0.1], [0, 1]], "B": [[0.005], [0.1]]},
    "constraints": {"x_min": [-1, -1], "x_max": [1, 1], "u_max": 1},
    "uncertainty": {"bound": "auto",
                    "model": {"kind": "expression", "h": ["0.05*sin(p) + 0.02*v"], "noise_bound": 0.01}},
    "mpc": {"horizon": 5, "Q": [1, 1], "R": [1], "governor": {"horizon": 30}},
    "adaptive": {"theta": 0.5, "W_bar": [0.05]},
    "network": {"layers": [2, 3], "activations": ["tanh"], "shallow_layers": [2, 3]},
    "simulation": {"x0": [0.1, 0], "steps": 50, "controllers": ["deep"]},
    "monte_carlo": {"runs": 2},
}


def _paper() -> dict:
    return yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())


def _scaled(data: dict, scale: float, **uncertainty) -> Config:
    data = copy.deepcopy(data)
    data["uncertainty"].update(uncertainty)
    data["uncertainty"]["scale"] = scale
    return load_config(data)


MODELS = {"expression": lambda: TINY, "wing_rock_paper": _paper}


# --------------------------------------------------------------------------- the scale's semantics


@pytest.mark.parametrize("kind", MODELS)
def test_the_simulated_h_at_scale_s_is_s_times_h_with_the_same_seed(kind):
    data, s = MODELS[kind](), 0.37
    one, scaled = load_config(data), _scaled(data, s)
    assert scaled.uncertainty.model.kind == kind
    h1, hs = make_uncertainty(one, Design(one)), make_uncertainty(scaled, Design(scaled))
    assert isinstance(hs, ScaledUncertainty) and not isinstance(h1, ScaledUncertainty)
    h1.reset(np.random.default_rng(5), 120)
    hs.reset(np.random.default_rng(5), 120)
    dz = Design(one)
    xs = np.random.default_rng(1).uniform(dz.x_min, dz.x_max, (120, dz.d))
    noise = []
    for t, x in enumerate(xs):
        np.testing.assert_array_equal(hs(t, x), s * h1(t, x))
        np.testing.assert_array_equal(hs.deterministic(t, x), s * h1.deterministic(t, x))
        noise.append(hs(t, x) - hs.deterministic(t, x))
    noise = np.abs(np.concatenate(noise))
    bound = one.uncertainty.model.noise_bound
    assert 0 < noise.max() <= s * bound * (1 + 1e-12)  # the noise is scaled too, and its bound with it
    assert Design(scaled).noise_bound == pytest.approx(s * bound)


@pytest.mark.parametrize("kind", MODELS)
def test_a_closed_loop_run_at_scale_s_sees_s_times_the_unscaled_h(kind):
    data, s = MODELS[kind](), 0.6
    scaled = _scaled(data, s)
    name = "deep" if kind == "expression" else "tube"
    traj = run_task(config_text(scaled), (name,), Task(name, 0))
    one = load_config(data)
    inner = make_uncertainty(one, Design(one))
    inner.reset(np.random.default_rng(run_seeds(scaled.seed, 0)["noise"]), len(traj.h))
    expected = np.array([s * inner(t, traj.x[t]) for t in range(len(traj.h))])
    np.testing.assert_array_equal(traj.h, expected)


def test_W_bar_is_scaled_in_the_design_and_the_adaptive_law():
    s = 0.5
    base, half = design(load_config(TINY)), design(_scaled(TINY, s))
    assert half.dz.W_bar == pytest.approx(s * base.dz.W_bar)
    b1, bs = base.ingredients["deep"].bounds, half.ingredients["deep"].bounds
    assert bs.ua_max_i == pytest.approx(s * b1.ua_max_i)
    assert bs.ua_max_i[0] >= s * 0.05 * bs.sigma  # rounded up
    np.testing.assert_allclose(half.ingredients["deep"].u_prime, 1.0 - bs.ua_max_i, rtol=1e-12)
    law = make_controller(half, "deep", 0).learning.adaptive
    assert law.W_bar == pytest.approx([s * 0.05])


@pytest.mark.parametrize("kind", MODELS)
def test_the_sound_bound_of_sup_h_at_scale_s_is_the_unscaled_one_times_s_rounded_up(kind):
    data, s = MODELS[kind](), 0.3
    plan1, plans = design(load_config(data), ["tube"]), design(_scaled(data, s), ["tube"])
    h1, hs = plan1.h_bound, plans.h_bound
    for i in range(len(h1.sound)):
        assert hs.sound[i] == mul_up(s, float(h1.sound[i])) >= s * h1.sound[i]
        assert hs.sound[i] >= s * h1.empirical[i]
        assert hs.empirical[i] == s * h1.empirical[i]
    assert "scaled by uncertainty.scale = 0.3" in hs.method and "rounded up" in hs.method
    # A direct check on samples of s h: never above the sound side.
    cfg = _scaled(data, s)
    dz = Design(cfg)
    h = make_uncertainty(cfg, dz)
    xs = np.random.default_rng(2).uniform(dz.x_min, dz.x_max, (2000, dz.d))
    sampled = max(float(np.abs(h.deterministic(0, x)).max()) for x in xs) + dz.noise_bound
    assert sampled <= hs.sound.max()


def test_a_stated_bound_is_scaled_and_stays_an_assumption():
    plan = design(_scaled(TINY, 2.0, bound=0.3), ["tube"])
    assert plan.h_bound.assumed
    assert plan.h_bound.sound[0] == mul_up(2.0, 0.3)
    assert "assumed" in plan.h_bound.method and "scaled" in plan.h_bound.method


def test_scale_1_leaves_the_model_unwrapped_and_the_bounds_unchanged():
    plain, written = load_config(TINY), _scaled(TINY, 1)
    assert not isinstance(make_uncertainty(written, Design(written)), ScaledUncertainty)
    a, b = design(plain, ["tube"]).h_bound, design(written, ["tube"]).h_bound
    assert a.to_dict() == b.to_dict()
    assert config_sha256(plain) != config_sha256(written)  # written, the key is part of the config


# --------------------------------------------------------------------------- the search, on a fake evaluator


def _fake(threshold: float, margins: bool = True, hole: tuple[float, float] | None = None,
          fail_above: float | None = None, name: str = "a", others: dict | None = None, shape=None):
    """Certified iff ``s <= threshold`` (and not inside ``hole``); margin ``threshold - s`` (or ``shape(s)``) or None."""
    def verdict(t, s, h, f=None):
        ok = s <= t and not (h is not None and h[0] < s < h[1])
        return {"verdict": "certified" if ok else "refuted", "margin": (f or (lambda x: t - x))(s) if margins else None}

    def evaluate(s: float) -> fr.Evaluation:
        if fail_above is not None and s > fail_above:
            return fr.Evaluation(s, {}, failure="U' is empty")
        conds = {name: verdict(threshold, s, hole, shape)}
        for n, t in (others or {}).items():
            conds[n] = verdict(t, s, None)
        return fr.Evaluation(s, conds)
    return evaluate


LOW, HIGH = 2.0 ** -14, 2.0 ** 4


def _ends_are_evaluated(f: fr.Frontier, evs: list[fr.Evaluation]) -> None:
    """The bracket's ends are evaluations: certified at ``lo``, not certified at ``hi`` (never an extrapolation)."""
    at = {e.scale: e for e in evs}
    if f.lo is not None:
        assert at[f.lo].certified(f.name) is True
    if f.hi is not None:
        assert at[f.hi].certified(f.name) is False


@pytest.mark.parametrize("rel_tol", [1e-2, 1e-3])
@pytest.mark.parametrize("margins", [True, False], ids=["margins", "verdicts-only"])
@pytest.mark.parametrize("threshold", [1.0, 0.3, 0.0123, 3.7, 2.0 ** -10 * 1.5, 15.9])
def test_the_bracket_contains_the_threshold(threshold, margins, rel_tol):
    fronts, evs = fr.find_frontiers(_fake(threshold, margins), ["a"], rel_tol=rel_tol)
    f = fronts["a"]
    assert f.present and f.non_monotone == []
    assert f.lo <= threshold < f.hi
    assert f.hi / f.lo <= 1 + rel_tol
    _ends_are_evaluated(f, evs)
    scales = [e.scale for e in evs]
    assert scales == sorted(scales) and {1.0, 0.5} <= set(scales)
    assert all(LOW <= s <= HIGH for s in scales)
    if margins:
        # A linear margin: the seeds give its root, a pair either side of it (or one point) closes the bracket.
        assert len(evs) <= 5
        return
    # Verdicts only: steps by 2 from the seeds (the powers of two evaluated are contiguous), then bisection on
    # log s: at most ceil(log2(log 2 / log(1 + rel_tol))) points inside the first bracket.
    ks = sorted(round(math.log2(s)) for s in scales if math.log2(s) == round(math.log2(s)))
    assert ks == list(range(ks[0], ks[-1] + 1)) and ks[0] <= -1 <= 0 <= ks[-1]
    assert 2.0 ** ks[0] <= threshold <= 2.0 ** ks[-1]
    assert len(evs) - len(ks) <= math.ceil(math.log2(math.log(2) / math.log(1 + rel_tol)))


def test_a_linear_margin_is_closed_to_0_1_percent_in_one_root_step():
    rounds = []

    def evaluate(s):
        rounds.append(s)
        return _fake(0.0123)(s)
    fronts, evs = fr.find_frontiers(evaluate, ["a"], rel_tol=1e-3)
    f = fronts["a"]
    assert f.lo <= 0.0123 < f.hi <= f.lo * 1.001
    # s = 1 and 1/2, then the root of their secant (exact for a linear margin) closed by one point above it.
    assert len(evs) == 4 and evs[0].scale == pytest.approx(0.0123)


def test_a_search_stops_as_soon_as_every_status_is_known():
    _, evs = fr.find_frontiers(_fake(0.3, margins=False), ["a"])
    assert min(e.scale for e in evs) == 0.25 and max(e.scale for e in evs) == 1.0
    _, evs = fr.find_frontiers(_fake(0.3), ["a"])
    assert len(evs) <= 4 and max(e.scale for e in evs) == 1.0


@pytest.mark.parametrize("margins", [True, False], ids=["margins", "verdicts-only"])
def test_a_threshold_beyond_the_range_is_an_open_bracket(margins):
    low = fr.find_frontiers(_fake(1e-6, margins), ["a"])[0]["a"]
    assert (low.lo, low.hi) == (None, LOW)
    high = fr.find_frontiers(_fake(100.0, margins), ["a"])[0]["a"]
    assert (high.lo, high.hi) == (HIGH, None)


def test_several_conditions_share_the_evaluations():
    fronts, evs = fr.find_frontiers(_fake(0.3, others={"b": 0.05, "c": 2.5}), ["a", "b", "c"])
    for n, t in (("a", 0.3), ("b", 0.05), ("c", 2.5)):
        assert fronts[n].lo <= t < fronts[n].hi and fronts[n].hi / fronts[n].lo <= 1.001
        _ends_are_evaluated(fronts[n], evs)
    assert len(evs) <= 2 + 3 * 3


@pytest.mark.parametrize("shape", ["cubic", "tanh", "step", "jump", "flat"])
def test_root_steps_are_safeguarded_for_nonlinear_margins(shape):
    """Margins far from linear, or jumping (the paper's Proposition 1 margin jumps by 3e-6 near s = 0.0091):
    the bracket still closes on a change of verdict, never taking more than about three times plain bisection."""
    t = 0.4137
    f = {"cubic": lambda s: (t - s) ** 3, "tanh": lambda s: math.tanh(80 * (t - s)),
         "step": lambda s: 1.0 if s <= t else -1e-9,
         "jump": lambda s: 0.043 * (t - s) + (3e-3 if s > 1.004 * t else 0.0) - (0.0 if s <= t else 1e-12),
         "flat": lambda s: 1e-3 if s <= t else -1e-3}[shape]
    fronts, evs = fr.find_frontiers(_fake(t, shape=f), ["a"], rel_tol=1e-3)
    a = fronts["a"]
    assert a.lo <= t < a.hi <= a.lo * 1.001
    _ends_are_evaluated(a, evs)
    plain = math.ceil(math.log2(math.log(2) / math.log(1.001)))  # bisection inside one step of the grid
    assert len(evs) <= 2 + 3 * (plain + 2)


def test_a_failed_design_is_not_certified_for_any_condition():
    fronts, evs = fr.find_frontiers(_fake(3.0, fail_above=1.5), ["a"])
    assert fronts["a"].lo <= 1.5 < fronts["a"].hi
    failed = [e for e in evs if e.failure]
    assert failed and all(e.certified("a") is False for e in failed)
    assert failed[0].to_dict(["a"])["conditions"]["a"] == {"verdict": fr.DESIGN_FAILED, "margin": None}


def test_a_condition_absent_from_the_certificate_is_skipped():
    fronts, _ = fr.find_frontiers(_fake(0.3), ["a", "missing"])
    assert not fronts["missing"].present and fronts["a"].present


def test_a_non_monotone_verdict_is_flagged_and_the_frontier_is_conservative():
    # "a" fails at 0.25 (a hole) yet holds at 0.5; "b" walks down past the hole (verdicts only: steps by 2).
    fronts, evs = fr.find_frontiers(_fake(0.6, margins=False, hole=(0.2, 0.3), others={"b": 0.1}), ["a", "b"])
    a = fronts["a"]
    assert 0.25 in {e.scale for e in evs}
    assert a.lo <= 0.2 < a.hi <= 0.25  # the first failure from below: the hole's edge, not 0.6
    assert 0.5 in a.non_monotone


def test_a_prior_slope_closes_a_moved_frontier_from_one_point():
    """The sensitivity's searches: from the base frontier (one point) and the base slope, a frontier moved by
    10 % is closed to 5 % by the seed and at most two more points."""
    base_slope = -1.0
    for moved in (0.9, 1.04, 1.1, 1.3):
        t = 0.47 * moved
        fronts, evs = fr.find_frontiers(_fake(t, shape=lambda s, t=t: 1.05 * (t - s)), ["a"], seeds=(0.47,),
                                        rel_tol=0.05, factor=1.25, slopes={"a": base_slope})
        assert fronts["a"].lo <= t < fronts["a"].hi <= fronts["a"].lo * 1.05
        assert len(evs) <= 3, (moved, [e.scale for e in evs])


# --------------------------------------------------------------------------- frontier() with an injected evaluator


def fake_evaluator(config: Config, scale: float, names) -> fr.Evaluation:
    """Thresholds that move with the knobs: proposition1 with u_max, direct_invariance with 1/W_bar; no tightening."""
    u_max = float(np.max(config.constraints.u_max))
    W_bar = float(np.max(config.adaptive.W_bar))
    thresholds = {"proposition1": 0.3 * u_max / (math.pi / 4), "direct_invariance": 0.47 * 0.25 / W_bar}
    conds = {n: {"verdict": "certified" if scale <= t else "refuted", "margin": t - scale}
             for n, t in thresholds.items() if n in names}
    return fr.Evaluation(scale, conds)


class Notes(Reporter):
    def __init__(self):
        self.lines = []

    def note(self, text):
        self.lines.append(text)


def test_frontier_json_png_and_the_sensitivity_table(tmp_path):
    notes = Notes()
    path = EXAMPLES / "wing-rock.yaml"
    res = fr.frontier(path, out=tmp_path, reporter=notes, evaluator=fake_evaluator)
    assert res["schema"] == "deepmpc-verify/frontier/v1"
    assert res["config_sha256"] == config_sha256(load_config(path))
    assert "W_bar" in res["scale"]["meaning"] and "noise" in res["scale"]["meaning"]
    conds = res["scale"]["conditions"]
    p1, di = conds["proposition1"], conds["direct_invariance"]
    assert p1["bracket"][0] <= 0.3 < p1["bracket"][1] and p1["largest_certified"] == p1["bracket"][0]
    assert di["bracket"][0] <= 0.47 < di["bracket"][1]
    assert p1["verdict_at_1"] == "refuted" and p1["margin_at_1"] == pytest.approx(-0.7)
    assert conds["tightening"]["skipped"] == "not in this certificate"
    assert all(e["conditions"].keys() <= set(fr.CONDITIONS) for e in res["evaluations"])
    # The thresholds 0.47 and 0.3 themselves are certified (rounded down, by at most the last digit's unit).
    assert re.match(r"this design is certified up to (46\.9|47\.0) % of its disturbance by the direct route",
                    res["headline"])
    assert re.search(r"up to (29\.9|30\.0) % by the paper's chain \(Proposition 1\)", res["headline"])
    table = res["sensitivity"]["knobs"]
    assert table["constraints.u_max"]["proposition1"]["ratio"] == pytest.approx(1.1, rel=0.06)
    assert table["adaptive.W_bar"]["direct_invariance"]["ratio"] == pytest.approx(1 / 0.9, rel=0.06)
    assert table["mpc.R"]["proposition1"]["ratio"] == pytest.approx(1.0, rel=0.06)
    most = res["sensitivity"]["most_sensitive"]
    assert most["proposition1"]["knob"] == "constraints.u_max"
    assert most["direct_invariance"]["knob"] == "adaptive.W_bar"
    saved = json.loads((tmp_path / "frontier.json").read_text())
    assert saved["scale"]["conditions"]["proposition1"]["bracket"] == p1["bracket"]
    assert (tmp_path / "frontier.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    per_evaluation = [n for n in notes.lines if n.startswith("frontier [")]
    assert len(per_evaluation) == res["timings"]["evaluations"]


def test_frontier_without_sensitivity_writes_nothing_without_out(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = fr.frontier(TINY, sensitivity=False, evaluator=fake_evaluator)
    assert res["sensitivity"] is None
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kwargs,fragment", [
    ({"workers": 0}, "workers: must be a positive integer"),
    ({"rel_tol": 2.0}, "rel_tol: must lie in (0, 1)"),
    ({"sensitivity_tol": 0}, "sensitivity_tol: must lie in (0, 1)"),
    ({"conditions": "proposition1"}, "conditions: expected a non-empty list"),
    ({"conditions": []}, "conditions: expected a non-empty list"),
])
def test_bad_arguments_are_one_line_config_errors(kwargs, fragment, tmp_path):
    with pytest.raises(ConfigError, match=None) as exc:
        fr.frontier(TINY, out=tmp_path / "out", evaluator=fake_evaluator, **kwargs)
    assert fragment in str(exc.value)
    assert not (tmp_path / "out").exists()


def test_a_bad_config_is_a_config_error():
    bad = copy.deepcopy(TINY)
    bad["uncertainty"]["scale"] = -1
    with pytest.raises(ConfigError, match="uncertainty.scale: must satisfy 0 < scale"):
        fr.frontier(bad, evaluator=fake_evaluator)


def test_scaled_config_writes_the_key_and_refuses_what_the_config_would():
    cfg = load_config(TINY)
    half = fr.scaled_config(cfg, 0.5)
    assert half.uncertainty.scale == 0.5 and "scale: 0.5" in config_text(half)
    with pytest.raises(ConfigError, match="uncertainty.scale"):
        fr.scaled_config(cfg, 2e6)


def test_a_pool_of_workers_writes_the_same_frontier_json(tmp_path):
    one = fr.frontier(EXAMPLES / "wing-rock.yaml", out=tmp_path / "one", evaluator=fake_evaluator)
    two = fr.frontier(EXAMPLES / "wing-rock.yaml", out=tmp_path / "two", evaluator=fake_evaluator, workers=2)
    assert (tmp_path / "one" / "frontier.json").read_bytes() == (tmp_path / "two" / "frontier.json").read_bytes()
    assert one["timings"]["evaluations"] == two["timings"]["evaluations"]


# --------------------------------------------------------------------------- a real frontier

REAL = ("proposition1", "direct_invariance")


def test_a_real_frontier_is_proven_at_its_ends(tmp_path):
    """TINY at the default tolerance (0.1 %), without the sensitivity study: an independent check by certify's
    design and proof (no memo, a fresh config with uncertainty.scale written) at ``largest_certified`` certifies
    the condition, with the margin frontier.json recorded, and at the bracket's upper end does not (nor 10 %
    above; 10 % below it does). The slow test below adds 2 workers, a knob and the old search."""
    one = fr.frontier(TINY, out=tmp_path / "one", conditions=REAL, sensitivity=False)
    _proven_at_its_ends(one)


def _proven_at_its_ends(one: dict) -> None:
    cfg = load_config(TINY)
    for n in REAL:
        c = one["scale"]["conditions"][n]
        lo, hi = c["bracket"]
        assert lo is not None and hi is not None and c["largest_certified"] == lo, c
        assert hi / lo <= 1.001
        recorded = {e["scale"]: e["conditions"][n] for e in one["evaluations"]}
        for s, certified in ((lo, True), (hi, False)):
            text = config_text(fr.scaled_config(cfg, s))
            assert f"scale: {s!r}" in text
            fr._forget_governor_problems()  # as in a new process (see the test below)
            proof = prove(design(yaml.safe_load(text)))
            assert (proof.data["conditions"][n]["verdict"] == "certified") is certified, (n, s)
            assert proof.data["conditions"][n]["margin"] == recorded[s]["margin"]
        # Around it, as far as the verdict is monotone there: 10 % below certified, 10 % above not.
        assert fr.evaluate_scale(cfg, 0.9 * lo, [n]).certified(n)
        assert not fr.evaluate_scale(cfg, 1.1 * lo, [n]).certified(n)


@pytest.mark.slow
def test_a_real_frontier_is_the_same_with_1_and_2_workers_and_within_the_old_search(tmp_path):
    """TINY with one knob of the sensitivity study:

    - ``frontier.json`` is the same byte for byte with 1 and 2 workers (the fake evaluator's pool test above is
      the fast representative), and proven at its ends as above;
    - the knob's bracket is within 5 % and its ratio the one of the brackets' lower ends;
    - the old search (steps by 2 from s = 1, then bisection on log s to 1 %) brackets the same frontier.
    """
    one = fr.frontier(TINY, out=tmp_path / "one", conditions=REAL, knobs=fr.KNOBS[:1])
    two = fr.frontier(TINY, out=tmp_path / "two", conditions=REAL, knobs=fr.KNOBS[:1], workers=2)
    assert (tmp_path / "one" / "frontier.json").read_bytes() == (tmp_path / "two" / "frontier.json").read_bytes()
    assert one["timings"]["evaluations"] == two["timings"]["evaluations"]
    _proven_at_its_ends(one)
    cfg = load_config(TINY)
    knob = one["sensitivity"]["knobs"]["constraints.u_max"]
    for n in REAL:
        lo, hi = knob[n]["bracket"]
        assert lo is not None and hi / lo <= 1.05 and knob[n]["ratio"] == lo / one["scale"]["conditions"][n]["bracket"][0]
    old, _ = fr.find_frontiers(lambda s: fr.evaluate_scale(cfg, s, REAL), REAL, seeds=(1.0,), interpolate=False,
                               rel_tol=1e-2)
    for n in REAL:
        lo, hi = one["scale"]["conditions"][n]["bracket"]
        assert old[n].lo <= lo < old[n].hi or old[n].lo < hi <= old[n].hi, (n, (lo, hi), (old[n].lo, old[n].hi))


def test_an_evaluation_does_not_depend_on_what_the_process_evaluated_before():
    """The governor keeps its compiled problem per process and cvxpy warm-starts its solver from the last solve:
    an evaluation must not see that (frontier.json would depend on which worker evaluated what)."""
    cfg = load_config(TINY)
    first = fr.evaluate_scale(cfg, 0.8).to_dict(REAL)
    fr.evaluate_scale(cfg, 2.5)
    fr.evaluate_scale(fr._perturbed(cfg, fr.KNOBS[2])[0], 0.3)
    assert fr.evaluate_scale(cfg, 0.8).to_dict(REAL) == first


def test_the_memo_gives_the_proof_recomputed():
    """The scale-independent proofs reused (certificates.memo) are the numbers a fresh proof computes: the whole
    certificate is the same, at a scale and at another."""
    from certificates.memo import memoizing, stats

    cfg = load_config(TINY)
    def proved(s):
        fr._forget_governor_problems()  # each as in a new process (see the test above)
        return prove(design(fr.scaled_config(cfg, s)))

    with memoizing() as store:
        fr.evaluate_scale(cfg, 0.7)
        reused = [proved(s) for s in (0.35, 1.3)]
    assert stats(store)["network_constants"]["hits"] >= 2 and stats(store)["unscaled_h_bound"]["hits"] >= 2
    for s, cert in zip((0.35, 1.3), reused):
        assert cert.to_json() == proved(s).to_json()


@pytest.mark.slow
def test_the_paper_s_frontier_lies_within_the_old_brackets():
    """The paper's config (no sensitivity): within the brackets grid and bisection found (measured with the old
    code on this config: steps by 2 from s = 1 to 2^-7, then bisection or secant steps to 1 %)."""
    old = {"proposition1": (0.008995567671375335, 0.009018494119622385),
           "direct_invariance": (0.47279828101670957, 0.4751652274110494),
           "tightening": (0.47279828101670957, 0.4751652274110494)}
    res = fr.frontier(EXAMPLES / "wing-rock.yaml", sensitivity=False, workers=2)
    for n, (a, b) in old.items():
        lo, hi = res["scale"]["conditions"][n]["bracket"]
        assert hi / lo <= 1.001 and lo < b and a < hi, (n, lo, hi)
