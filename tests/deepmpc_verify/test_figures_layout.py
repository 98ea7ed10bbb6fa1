"""No figure clips a text: every tick label, axis label, title, legend, suptitle and annotation drawn lies on the canvas.

The check (:func:`clipped`) draws a figure while recording the text artists that actually put glyphs on the
canvas (``Text.draw`` reaching the Agg renderer's ``draw_text``: a tick outside the view, an empty or invisible
text draws nothing and is not checked), then compares each one's drawn extent (``get_window_extent``) and every
legend's box with the canvas, allowing ``SLACK_PX``.  Figures are caught where this module draws every one of
them (:func:`deepmpc_verify.figures.render_png`), after the layout, so what is checked is what is saved.

The figures of a shipped example are drawn from a real results folder by ``reporting.make_report_figures`` (what
certify and ``report DIR`` call): in the default selection one shortened example (wing rock, whose four
controllers give the most labels); every shipped example as shipped and a 3-state plant are slow.  Synthetic
results of the saved layout, with long names, stress the layout in the default selection without a simulation,
and one reproduces the learned-uncertainty figure whose y-labels the old layout (``tight_layout``) cut off.
"""

from __future__ import annotations

import contextlib
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml

from deepmpc_verify import figures as F
from deepmpc_verify import reporting
from tests.conftest import EXAMPLES
from tests.deepmpc_verify.test_figures import _one_state_results, _results

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import matplotlib.text as mtext
from matplotlib.backends.backend_agg import RendererAgg

#: The report's own figures are drawn here (the other tests run with DEEPMPC_FIGURES=0: tests/conftest.py).
DRAWS_FIGURES = True

#: How far (pixels) a drawn extent may reach past the canvas: the extents are floats, the canvas whole pixels.
SLACK_PX = 1.0
REPORT_FIGURES = {"fig_states", "fig_inputs", "fig_learned", "fig_phase", "fig_value", "fig_training"}


@contextlib.contextmanager
def _recording_drawn_texts():
    """The Text artists that reach the renderer's ``draw_text`` while the block draws (a multi-line text counts once)."""
    drawn: list = []
    stack: list = []
    draw_text, text_draw = RendererAgg.draw_text, mtext.Text.draw

    def record(self, *args, **kwargs):
        if stack and not any(t is stack[-1] for t in drawn):
            drawn.append(stack[-1])
        return draw_text(self, *args, **kwargs)

    def draw(self, renderer):
        stack.append(self)
        try:
            return text_draw(self, renderer)
        finally:
            stack.pop()

    RendererAgg.draw_text, mtext.Text.draw = record, draw
    try:
        yield drawn
    finally:
        RendererAgg.draw_text, mtext.Text.draw = draw_text, text_draw


def _legends(fig) -> list:
    return list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]


def clipped(fig) -> tuple[list[str], list]:
    """The texts and legends of ``fig`` whose drawn box reaches past the canvas (a line each), and the texts drawn."""
    with _recording_drawn_texts() as drawn:
        fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    W, H = fig.bbox.width, fig.bbox.height
    boxes = [(repr(t.get_text()[:60]), t.get_window_extent(renderer)) for t in drawn]
    boxes += [(f"legend {k}", leg.get_window_extent(renderer)) for k, leg in enumerate(_legends(fig))]
    out = [f"{what}: x [{b.x0:.1f}, {b.x1:.1f}], y [{b.y0:.1f}, {b.y1:.1f}] on a {W:.0f} x {H:.0f} canvas"
           for what, b in boxes
           if b.x0 < -SLACK_PX or b.y0 < -SLACK_PX or b.x1 > W + SLACK_PX or b.y1 > H + SLACK_PX]
    return out, drawn


def _name(fig) -> str:
    sup = fig.get_suptitle()
    return sup or next((ax.get_title() for ax in fig.axes if ax.get_title()), "untitled")


def _png_size(png: bytes) -> tuple[int, int]:
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", png[16:24])


@pytest.fixture
def checked(monkeypatch):
    """Every figure drawn while the test runs, checked as saved: ``[(name, problems)]``."""
    seen: list[tuple[str, list[str]]] = []
    render = F.render_png

    def checking(fig):
        png = render(fig)
        problems, drawn = clipped(fig)
        w, h = _png_size(png)  # the canvas checked is the image saved (to the pixel the float size rounds to)
        assert abs(w - fig.bbox.width) < 1 and abs(h - fig.bbox.height) < 1, (w, h, fig.bbox.size)
        # The check saw the labels it is about: the suptitle, and each visible panel's title and axis labels.
        texts = {id(t) for t in drawn}
        labels = [fig._suptitle] if fig._suptitle is not None and fig.get_suptitle() else []
        for ax in fig.axes:
            if ax.get_visible() and ax.axison:
                labels += [t for t in (ax.title, ax._left_title, ax.xaxis.label, ax.yaxis.label) if t.get_text()]
        missing = [t.get_text() for t in labels if id(t) not in texts and t.get_visible()]
        assert not missing, f"{_name(fig)}: labels not seen by the check: {missing}"
        seen.append((_name(fig), problems))
        return png

    monkeypatch.setattr(F, "render_png", checking)
    return seen


