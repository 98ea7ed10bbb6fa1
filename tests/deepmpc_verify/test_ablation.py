"""The ablation (deep, shallow, deep with frozen features) and the episodes: numbers against hand computations,
the controllers against what they must do."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml
from scipy import stats

from controller.closed_loop import simulate
from deepmpc_verify.ablation import ablation, episode_means, switch_steps, window
from deepmpc_verify.build import make_controller, make_plan, make_uncertainty
from deepmpc_verify.config import load_config
from tests.conftest import EXAMPLES


# --------------------------------------------------------------------------- the numbers

def _run(errors: list[float], d: int = 2) -> dict:
    """A run whose tracking error at step t is errors[t] (along the first state), reference 0.3."""
    T = len(errors)
    x_ref = np.full((T, d), 0.3)
    x = np.vstack([x_ref, x_ref[-1:]])
    x[:T, 0] += np.asarray(errors, float)
    return {"x": x, "x_ref": x_ref}


def test_tracking_measures_are_the_hand_computed_rms():
    # 8 steps, switches at 2 and 6, window 2 -> steps 2, 3, 6, 7.
    e = [1.0, -2.0, 3.0, 0.0, 1.0, 1.0, -4.0, 2.0]
    a = ablation({"deep": [_run(e)]}, switches=[2, 6], steps=8)
    assert window([2, 6], 8) == 2 and list(switch_steps([2, 6], 8, 2)) == [2, 3, 6, 7]
    c = a["controllers"]["deep"]
    assert c["rms_tracking"]["mean"] == pytest.approx(np.sqrt((1 + 4 + 9 + 0 + 1 + 1 + 16 + 4) / 8), rel=1e-14)
    assert c["switch_tracking"]["mean"] == pytest.approx(np.sqrt((9 + 0 + 16 + 4) / 4), rel=1e-14)
    assert c["rms_tracking"]["ci"] is None  # one run
    assert c["retraining"] is True


def test_the_window_is_at_most_the_time_between_switches():
    assert window([50, 100, 150], 400) == 10
    assert window([3, 6, 9], 12) == 3
    assert window([5], 7) == 2
    assert list(switch_steps([5], 7, 2)) == [5, 6]


def test_means_intervals_and_paired_differences_against_scipy():
    rng = np.random.default_rng(3)
    T = 30
    deep_e = [rng.normal(0, 0.1 * (1 + k), T) for k in range(5)]
    shallow_e = [rng.normal(0, 0.12 * (1 + k), T) for k in range(5)]
    runs = {"deep": [_run(v) for v in deep_e], "shallow": [_run(v) for v in shallow_e]}
    a = ablation(runs, switches=[], steps=T, level=0.9)
    rd = np.array([np.sqrt(np.mean(v**2)) for v in deep_e])
    rs = np.array([np.sqrt(np.mean(v**2)) for v in shallow_e])
    lo, hi = stats.t.interval(0.9, 4, loc=rd.mean(), scale=stats.sem(rd))
    got = a["controllers"]["deep"]["rms_tracking"]
    assert got["mean"] == pytest.approx(rd.mean(), rel=1e-13)
    assert got["std"] == pytest.approx(rd.std(ddof=1), rel=1e-12)
    assert got["ci"] == pytest.approx([lo, hi], rel=1e-10)
    assert a["controllers"]["deep"]["switch_tracking"] is None and a["window"] is None
    (diff,) = a["differences"]
    assert (diff["a"], diff["b"], diff["metric"]) == ("deep", "shallow", "rms_tracking")
    dd = rd - rs
    lo, hi = stats.t.interval(0.9, 4, loc=dd.mean(), scale=stats.sem(dd))
    assert diff["mean"] == pytest.approx(dd.mean(), rel=1e-12)
    assert diff["ci"] == pytest.approx([lo, hi], rel=1e-10)
    assert diff["relative"] == pytest.approx(dd.mean() / rs.mean(), rel=1e-12)
    assert diff["excludes_zero"] == (lo > 0 or hi < 0)
    assert ("lower" in diff["verdict"]) == (diff["excludes_zero"] and dd.mean() < 0)


def test_a_clear_difference_is_shown_and_a_diverged_run_is_left_out_of_both_sides():
    T = 20
    deep = [_run([0.01 * (1 + 0.1 * k)] * T) for k in range(4)]
    frozen = [_run([0.02 * (1 + 0.1 * k)] * T) for k in range(4)]
    bad = _run([0.0] * T)
    bad["x"][5, 1] = np.nan
    frozen.append(bad)
    deep.append(_run([0.5] * T))
    a = ablation({"deep": deep, "deep_frozen": frozen}, switches=[], steps=T)
    assert a["controllers"]["deep_frozen"]["diverged_runs"] == [4]
    assert a["controllers"]["deep_frozen"]["runs_used"] == 4 and a["controllers"]["deep_frozen"]["retraining"] is False
    (diff,) = a["differences"]
    assert diff["runs_used"] == 4  # run 4 is diverged on one side: out of the pair
    assert diff["mean"] == pytest.approx(np.mean([-0.01 * (1 + 0.1 * k) for k in range(4)]), rel=1e-12)
    assert diff["excludes_zero"] and "lower" in diff["verdict"]


def test_episode_means_leave_diverged_episodes_out():
    assert episode_means([[1.0, 2.0, 3.0], [3.0, float("inf"), 5.0], [2.0]]) == [2.0, 2.0, 4.0]
    assert episode_means([[float("inf")], [float("inf")]]) == [None]
    runs = {"deep": [dict(_run([0.1] * 4), episode_rms_tracking=[0.3, 0.1]), dict(_run([0.1] * 4), episode_rms_tracking=[0.5, 0.2])]}
    a = ablation(runs, switches=[], steps=4)
    assert a["episodes"] == {"count": 2, "rms_tracking": {"deep": [pytest.approx(0.4), pytest.approx(0.15)]}}
    assert ablation({"deep": [_run([0.1] * 4)]}, switches=[], steps=4)["episodes"] is None


# --------------------------------------------------------------------------- the controllers

def _plan(steps=120, episodes=1, controllers=("deep", "deep_frozen"), noise=True):
    cfg = yaml.safe_load((EXAMPLES / "wing-rock-episodes.yaml").read_text())
    cfg = copy.deepcopy(cfg)
    cfg["simulation"].update(steps=steps, episodes=episodes, controllers=list(controllers))
    if not noise:
        cfg["uncertainty"]["model"]["noise_bound"] = 0
    return make_plan(load_config(cfg))


def _simulate(plan, name, run=1):
    ctrl = make_controller(plan, name, run)
    unc = make_uncertainty(plan.cfg, plan.dz)
    return simulate(plan.prior.model, unc, ctrl, plan.dz.x0, plan.cfg.simulation.steps,
                    np.random.default_rng(5), episodes=plan.cfg.simulation.episodes)


@pytest.fixture(scope="module")
def deep_and_frozen():
    plan = _plan()
    return _simulate(plan, "deep"), _simulate(plan, "deep_frozen")


def test_deep_frozen_starts_from_deeps_network_and_never_changes_it(deep_and_frozen):
    deep, frozen = deep_and_frozen
    assert frozen.events == []
    applied = [e["t_applied"] for e in deep.events if e["status"] == "applied"]
    assert applied, "deep applies a retraining in 120 steps"
    first = applied[0]
    # The same initial features (the same network, the same state and noise up to the first application).
    assert np.array_equal(deep.phi[:first], frozen.phi[:first])
    assert np.array_equal(deep.x[: first + 1], frozen.x[: first + 1])
    # After it the retrained features differ at the same states (frozen: the initial ones all along).
    plan = _plan()
    net0 = make_controller(plan, "deep_frozen", 1).learning.network
    for t in (0, first, frozen.phi.shape[0] - 1):
        assert np.allclose(frozen.phi[t], net0.features(frozen.x[t]), rtol=0, atol=1e-12)
    assert not np.allclose(deep.phi[first], net0.features(deep.x[first]), rtol=0, atol=1e-9)
    assert not np.array_equal(deep.x, frozen.x)


def test_an_episode_starts_again_at_x0_and_keeps_what_was_learned():
    plan1, plan3 = _plan(episodes=1, noise=False), _plan(episodes=3, noise=False)
    one, three = _simulate(plan1, "deep"), _simulate(plan3, "deep")
    assert one.episodes == 1 and three.episodes == 3 and len(three.episode_rms_tracking) == 3
    # Episode 1 of the three is the one-episode run.
    assert three.episode_rms_tracking[0] == one.episode_rms_tracking[0]
    assert np.array_equal(three.x[0], plan3.dz.x0)
    # The last episode starts with the adaptive weights of the end of the one before (not K = 0).
    assert np.all(one.K_norms[0] == 0) and np.all(three.K_norms[0] > 0)
    # The learning's clock runs on: retrainings every 50 steps of the 360, each tagged with its episode.
    starts = [e["t_start"] for e in three.events]
    assert starts == [50, 100, 150, 200, 250, 300, 350]
    assert [e["episode"] for e in three.events] == [t // 120 for t in starts]
    assert "episode" not in one.events[0]


def test_tube_mpc_without_noise_repeats_every_episode():
    """Up to the QP solver's warm start (the previous solution differs at an episode's first step)."""
    plan = _plan(episodes=3, controllers=("tube",), noise=False)
    one = _simulate(_plan(episodes=1, controllers=("tube",), noise=False), "tube")
    three = _simulate(plan, "tube")
    assert three.episode_rms_tracking == pytest.approx([one.episode_rms_tracking[0]] * 3, rel=1e-12)
    assert np.allclose(three.x, one.x, rtol=0, atol=1e-12)
