"""The report's section on the training of the hidden layers, from hand-made training events.

``run.json: training_events`` is ``{controller: [per run: [event dicts]]}``; the events here are
chosen so that every median of :func:`deepmpc_verify.figures.training_summary` is known exactly,
one event has no gap left (it is left out and counted), one has no losses (skipped), and one
controller never retrains. No simulation is run.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from deepmpc_verify import figures as F
from deepmpc_verify import reporting

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
from matplotlib.image import imread

NONE = {k: None for k in ("loss_before", "loss_after", "loss_floor", "loss_floor_reachable", "held_loss_before",
                          "held_loss_after", "held_loss_floor", "held_loss_floor_reachable", "epochs", "n_train",
                          "n_held", "seconds", "t_applied")}


def _event(t, status="applied", **kw) -> dict:
    return {**NONE, "t_start": t, "status": status, "n_train": 40, "n_held": 10, **kw}


def _loss(b, a, f, r) -> dict:
    return {"loss_before": b, "loss_after": a, "loss_floor": f, "loss_floor_reachable": r}


# (before - after) / (before - floor), (before - after) / (before - reachable), (before - reachable) / (before - floor)
E1 = _event(50, **_loss(1.0, 0.9, 0.0, 0.6), epochs=100, seconds=1.0,  # 0.1, 0.25, 0.4
            held_loss_before=0.5, held_loss_after=0.4, held_loss_floor=0.1, held_loss_floor_reachable=0.3)
E2 = _event(100, **_loss(2.0, 1.0, 1.0, 1.2), epochs=200, seconds=2.0)  # 1.0, 1.25, 0.8
E3 = _event(50, **_loss(1.0, 0.6, 0.2, 0.5), seconds=3.0)  # 0.5, 0.8, 0.625
E4 = _event(100, "discarded", **_loss(0.1, 0.1, 0.2, 0.3), epochs=300, seconds=4.0)  # gap <= 0: left out
E5 = _event(150, "skipped_busy")  # no losses
EVENTS = {"deep": [[E1, E2, E5], [E3, E4]], "deep_frozen": [[], []]}


def test_the_summary_gives_the_medians_of_the_losses_and_of_the_gap_closed():
    s = F.training_summary(EVENTS)
    assert set(s) == {"controllers"}
    c = s["controllers"]["deep"]
    assert (c["runs"], c["retrainings"], c["with_losses"]) == (2, 5, 4)
    assert c["status"] == {"applied": 3, "skipped_busy": 1, "discarded": 1}
    tr = c["training"]
    # medians over the four events with losses
    assert tr["loss_before"] == pytest.approx(1.0) and tr["loss_after"] == pytest.approx(0.75)
    assert tr["loss_floor"] == pytest.approx(0.2) and tr["loss_floor_reachable"] == pytest.approx(0.55)
    # E4 has before <= floor and before <= reachable floor: left out of each fraction, and counted
    assert tr["gap_closed"] == {"median": pytest.approx(0.5), "events": 3, "left_out": 1}
    assert tr["reachable_gap_closed"] == {"median": pytest.approx(0.8), "events": 3, "left_out": 1}
    assert tr["reachable_share"] == {"median": pytest.approx(0.625), "events": 3, "left_out": 1}
    ho = c["held_out"]  # only E1 has held-out losses
    assert ho["loss_before"] == 0.5 and ho["loss_floor_reachable"] == 0.3
    assert ho["gap_closed"] == {"median": pytest.approx(0.25), "events": 1, "left_out": 0}
    assert ho["reachable_gap_closed"]["median"] == pytest.approx(0.5)
    assert ho["reachable_share"]["median"] == pytest.approx(0.5)
    assert (c["epochs"], c["seconds"], c["n_train"], c["n_held"]) == (200.0, 2.5, 40.0, 10.0)
    assert "target_met" not in c


def test_the_reading_states_the_measured_fractions_from_the_events_and_no_target():
    """The reading gives the medians of the recorded losses, computed here from the events alone, and nothing to
    compare them with: no target, no 'met'."""
    with_gap = [e for run in EVENTS["deep"] for e in run
                if e["loss_before"] is not None and e["loss_before"] - e["loss_floor"] > 0]
    closed = np.median([(e["loss_before"] - e["loss_after"]) / (e["loss_before"] - e["loss_floor"]) for e in with_gap])
    share = np.median([(e["loss_before"] - e["loss_floor_reachable"]) / (e["loss_before"] - e["loss_floor"])
                       for e in with_gap])
    assert (closed, share) == (pytest.approx(0.5), pytest.approx(0.625))
    reading = F.training_summary(EVENTS)["controllers"]["deep"]["reading"]
    assert reading == (f"the median retraining closes {100 * closed:.1f} % of the gap between the loss before training "
                       "and what a smooth function of x reaches (the floor, an empirical estimate); with the output "
                       f"layer frozen as in the paper at most {100 * share:.1f} % can be closed (estimated the same way)")
    other = {"deep": [[_event(50, **_loss(1.0, 0.8, 0.0, 0.5))]]}  # 20 % closed, 50 % closable: said as measured
    reading = F.training_summary(other)["controllers"]["deep"]["reading"]
    assert "closes 20.0 % of the gap" in reading and "at most 50.0 % can be closed" in reading
    for word in ("target", "met", "issue"):
        assert word not in reading.split()


def test_a_controller_that_never_retrains_and_events_without_numbers():
    s = F.training_summary(EVENTS)["controllers"]["deep_frozen"]
    assert (s["runs"], s["retrainings"]) == (2, 0)
    assert s["training"]["gap_closed"] == {"median": None, "events": 0, "left_out": 0}
    assert "not known" in s["reading"]
    weird = {"deep": [None, [E5, "not an event", {**E1, "loss_before": float("nan"), "loss_after": True}]]}
    c = F.training_summary(weird)["controllers"]["deep"]
    assert (c["runs"], c["retrainings"], c["with_losses"]) == (2, 2, 0)
    assert c["training"]["loss_before"] is None and c["training"]["gap_closed"]["median"] is None
    assert F.training_summary({}) == {"controllers": {}}
    assert F.training_summary(None)["controllers"] == {}


def _md(blocks) -> str:
    return "\n\n".join(reporting._md_block(b) for b in blocks)


def test_the_section_has_a_table_per_learning_controller_and_the_reading(tmp_path):
    path = F.training_figure(EVENTS, tmp_path / "fig_training.png", dt=0.05)
    blocks = reporting._training_blocks({"training_events": EVENTS}, {"fig_training": path})
    md = _md(blocks)
    assert md.startswith("## Training of the hidden layers")
    assert "**deep MPC**: the median retraining closes 50.0 % of the gap" in md
    assert "| retrainings | 5 over 2 runs (applied 3, discarded 1, skipped_busy 1) |  |" in md
    assert "| median loss before retraining | 1 | 0.5 |" in md
    assert "| median gap closed | 50.0 % (3 retrainings; 1 left out: gap <= 0) | 25.0 % (1 retrainings) |" in md
    assert "| median reachable gap closed | 80.0 % (3 retrainings; 1 left out: gap <= 0) |" in md
    assert "| median most that can be closed | 62.5 % (3 retrainings; 1 left out: gap <= 0) |" in md
    assert "| median epochs | 200 |  |" in md and "| median seconds per retraining | 2.5 |  |" in md
    assert "No retraining recorded for deep MPC, frozen features." in md
    assert "![Training of the hidden layers](fig_training.png)" in md
    html = "\n".join(reporting._html_block(b) for b in blocks)
    assert "<h2>Training of the hidden layers</h2>" in html and "data:image/png;base64," in html


def test_the_section_degrades_without_run_json_events_or_losses():
    assert reporting._training_blocks(None, {}) == []
    assert reporting._training_blocks({"choices": []}, {}) == []
    assert reporting._training_blocks({"training_events": {}}, {}) == []
    empty = {"deep": [[_event(50), _event(100, "trainer_died")]]}
    md = _md(reporting._training_blocks({"training_events": empty}, {}))
    assert "gap closed is not known" in md and "| median gap closed | — (not recorded) | — (not recorded) |" in md
    assert "(trainer_died 1, applied 1)" not in md and "(applied 1, trainer_died 1)" in md


def test_the_figure_draws_the_medians_over_runs_on_a_log_axis(tmp_path):
    path = F.training_figure(EVENTS, tmp_path / "t.png", dt=0.05)
    img = imread(str(path))
    assert img.shape[0] > 200 and float(img[..., :3].std()) > 0.02
    assert F.training_figure({}, tmp_path / "none.png") is None
    assert F.training_figure({"deep": [[_event(50)]], "deep_frozen": [[]]}, tmp_path / "none.png") is None
    assert not (tmp_path / "none.png").exists()
    tk, data = F._training_series(EVENTS["deep"], 0.05)
    assert tk == pytest.approx([2.5, 5.0, 7.5])  # median t_start of each retraining index, in seconds
    assert data["loss_floor"][0, 0] != data["loss_floor"][0, 0]  # a floor of 0 is not drawn on the log axis
    assert np.isnan(data["loss_before"][:, 2]).all()  # the skipped retraining has no loss
    assert np.median(data["loss_before"][:, 0]) == pytest.approx(1.0)


def test_run_json_with_training_events_passes_the_structure_check():
    run = {"choices": [], "training_events": copy.deepcopy(EVENTS)}
    assert reporting.structure_problem(run, reporting.RUN_SPEC) is None
    assert reporting.structure_problem({"choices": []}, reporting.RUN_SPEC) is None
    assert "training_events.deep" in reporting.structure_problem({"training_events": {"deep": 3}}, reporting.RUN_SPEC)


def test_the_summary_equals_a_per_event_count_on_random_and_damaged_events():
    """Every median, count and left_out of the summary against a plain loop over the events written here (values
    missing, None, strings, booleans, NaN, +-inf, zero and negative gaps, runs that are not lists)."""
    import math
    import random

    rng = random.Random(7)
    odd = [None, "x", "1.5", float("nan"), float("inf"), -float("inf"), 0.0, 1.0, -1.0, True, [1]]
    losses = ["loss_before", "loss_after", "loss_floor", "loss_floor_reachable"]
    keys = losses + ["held_" + k for k in losses] + ["epochs", "seconds", "n_train", "n_held"]

    def num(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return math.nan
        return float(v) if math.isfinite(v) else math.nan

    def median(vals):
        vals = sorted(v for v in vals if math.isfinite(v))
        if not vals:
            return None
        h = len(vals) // 2
        return vals[h] if len(vals) % 2 else (vals[h - 1] + vals[h]) / 2

    for _ in range(200):
        runs = [[{k: (rng.choice(odd) if rng.random() < 0.25 else rng.uniform(-0.5, 3.0))
                  for k in keys if rng.random() < 0.9} for _ in range(rng.randint(0, 6))]
                for _ in range(rng.randint(0, 4))]
        flat = [e for run in runs for e in run]
        c = F.training_summary({"deep": runs})["controllers"]["deep"]
        assert c["retrainings"] == len(flat) and c["runs"] == len(runs)
        assert c["with_losses"] == sum(math.isfinite(num(e.get("loss_before"))) and
                                       math.isfinite(num(e.get("loss_after"))) for e in flat)
        for q in ("epochs", "seconds", "n_train", "n_held"):
            assert c[q] == pytest.approx(median(num(e.get(q)) for e in flat))
        for part, p in (("training", ""), ("held_out", "held_")):
            for q in losses:
                assert c[part][q] == pytest.approx(median(num(e.get(p + q)) for e in flat))
            for name, (a, b), (u, w) in (("gap_closed", ("loss_before", "loss_after"), ("loss_before", "loss_floor")),
                                         ("reachable_gap_closed", ("loss_before", "loss_after"),
                                          ("loss_before", "loss_floor_reachable")),
                                         ("reachable_share", ("loss_before", "loss_floor_reachable"),
                                          ("loss_before", "loss_floor"))):
                vals, left = [], 0
                for e in flat:
                    va, vb, vu, vw = (num(e.get(p + k)) for k in (a, b, u, w))
                    if not all(math.isfinite(v) for v in (va, vb, vu, vw)):
                        continue
                    if vu - vw <= 0:
                        left += 1
                    else:
                        vals.append((va - vb) / (vu - vw))
                got = c[part][name]
                assert (got["events"], got["left_out"]) == (len(vals), left)
                assert got["median"] == pytest.approx(median(vals))