def _assert_nothing_clipped(checked, expected: int) -> None:
    assert len(checked) == expected, [n for n, _ in checked]
    bad = {name: p for name, p in checked if p}
    assert not bad, "\n".join(f"{name}:\n  " + "\n  ".join(p) for name, p in bad.items())


# --------------------------------------------------------------------------- the check itself

def test_the_check_finds_a_label_cut_off_at_the_left_and_a_legend_past_the_right():
    """The layout fig_learned had: long two-line y-labels and a tight layout that still cut them off."""
    fig, axes = plt.subplots(2, 1, figsize=(6, 4))
    try:
        for ax in axes:
            ax.plot([0, 1], [0, 1], label="a line")
            ax.set_ylabel("deep MPC, frozen features\naileron", fontsize=8)
        fig.subplots_adjust(left=0.01)
        fig.legend(loc="upper left", bbox_to_anchor=(0.9, 1.0))
        problems, drawn = clipped(fig)
        assert sum("deep MPC, frozen features" in p for p in problems) == 2
        assert any(p.startswith("legend") for p in problems)
        assert any(t.get_text() == "0.0" for t in drawn)  # tick labels are among the texts checked
        fig.subplots_adjust(left=0.2, right=0.8)
        fig.legends.clear()
        assert clipped(fig)[0] == []
    finally:
        plt.close(fig)


def test_render_png_grows_a_figure_whose_legend_is_taller_than_it(checked):
    fig, ax = plt.subplots(figsize=(4, 2), layout="constrained")
    for k in range(40):
        ax.plot([0, 1], [k, k], label=f"a line with a long label, number {k}")
    fig.legend(loc="outside right upper", fontsize=8)
    try:
        F.render_png(fig)
        assert fig.get_size_inches()[1] > 2
    finally:
        plt.close(fig)
    _assert_nothing_clipped(checked, 1)


# --------------------------------------------------------------------------- synthetic results, long names

def _long_names(arrays, meta, m: int) -> None:
    d = len(meta["x_min"])
    meta["states"] = [f"a rather long name of state {k + 1}" for k in range(d)]
    meta["inputs"] = [f"input number {k + 1} with a long name" for k in range(m)]
    meta["u_max"] = [1.0] * m
    meta["ua_max"] = {n: [0.5] * m for n in arrays}
    rng = np.random.default_rng(0)
    for n, a in arrays.items():
        runs, T1 = a["x"].shape[:2]
        a["u"] = rng.uniform(-0.5, 0.5, (runs, T1 - 1, m))
        a["u_a"] = np.zeros_like(a["u"]) if n == "tube" else rng.uniform(-0.2, 0.2, (runs, T1 - 1, m))
        a["h_det"] = np.tile(np.sin(np.arange(T1 - 1) / 9.0)[None, :, None], (runs, 1, m))


def _events(runs: int) -> dict:
    ev = {"t_start": 50, "status": "applied", "loss_before": 1.0, "loss_after": 0.6, "loss_floor": 0.1,
          "loss_floor_reachable": 0.4}
    return {"deep": [[ev, {**ev, "t_start": 100}] for _ in range(runs)], "shallow": [[ev] for _ in range(runs)]}


@pytest.mark.parametrize("d,m", [(2, 1), pytest.param(3, 2, marks=pytest.mark.slow)])
def test_every_figure_of_synthetic_results_with_long_names_keeps_its_texts_on_the_canvas(tmp_path, checked, d, m):
    arrays, cert, meta = _results(d, switches=(20, 40))
    arrays["deep_frozen"] = {k: v * 1.1 for k, v in arrays["deep"].items()}
    _long_names(arrays, meta, m)
    names = list(arrays)
    rms = {n: 0.1 for n in names}
    F.paper_figure(arrays, names, [20, 40], meta["dt"], meta["states"][0], (-1.0, 1.0), tmp_path / "s.png", rms)
    F.inputs_figure(arrays, names, meta["dt"], np.asarray(meta["u_max"]),
                    {n: np.asarray(v) for n, v in meta["ua_max"].items()}, meta["inputs"], tmp_path / "i.png")
    F.learned_figure(arrays, names, meta["dt"], meta["inputs"], tmp_path / "l.png")
    F.phase_figure(arrays, names, cert, meta, tmp_path / "p.png")
    F.value_figure(arrays["deep"], "deep", cert, meta, tmp_path / "v.png")
    F.training_figure(_events(3), tmp_path / "t.png", meta["dt"])
    _assert_nothing_clipped(checked, 6)


