"""The report's figures: exact projections, every set inside some axes, honest captions (matplotlib Agg).

Built on small synthetic certificates and trajectories of the saved layout (no simulation), so
the file runs in a few seconds; the full pipeline's figures are drawn by test_certify.
"""

from __future__ import annotations

import numpy as np
import pytest

from deepmpc_verify import figures as F

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.image import imread

#: The report's own figures are drawn here (the other tests run with DEEPMPC_FIGURES=0: tests/conftest.py).
DRAWS_FIGURES = True

# --------------------------------------------------------------------------- exact projections

def _random_pd(d, rng):
    G = rng.standard_normal((d, d))
    return G @ G.T + 0.3 * np.eye(d)


@pytest.mark.parametrize("d,pair", [(3, (0, 2)), (4, (1, 3)), (5, (2, 0))])
def test_ellipsoid_projection_against_brute_force_sampling(d, pair):
    rng = np.random.default_rng(d)
    P, c = _random_pd(d, rng), 0.7
    i, j = pair
    M = F.project_ellipsoid(P, i, j)
    # Brute force: many points of the ellipsoid (on its boundary and inside), projected.
    z = rng.standard_normal((200_000, d))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    z *= rng.uniform(0, 1, (len(z), 1)) ** 0.05  # mostly near the boundary
    L = np.linalg.cholesky(np.linalg.inv(P) * c)
    y = (z @ L.T)[:, [i, j]]
    q = np.einsum("ni,ij,nj->n", y, M, y)
    assert q.max() <= c * (1 + 1e-9)  # every projected point is inside {y' M y <= c}
    # ... and the samples fill it: their support reaches the ellipse's in every direction.
    th = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    u = np.column_stack([np.cos(th), np.sin(th)])
    support = np.sqrt(c * np.einsum("ni,ij,nj->n", u, np.linalg.inv(M), u))
    sampled = (y @ u.T).max(axis=0)
    assert np.all(sampled <= support * (1 + 1e-9)) and np.all(sampled >= 0.97 * support)
    # Every boundary point drawn is the projection of a point of the ellipsoid's boundary.
    rest = [k for k in range(d) if k not in pair]
    for yb in F.ellipse_points(M, c, 16):
        x = np.zeros(d)
        x[[i, j]] = yb
        x[rest] = -np.linalg.solve(P[np.ix_(rest, rest)], P[np.ix_(rest, [i, j])] @ yb)
        assert x @ P @ x == pytest.approx(c, rel=1e-9)


def _lp_support(A, b, i, j, u):
    from scipy.optimize import linprog

    obj = np.zeros(A.shape[1])
    obj[i], obj[j] = -u[0], -u[1]
    res = linprog(obj, A_ub=A, b_ub=b, bounds=[(None, None)] * A.shape[1], method="highs")
    assert res.status == 0
    return -res.fun


@pytest.mark.parametrize("d", [3, 4])
def test_polytope_projection_against_lp_support(d):
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    rng = np.random.default_rng(10 + d)
    A = rng.standard_normal((24, d))
    b = rng.uniform(0.5, 1.5, 24)
    A = np.vstack([A, np.eye(d), -np.eye(d)])
    b = np.r_[b, 3 * np.ones(2 * d)]
    i, j = 0, d - 1
    V = F.project_polytope(A, b, i, j)
    assert V is not None and len(V) >= 3
    th = rng.uniform(0, 2 * np.pi, 150)
    for u in np.column_stack([np.cos(th), np.sin(th)]):
        assert (V @ u).max() == pytest.approx(_lp_support(A, b, i, j, u), abs=1e-7)
    # The same polygon as the hull of the projected vertices of the polytope (Qhull).
    hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), np.zeros(d))
    pts = hs.intersections[:, [i, j]]
    ref = pts[ConvexHull(pts).vertices]
    assert len(ref) == len(V)
    for v in ref:
        assert np.min(np.linalg.norm(V - v, axis=1)) < 1e-7