def _learned_like_wing_rock(runs: int = 20, steps: int = 400) -> dict:
    """Trajectories shaped like wing rock's learned uncertainty: h a square wave of 0.1 after a start at 0.19, the
    learned -u^a h with noise of 0.03, for the four controllers (the old layout cut off their y-labels here)."""
    t = np.arange(steps)
    rng = np.random.default_rng(0)
    h = np.where((t // 50) % 2 == 0, 0.1, 0.0)[None, :, None] * np.ones((runs, 1, 1))
    h[:, :20] = 0.19
    return {n: {"h_det": h, "u_a": -(h + rng.normal(0, 0.03, h.shape))} for n in ("tube", "shallow", "deep", "deep_frozen")}


def test_the_learned_uncertainty_of_four_controllers_keeps_its_labels_on_the_canvas(tmp_path, checked):
    arrays = _learned_like_wing_rock()
    F.learned_figure(arrays, list(arrays), 0.05, ["aileron"], tmp_path / "l.png")
    _assert_nothing_clipped(checked, 1)


def test_the_one_state_phase_figure_keeps_its_texts_on_the_canvas(tmp_path, checked):
    arrays, cert, meta = _one_state_results("the only state, with a long name")
    F.phase_figure(arrays, list(arrays), cert, meta, tmp_path / "p1.png")
    _assert_nothing_clipped(checked, 1)


# --------------------------------------------------------------------------- the shipped examples

def _shortened(name: str, folder: Path, runs: int, steps: int | None = None) -> Path:
    data = yaml.safe_load((EXAMPLES / f"{name}.yaml").read_text())
    data.setdefault("monte_carlo", {})["runs"] = runs
    if steps is not None:
        data["simulation"]["steps"] = steps
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _certify(config: Path, out: Path, workers: int = 1) -> Path:
    from deepmpc_verify.cli import main

    code = main(["certify", str(config), "--out", str(out), "--workers", str(workers), "--quiet"])
    assert code in (0, 1), code  # exit 1: a requirement not met, the report still written
    return out


def _check_report_figures(folder: Path, into: Path, checked) -> None:
    """Redraw the report's figures of a results folder as ``report DIR`` does, each one checked."""
    figs = reporting.make_report_figures(reporting.load_results(folder), into)
    assert set(figs) == REPORT_FIGURES
    _assert_nothing_clipped(checked, len(REPORT_FIGURES))


def _check_certify_figures(config: Path, out: Path, checked, workers: int = 1) -> None:
    """certify with every figure it draws checked as it draws it (the ``checked`` fixture is on during the job)."""
    _certify(config, out, workers)
    assert {p.stem for p in out.glob("fig_*.png")} == REPORT_FIGURES
    _assert_nothing_clipped(checked, len(REPORT_FIGURES))


@pytest.fixture(scope="module")
def wing_rock_short(tmp_path_factory) -> Path:
    """wing-rock.yaml, 3 runs of 120 steps (two retrainings each, so the training figure is drawn)."""
    tmp = tmp_path_factory.mktemp("wing-rock-short")
    return _certify(_shortened("wing-rock", tmp, runs=3, steps=120), tmp / "out")


def test_every_report_figure_of_a_shipped_example_keeps_its_texts_on_the_canvas(wing_rock_short, tmp_path, checked):
    _check_report_figures(wing_rock_short, tmp_path, checked)


SHIPPED = sorted(p.stem for p in EXAMPLES.glob("*.yaml"))


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_every_report_figure_of_every_shipped_example_keeps_its_texts_on_the_canvas(name, tmp_path, checked):
    """Every shipped example as shipped (its runs and length: what a user's report shows)."""
    _check_certify_figures(EXAMPLES / f"{name}.yaml", tmp_path / "out", checked, workers=2)


@pytest.mark.slow
def test_every_report_figure_of_a_three_state_plant_keeps_its_texts_on_the_canvas(tmp_path, wing_rock_path, checked):
    from tests.deepmpc_verify.test_experiment import multi_input_config

    cfg = yaml.safe_load(multi_input_config(wing_rock_path, 3))
    cfg["monte_carlo"] = {"runs": 4}
    path = tmp_path / "chain.yaml"
    path.write_text(yaml.safe_dump(cfg))
    _check_certify_figures(path, tmp_path / "out", checked)