def test_box_projects_to_its_sub_box_and_an_empty_polytope_to_none():
    lo, hi = np.array([-1.0, -2.0, -3.0]), np.array([1.0, 2.0, 3.0])
    A = np.vstack([np.eye(3), -np.eye(3)])
    V = F.project_polytope(A, np.r_[hi, -lo], 2, 0)
    assert np.allclose(V, F.box_vertices([-3, -1], [3, 1]))
    assert np.allclose(F.project_box(lo, hi, 2, 0)[0], [-3, -1])
    A = np.array([[1.0, 0, 1], [-1.0, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    flat = F.project_polytope(A, np.array([-1.0, 0, 1, 1, 1, 1]), 0, 1)  # x1 = 0, x3 = -1: a segment
    assert np.allclose(sorted(map(tuple, flat)), [(0, -1), (0, 1)])
    assert F.project_polytope(A, np.array([-2.5, 0, 1, 1, 1, 1]), 0, 1) is None  # empty


# --------------------------------------------------------------------------- synthetic results

def _polytope(d, scale, rng, rows=10):
    """A bounded polytope around 0 and, in 2-D, its vertices."""
    from scipy.spatial import HalfspaceIntersection

    A = np.vstack([rng.standard_normal((rows, d)), np.eye(d), -np.eye(d)])
    A /= np.linalg.norm(A, axis=1, keepdims=True)
    b = scale * np.ones(len(A))
    out = {"A": A.tolist(), "b": b.tolist()}
    if d == 2:
        hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), np.zeros(d))
        out["vertices"] = F.project_polytope(A, b, 0, 1).tolist()
        assert len(hs.intersections) >= 3
    return out


def _results(d, switches=(), feasible=True, runs=3, T=60):
    rng = np.random.default_rng(d)
    lo, hi = -np.ones(d), np.ones(d)
    lo[1], hi[1] = -2.0, 2.0
    P = _random_pd(d, rng) + 2 * np.eye(d)
    level = 0.5
    sets = {
        "X": {"lo": lo.tolist(), "hi": hi.tolist()},
        "tightening": {"feasible": feasible},
        "governor_uses": "X_r, U_r" if feasible else "X, U' (the tube does not fit)",
        "X_r": {"A": np.vstack([np.eye(d), -np.eye(d)]).tolist(), "b": np.r_[0.8 * hi, -0.8 * lo].tolist()},
        "Z": _polytope(d, 0.01, rng),  # tiny: a zoomed panel
        "direct": {"S": _polytope(d, 0.6, rng), "Z": _polytope(d, 0.02, rng)},
        "X_f": {"Q_f": P.tolist(), "alpha": level},
        "X_c": {"level": level, "outer_ellipsoid": P.tolist()},
        "X_c_bar": {"level": 300.0, "outer_ellipsoid": P.tolist()},  # far beyond X: an overview panel
    }
    if d == 2:
        lo2, hi2 = 0.8 * lo, 0.8 * hi
        sets["X_r"]["vertices"] = F.box_vertices(lo2, hi2).tolist()
        sets["X_c"]["boundary"] = F.ellipse_points(P, level, 128).tolist()  # coincides with X_f
        sets["X_c_bar"]["boundary"] = F.ellipse_points(P, 300.0, 96).tolist()
    cert = {"controller": "deep", "sets": sets,
            "conditions": {"proposition1": {"verdict": "refuted"}, "direct_invariance": {"verdict": "certified"}},
            "constants": {"c": {"sound": level}, "c_bar": {"sound": 300.0}}}
    meta = {"x_min": lo.tolist(), "x_max": hi.tolist(), "states": [f"x{k + 1}" for k in range(d)], "dt": 0.05,
            "governor_horizon": 20, "switch_instants": list(switches), "inputs": ["u1"], "u_max": [1.0],
            "ua_max": {}}
    arrays = {}
    t = np.arange(T + 1)
    for n, gain in (("tube", 0.2), ("shallow", 0.05), ("deep", 0.04)):
        x = np.zeros((runs, T + 1, d))
        x_ref = np.zeros((runs, T, d))
        for r in range(runs):
            x_ref[r] = 0.5 * np.exp(-t[:T, None] / 15.0) * np.ones(d)
            x[r, :T] = x_ref[r] + gain * np.sin(t[:T, None] / 5.0 + r) * (t[:T, None] > 0)
            x[r, T] = x[r, T - 1]
        x[:, 0] = x_ref[:, 0]
        V = np.einsum("rti,ij,rtj->rt", x[:, :T] - x_ref, P, x[:, :T] - x_ref)
        V[:, 0] = 1e-28  # V_m(x_0) ~ 0: the reference starts at x_0
        arrays[n] = {"x": x, "x_ref": x_ref, "V": V}
    return arrays, cert, meta


def _nonblank_png(path):
    img = imread(str(path))
    assert img.shape[0] > 200 and img.shape[1] > 300
    assert float(img[..., :3].std()) > 0.02  # not a blank page


@pytest.mark.parametrize("d", [2, 3])
def test_every_figure_is_drawn_and_non_empty(tmp_path, d):
    arrays, cert, meta = _results(d)
    names = list(arrays)
    paths = [
        F.paper_figure(arrays, names, [], meta["dt"], "x1", (meta["x_min"][0], meta["x_max"][0]), tmp_path / "s.png",
                       {n: 0.1 for n in names}),
        F.phase_figure(arrays, names, cert, meta, tmp_path / "p.png"),
        F.value_figure(arrays["deep"], "deep", cert, meta, tmp_path / "v.png"),
    ]
    for p in paths:
        _nonblank_png(p)


def test_one_state_phase_figure_is_drawn(tmp_path):
    arrays, cert, meta = _results(2)
    for a in arrays.values():
        a["x"], a["x_ref"] = a["x"][:, :, :1], a["x_ref"][:, :, :1]
    s = cert["sets"]
    meta.update(x_min=meta["x_min"][:1], x_max=meta["x_max"][:1], states=["x1"])
    s["X_r"] = {"A": [[1.0], [-1.0]], "b": [0.8, 0.8]}
    s["Z"] = {"A": [[1.0], [-1.0]], "b": [0.01, 0.01]}
    s["direct"] = {}
    for k in ("X_f",):
        s[k]["Q_f"] = [[2.0]]
    for k in ("X_c", "X_c_bar"):
        s[k] = {"level": s[k]["level"], "outer_ellipsoid": [[2.0]]}
    _nonblank_png(F.phase_figure(arrays, list(arrays), cert, meta, tmp_path / "p1.png"))


def _set_artists(fig):
    out = {}
    for ax in fig.axes:
        for art in list(ax.patches) + list(ax.lines):
            gid = art.get_gid() or ""
            if gid.startswith("set:"):
                out.setdefault(gid[4:], []).append((ax, art))
    return out


def _inside(ax, xy, slack=1e-9):
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    sx, sy = slack * (x1 - x0), slack * (y1 - y0)
    return (xy[:, 0].min() >= x0 - sx and xy[:, 0].max() <= x1 + sx
            and xy[:, 1].min() >= y0 - sy and xy[:, 1].max() <= y1 + sy)


@pytest.mark.parametrize("d,feasible", [(2, True), (3, True), (2, False)])
def test_phase_axes_contain_every_drawn_set(d, feasible):
    arrays, cert, meta = _results(d, feasible=feasible)
    fig = F._phase(F._plt(), arrays, list(arrays), cert, meta)
    try:
        drawn = _set_artists(fig)
        # Every set of the certificate is drawn, X_r too (= X when the tube does not fit).
        assert set(drawn) == {"X", "X_r", "Z", "S_direct", "Z_direct", "X_f", "X_c", "X_c_bar"}
        rows = F._pairs(d)
        for key, where in drawn.items():
            for pair in range(len(rows)):
                row_axes = fig.axes[pair * (len(fig.axes) // len(rows)):(pair + 1) * (len(fig.axes) // len(rows))]
                mine = [(ax, art) for ax, art in where if ax in row_axes]
                assert mine, f"{key} not drawn for pair {rows[pair]}"
                assert any(_inside(ax, art.get_xy()) for ax, art in mine), f"{key} is in no panel's axes ({rows[pair]})"
        # Scales differ: a zoom on Z (tiny) and an overview with X_c_bar (far beyond X).
        titles = " ".join(ax.get_title() for ax in fig.axes)
        assert "zoom" in titles and "every set" in titles
        # The legend is outside every axes and says which sets coincide.
        (legend,) = fig.legends
        text = " ".join(t.get_text().replace("\n", " ") for t in legend.get_texts())
        assert "coincides with X_f" in text
        if not feasible:
            assert "X_r = X (no tube" in text
        fig.canvas.draw()
        lb = legend.get_window_extent()
        for ax in fig.axes:
            if ax.get_visible() and ax.axison:
                assert not lb.overlaps(ax.get_window_extent())
    finally:
        plt.close(fig)


def _switch_lines(fig):
    return [ln for ax in fig.axes for ln in ax.lines if ln.get_gid() == "switch"]


def _texts(fig):
    out = [ax.get_title() for ax in fig.axes] + [t.get_text() for ax in fig.axes for t in ax.texts]
    for ax in fig.axes:
        if ax.get_legend():
            out += [t.get_text() for t in ax.get_legend().get_texts()]
    return " ".join(out)


def test_switch_lines_and_their_mention_only_with_switches():
    arrays, _, meta = _results(2)
    args = (arrays, list(arrays))
    rest = (meta["dt"], "x1", (-1.0, 1.0), {n: 0.1 for n in arrays})
    fig = F._paper(F._plt(), *args, [], *rest)
    try:
        assert not _switch_lines(fig)
        assert "switch" not in _texts(fig)
        assert len(fig.axes) == 3  # the state, the tracking error, deep - shallow
    finally:
        plt.close(fig)
    fig = F._paper(F._plt(), *args, [20, 40, 10_000], *rest)  # the last is past the end: not drawn
    try:
        assert len(_switch_lines(fig)) == 2 * len(fig.axes)
        assert "the 2 switches" in _texts(fig)
    finally:
        plt.close(fig)


def test_paper_figure_limits_follow_the_data_and_legend_reports_tracking_error():
    arrays, _, meta = _results(2)
    fig = F._paper(F._plt(), arrays, list(arrays), [], meta["dt"], "x1", (-10.0, 10.0), {n: 0.1 for n in arrays})
    try:
        ax = fig.axes[0]
        lo, hi = ax.get_ylim()
        data = np.concatenate([a["x"][:, :, 0].ravel() for a in arrays.values()])
        assert hi - lo < 1.5 * (data.max() - min(data.min(), 0))  # not +-10: the data fill the axis
        assert "RMS |x - x^r|" in _texts(fig)
    finally:
        plt.close(fig)


def test_value_axis_starts_where_it_means_something():
    arrays, cert, meta = _results(2)
    fig = F._value(F._plt(), arrays["deep"], "deep", cert, meta)
    try:
        ax = fig.axes[0]
        V = arrays["deep"]["V"][:, 1:]
        lo = ax.get_ylim()[0]
        assert lo > 1e-9 and lo >= 1e-6 * V.max() / 2
        assert lo <= V[V > 0].min()  # the values from t = 1 on are on the axis
        assert "V_m(x_0) ~ 0" in ax.get_title()
        for ln in ax.lines:
            x = np.asarray(ln.get_xdata(), dtype=float)
            if x.size > 2:
                assert x.min() > 0  # step 0 is not drawn
    finally:
        plt.close(fig)


# --------------------------------------------------------------------------- deep against shallow

def test_deep_vs_shallow_numbers_and_interval():
    arrays, _, _ = _results(2, runs=5)
    out = F.deep_vs_shallow(arrays)
    assert out["available"] and out["runs"] == 5 and out["paired"]
    for n in ("deep", "shallow"):
        e = arrays[n]["x"][:, :-1] - arrays[n]["x_ref"]
        per_run = np.sqrt(np.mean(np.sum(e**2, axis=2), axis=1))
        assert np.allclose(out[n]["per_run"], per_run)
        assert out[n]["rms_tracking"] == pytest.approx(per_run.mean())
        lo, hi = out[n]["ci"]
        assert lo < per_run.mean() < hi
    diff = np.array(out["deep"]["per_run"]) - np.array(out["shallow"]["per_run"])
    from scipy import stats

    half = stats.t.ppf(0.975, 4) * diff.std(ddof=1) / np.sqrt(5)
    assert out["difference"]["ci"] == pytest.approx([diff.mean() - half, diff.mean() + half])
    assert out["difference"]["excludes_zero"] and out["verdict"].startswith("deep lower than shallow")
    assert out["table"]["header"][2] == "95 % CI" and len(out["table"]["rows"]) == 3


def test_deep_vs_shallow_one_run_a_diverged_run_and_a_missing_controller():
    arrays, _, _ = _results(2, runs=1)
    out = F.deep_vs_shallow(arrays)
    assert out["deep"]["ci"] is None and out["difference"]["ci"] is None and "no confidence interval" in out["verdict"]
    arrays, _, _ = _results(2, runs=4)
    arrays["deep"]["x"][2, 30:] = np.nan
    out = F.deep_vs_shallow(arrays)
    assert out["deep"]["diverged_runs"] == [2] and out["difference"]["runs_used"] == 3
    assert np.isinf(out["deep"]["per_run"][2])
    del arrays["shallow"]
    out = F.deep_vs_shallow(arrays)
    assert out == {"available": False, "reason": "no shallow controller in the trajectories"}


def test_deep_mpc_with_frozen_features_has_its_colour_label_and_style_in_every_figure(tmp_path):
    arrays, cert, meta = _results(2)
    arrays["deep_frozen"] = {k: v * 1.3 for k, v in arrays["deep"].items()}
    assert {"tube", "shallow", "deep", "deep_frozen"} <= set(F.COLORS) & set(F.LABELS) & set(F.STYLES)
    assert F.LABELS["deep_frozen"] == "deep MPC, frozen features"
    assert len(set(F.COLORS.values())) == len(F.COLORS)
    names = list(arrays)
    fig = F._paper(F._plt(), arrays, names, [], meta["dt"], "x1", (-1.0, 1.0), {n: 0.1 for n in names})
    try:
        texts = _texts(fig)
        assert "deep MPC, frozen features (observed RMS |x| 0.1" in texts
        assert "deep MPC, frozen features" in fig._suptitle.get_text()
        styles = {ln.get_label().split(" (")[0]: ln.get_linestyle() for ln in fig.axes[0].get_lines()}
        assert styles["deep MPC, frozen features"] == "-." and styles["deep MPC"] == "-"
    finally:
        plt.close(fig)
    _nonblank_png(F.phase_figure(arrays, names, cert, meta, tmp_path / "p.png"))


# --------------------------------------------------------------------------- phase plane: the runs and the panels

def _legend_text(fig) -> str:
    return " ".join(t.get_text().replace("\n", " ") for leg in fig.legends for t in leg.get_texts())


def _run_collections(fig):
    return [c for ax in fig.axes for c in ax.collections if (c.get_gid() or "").startswith("runs:")]


@pytest.mark.parametrize("runs", [3, F.MAX_RUNS_DRAWN + 10])
def test_phase_draws_every_run_up_to_the_cap_and_the_legend_says_which(runs):
    arrays, cert, meta = _results(2, runs=runs, T=30)
    fig = F._phase(F._plt(), arrays, list(arrays), cert, meta)
    try:
        text = _legend_text(fig)
        drawn = min(runs, F.MAX_RUNS_DRAWN)
        for coll in _run_collections(fig):
            assert len(coll.get_segments()) == drawn
        for n in arrays:
            if runs <= F.MAX_RUNS_DRAWN:
                assert f"{F.LABELS[n]}: observed, all {runs} runs" in text
            else:
                assert f"{F.LABELS[n]}: observed, runs 0 to {drawn - 1}, the first {drawn} of {runs}" in text
        assert " of 12 " not in text and "12 of" not in text
    finally:
        plt.close(fig)


def _named(title: str) -> list[str]:
    """The items a zoom panel's title names: 'zoom (8.4x) on the runs, Z and X_c(0)' -> ['the runs', 'Z', 'X_c(0)']."""
    what = title.replace("\n", " ").split(" on ", 1)[1]
    head, _, last = what.rpartition(" and ")
    return [w for w in head.split(", ") if w] + [last] if head else [last]


def _pixel_box(ax, xy):
    pts = ax.transData.transform(np.asarray(xy, dtype=float))
    return pts.min(axis=0), pts.max(axis=0)


def _check_panels_show_what_they_name(fig, cert_sets_names):
    """Every zoom panel shows each item its title names inside its axes, spanning a visible share of it; an overview
    shows X at a visible size; no panel carries an annotation."""
    fig.canvas.draw()
    zooms = 0
    for ax in fig.axes:
        if not ax.axison:
            continue
        assert not ax.texts, [t.get_text() for t in ax.texts]  # no 'too small to see here' pointing at nothing
        title = ax.get_title().replace("\n", " ")
        w, h = ax.bbox.width, ax.bbox.height
        sets = {a.get_gid()[4:]: a for a in ax.patches if (a.get_gid() or "").startswith("set:")}
        if "zoom (" in title:
            zooms += 1
            for item in _named(title):
                if item == "the runs":
                    pts = np.vstack([np.vstack(c.get_segments()) for c in ax.collections
                                     if (c.get_gid() or "").startswith("runs:")])
                    pts = pts[np.all(np.isfinite(pts), axis=1)]
                else:
                    key = cert_sets_names[item]
                    pts = sets[key].get_xy()
                lo, hi = _pixel_box(ax, pts)
                assert _inside(ax, pts, 1e-6), (title, item)
                assert max((hi[0] - lo[0]) / w, (hi[1] - lo[1]) / h) >= F.VISIBLE * 0.99, (title, item)
        if "every set drawn" in title:
            lo, hi = _pixel_box(ax, sets["X"].get_xy())
            assert max((hi[0] - lo[0]) / w, (hi[1] - lo[1]) / h) >= 1 / (1.1 * F.OVERVIEW_MAX), title
    return zooms


NAMES = {"X": "X", "X_r": "X_r", "Z": "Z", "S": "S_direct", "Z of A_0": "Z_direct", "X_f": "X_f", "X_c(0)": "X_c",
         "X_c_bar(0)": "X_c_bar"}


@pytest.mark.parametrize("d", [2, 3])
def test_phase_zooms_on_the_runs_and_every_panel_shows_what_its_title_names(d):
    arrays, cert, meta = _results(d)
    for a in arrays.values():  # runs spanning a tenth of X or so, as wing rock's
        a["x"] = 0.3 * a["x"]
    fig = F._phase(F._plt(), arrays, list(arrays), cert, meta)
    try:
        titles = " ".join(ax.get_title().replace("\n", " ") for ax in fig.axes)
        assert titles.count("on the runs") == len(F._pairs(d))  # the runs span a small part of X: a panel on them
        assert _check_panels_show_what_they_name(fig, NAMES) >= 2 * len(F._pairs(d))  # the runs, and the tiny Z
    finally:
        plt.close(fig)


@pytest.mark.parametrize("d", [2, 3])
def test_a_set_far_beyond_X_gets_no_panel_of_its_own_and_the_legend_gives_its_width(d):
    arrays, cert, meta = _results(d)
    sets = cert["sets"]
    sets["X_c_bar"]["level"] = 3e6  # about a thousand times the width of X
    sets["X_c_bar"].pop("boundary", None)
    fig = F._phase(F._plt(), arrays, list(arrays), cert, meta)
    try:
        titles = " ".join(ax.get_title() for ax in fig.axes)
        assert "every set" not in titles  # the overview would show X_c_bar(0) alone
        assert "set:X_c_bar" not in {a.get_gid() for ax in fig.axes for a in ax.patches}
        text = _legend_text(fig)
        assert "X_c_bar(0) inside {x'Px <= 3e+06}" in text and "not drawn: it spans" in text
        assert "x the width of X" in text and ("on (x1, x2)" in text) == (d > 2)
        _check_panels_show_what_they_name(fig, NAMES)
    finally:
        plt.close(fig)


def test_phase_legend_says_what_is_sound_and_what_is_observed():
    arrays, cert, meta = _results(2)
    cert["transient"] = {"tube": {"run": 0, "steps": 3, "proven": True, "nominal": [[0.1, 0.1]] * 4,
                                  "half_widths": [[0.01, 0.01]] * 4}}
    fig = F._phase(F._plt(), arrays, list(arrays), cert, meta)
    try:
        text = _legend_text(fig)
        assert "X_c(0) = {V_m <= 0.5} (sound level;" in text and "X_c_bar(0) = {V_m <= 300} (sound level;" in text
        assert "transient of run 0, sound: the proven reachable boxes" in text
        assert "X (the state constraints of the config)" in text
        assert all(f"{F.LABELS[n]}: observed" in text for n in arrays)
    finally:
        plt.close(fig)
    fig = F._value(F._plt(), arrays["deep"], "deep", cert, meta)
    try:
        labels = " ".join(t.get_text().replace("\n", " ") for leg in fig.legends for t in leg.get_texts())
        assert "c = 0.5 (sound value;" in labels and "c_bar = 300 (sound value;" in labels
        assert "V_m(x_t), observed: all 3 runs" in labels
    finally:
        plt.close(fig)


def _one_state_results(state: str = "x1"):
    """``_results(2)`` cut to its first state: X = [-1, 1], X_r = [-0.8, 0.8], Z = [-0.01, 0.01], Q_f = 2 and the
    ellipsoids of X_c and X_c_bar the interval of ``2 x^2 <= level`` (X_c_bar: +-12.2, six times X's half width)."""
    arrays, cert, meta = _results(2)
    for a in arrays.values():
        a["x"], a["x_ref"] = a["x"][:, :, :1], a["x_ref"][:, :, :1]
    meta.update(x_min=meta["x_min"][:1], x_max=meta["x_max"][:1], states=[state])
    s = cert["sets"]
    s.update(X_r={"A": [[1.0], [-1.0]], "b": [0.8, 0.8]}, Z={"A": [[1.0], [-1.0]], "b": [0.01, 0.01]}, direct={})
    s["X_f"]["Q_f"] = [[2.0]]
    for k in ("X_c", "X_c_bar"):
        s[k] = {"level": s[k]["level"], "outer_ellipsoid": [[2.0]]}
    return arrays, cert, meta


def test_one_state_axis_frames_X_and_the_runs_and_names_an_interval_far_beyond():
    arrays, cert, meta = _one_state_results()
    fig = F._phase(F._plt(), arrays, list(arrays), cert, meta)
    try:
        (ax,) = fig.axes
        lo, hi = ax.get_ylim()
        assert -1.2 < lo < -1.0 and 1.0 < hi < 1.2  # X and the runs, not X_c_bar(0)
        text = _legend_text(fig)
        assert "X_c_bar(0), sound level 300: [-12.2, 12.2] (beyond the axis)" in text
        assert "X_c(0), sound level 0.5: [-0.5, 0.5]" in text and "X_c(0), sound level 0.5: [-0.5, 0.5] (" not in text
        assert all(f"{F.LABELS[n]}: observed, all 3 runs" in text for n in arrays)
    finally:
        plt.close(fig)


def test_DEEPMPC_FIGURES_0_draws_none_and_the_report_says_so_and_a_bad_value_is_exit_2_before_any_work(
        tmp_path, monkeypatch, capsys):
    """``DEEPMPC_FIGURES=0``: certify writes the data files and a report without figures that says why; ``report
    DIR`` with ``1`` draws them from the saved files; any other value is one line naming the variable, exit 2,
    and no output folder."""
    from deepmpc_verify.cli import main
    from deepmpc_verify.reporting import FIGURES_OFF
    from tests.conftest import small_config

    cfg = small_config(tmp_path, steps=30, runs=1)
    out = tmp_path / "out"
    monkeypatch.setenv("DEEPMPC_FIGURES", "0")
    main(["certify", str(cfg), "--out", str(out), "--quiet"])
    assert not list(out.glob("*.png")) and (out / "certificate.json").exists()
    md = (out / "report.md").read_text()
    assert FIGURES_OFF in md and "fig_" not in md
    monkeypatch.setenv("DEEPMPC_FIGURES", "1")
    assert main(["report", str(out)]) == 0
    drawn = {p.name for p in out.glob("fig_*.png")}
    assert {"fig_states.png", "fig_phase.png", "fig_value.png"} <= drawn
    md = (out / "report.md").read_text()
    assert FIGURES_OFF not in md and "fig_phase.png" in md
    capsys.readouterr()
    for bad in ("yes", "2", "off"):
        monkeypatch.setenv("DEEPMPC_FIGURES", bad)
        assert main(["certify", str(cfg), "--out", str(tmp_path / bad), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err == f"error: DEEPMPC_FIGURES: expected 0 (no figures) or 1, got {bad!r}\n"
        assert not (tmp_path / bad).exists()
    # The API refuses it before any work too (a folder it would write into).
    import deepmpc_verify
    from deepmpc_verify.config import ConfigError

    monkeypatch.setattr("deepmpc_verify.pipeline.design", lambda *a, **k: pytest.fail("work began"))
    with pytest.raises(ConfigError, match="^DEEPMPC_FIGURES: expected 0"):
        deepmpc_verify.certify(cfg, out=tmp_path / "api")
    assert not (tmp_path / "api").exists()
