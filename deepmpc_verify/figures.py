"""Figures of a simulation: the paper's roll-angle figure, inputs, learned disturbance, phase plane, value.

Everything here is drawn from saved data only (``certificate.json``, ``simulation.json``,
``trajectories.npz``), so ``deepmpc-verify report DIR`` redraws it.

The phase plane draws every set of the certificate (``X``, ``X_r``, ``Z``, the direct
route's ``S`` and ``Z``, ``X_f``, ``X_c(0)``, ``X_c_bar(0)``) with exact 2-D projections
(:func:`project_box`, :func:`project_ellipsoid`, :func:`project_polytope`) when the plant has
more than two states, one row of panels per pair of states, zoomed panels on the runs and on
the sets far smaller than ``X``, and an overview panel when one is far larger (a set too large
for any panel to show ``X`` beside it is named in the legend with its width instead).

Each figure has a builder returning the ``Figure`` and is drawn by :func:`render_png` (constrained
layout; nothing it draws lies outside the canvas). Every label says what a number is: observed
along the runs, a constraint of the config, a sound bound or value, or an empirical estimate.

Every set and number is taken as the certificate may hold it: null, empty, not finite,
degenerate. A set that cannot be drawn (null, empty, unbounded, a singular or indefinite
ellipsoid matrix, numbers that are not finite) is named in the legend with the reason; a flat
set (a segment or a point) is drawn as such; a one-state design gets intervals over time.
"""

from __future__ import annotations

import math
import textwrap
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

COLORS = {"tube": "#1f77b4", "shallow": "#ff7f0e", "deep": "#2ca02c", "deep_frozen": "#8c564b"}
LABELS = {"tube": "tube MPC", "shallow": "shallow MPC", "deep": "deep MPC", "deep_frozen": "deep MPC, frozen features"}
#: Line styles per controller: shallow wide and dashed under a narrower solid deep, so neither hides the other;
#: deep with frozen features (the ablation: its hidden layers never retrained) dash-dotted between them.
STYLES = {"tube": {"lw": 1.6, "ls": "-", "zorder": 3}, "shallow": {"lw": 2.8, "ls": (0, (5, 2)), "zorder": 2},
          "deep": {"lw": 1.3, "ls": "-", "zorder": 4}, "deep_frozen": {"lw": 1.8, "ls": "-.", "zorder": 3.5}}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 10})
    return plt


#: How far (pixels) a drawn text may reach past the canvas before :func:`render_png` enlarges the figure.
FIT_SLACK_PX = 0.5


def _fit_canvas(fig) -> bool:
    """Enlarge ``fig`` by what its drawn artists reach past the canvas (``Figure.get_tightbbox``: tick labels, axis
    labels, titles, legends, the suptitle, annotations); True when it grew. Constrained layout keeps every label
    inside when there is room; this is for the rest (a legend taller than the figure, a title wider than it)."""
    renderer = fig.canvas.get_renderer()
    tight = fig.get_tightbbox(renderer)
    w, h = fig.get_size_inches()
    tol, pad = FIT_SLACK_PX / fig.dpi, 4.0 / fig.dpi
    left, right = max(0.0, -tight.x0), max(0.0, tight.x1 - w)
    bottom, top = max(0.0, -tight.y0), max(0.0, tight.y1 - h)
    if max(left, right, bottom, top) <= tol:
        return False
    grow_w = left + right + 2 * pad if max(left, right) > tol else 0.0
    grow_h = bottom + top + 2 * pad if max(bottom, top) > tol else 0.0
    fig.set_size_inches(math.ceil((w + grow_w) * fig.dpi) / fig.dpi, math.ceil((h + grow_h) * fig.dpi) / fig.dpi)
    return True


def render_png(fig) -> bytes:
    """The PNG of ``fig``: laid out (constrained layout), grown until every drawn text lies inside the canvas
    (:func:`_fit_canvas`), drawn once more only when it grew, and encoded from the canvas (no second draw
    by ``savefig``). The one place every figure of this module is drawn."""
    import io

    from matplotlib.image import imsave

    fig.canvas.draw()
    for _ in range(3):
        if not _fit_canvas(fig):
            break
        fig.canvas.draw()
    buf = io.BytesIO()
    imsave(buf, np.asarray(fig.canvas.buffer_rgba()), format="png", dpi=fig.dpi)
    return buf.getvalue()


def _save(fig, path: Path) -> Path:
    """Draw ``fig`` (:func:`render_png`), write it atomically (no half-written image on a crash) and close it."""
    from .output import write_bytes

    try:
        write_bytes(Path(path), render_png(fig))
    finally:
        _plt().close(fig)
    return Path(path)


def _wrap(ax, text: str, fontsize: float, share: float = 1.0) -> str:
    """``text`` wrapped at spaces to the width of ``ax`` (times ``share``) as drawn at ``fontsize`` points, each line of
    ``text`` wrapped alone; a number is never split from its unit (`` %``)."""
    from matplotlib.font_manager import FontProperties

    fig = ax.get_figure()
    renderer = fig.canvas.get_renderer()
    limit = ax.get_position().width * fig.bbox.width * share
    prop = FontProperties(size=fontsize)

    def width(line: str) -> float:
        return renderer.get_text_width_height_descent(line, prop, ismath=False)[0]

    out = []
    for para in text.split("\n"):
        words = para.replace(" %", "\u00a0%").split(" ")
        line = words[0]
        for word in words[1:]:
            if width(line + " " + word) <= limit:
                line += " " + word
            else:
                out.append(line)
                line = word
        out.append(line)
    return "\n".join(out)


def _time(steps: int, dt: float | None) -> tuple[np.ndarray, str]:
    t = np.arange(steps)
    dt = _scalar(dt)
    if dt is None or not dt > 0 or not math.isfinite(dt * max(steps - 1, 1)):  # no usable step: the step index
        return t, "step t"
    return t * dt, "time (s)"


def _scalar(v) -> float | None:
    """``v`` as a finite float, else None (null, a boolean, not a number, not finite)."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        return None
    try:
        f = float(v)
    except OverflowError:
        return None
    return f if math.isfinite(f) else None


def _array(v, ndim: int | None = None) -> np.ndarray | None:
    """``v`` as a non-empty float array of finite numbers with ``ndim`` dimensions, else None."""
    if v is None or isinstance(v, (bool, str, dict)):
        return None
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return None
    if (ndim is not None and a.ndim != ndim) or a.size == 0 or not np.all(np.isfinite(a)):
        return None
    return a


def _nanstats(data: np.ndarray):
    """Mean and 10-90 % percentiles over runs (axis 0), NaN-aware and quiet on all-NaN columns."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns after a divergence
        gaps = bool(np.isnan(data).any())
        mean = np.nanmean(data, axis=0) if gaps else data.mean(axis=0)
        if data.shape[0] > 1:  # nanpercentile goes column by column: only where a run has diverged
            lo, hi = (np.nanpercentile if gaps else np.percentile)(data, [10, 90], axis=0)
        else:
            lo = hi = mean
    return mean, lo, hi


def _band(ax, t, data, color, label, **style):
    """Mean over runs with the 10-90 % band (data: runs x T; NaN after a divergence)."""
    mean, lo, hi = _nanstats(data)
    kw = {"lw": 1.6, **style}
    ax.plot(t, mean, color=color, label=label, **kw)
    if data.shape[0] > 1:
        ax.fill_between(t, lo, hi, color=color, alpha=0.2, lw=0, zorder=kw.get("zorder", 2) - 0.5)
    return mean, lo, hi


def _switch_lines(ax, switches, dt, t_end) -> int:
    """Dotted vertical lines at the switch instants inside the time axis; returns how many were drawn."""
    n = 0
    for s in switches or []:
        ts = s * dt if dt else s
        if 0 < ts <= t_end:
            ax.axvline(ts, color="0.4", lw=0.8, ls=":", zorder=0, gid="switch")
            n += 1
    return n


def _title(ax, head: str, sub: str = "", fontsize: float = 9) -> None:
    """A panel title, the second part below the first, both wrapped to the panel's width."""
    ax.set_title(_wrap(ax, head + ("\n" + sub if sub else ""), fontsize), fontsize=fontsize)


def _finite_limits(*arrays, pad: float = 0.08, include: tuple[float, ...] = ()) -> tuple[float, float] | None:
    vals = [np.asarray(a, dtype=float).ravel() for a in arrays] + [np.asarray(include, dtype=float)]
    v = np.concatenate(vals)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    lo, hi = float(v.min()), float(v.max())
    span = hi - lo if hi > lo else max(abs(hi), 1e-12)
    return lo - pad * span, hi + pad * span


# --------------------------------------------------------------------------- deep against shallow

def _per_run_rms(arr: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per run: RMS over ``t = 0..T-1`` of ``|x_t - x^r_t|_2`` and RMS over ``t = 0..T`` of ``|x_t|_2``.

    The same definitions as :func:`deepmpc_verify.simulation.rms_tracking` and
    ``Trajectory.rms_state``; a run with a non-finite state (diverged) gets ``inf``.
    """
    x = np.asarray(arr["x"], dtype=float)
    xr = np.asarray(arr["x_ref"], dtype=float)
    T = xr.shape[1]
    with np.errstate(invalid="ignore", over="ignore"):
        track = np.sqrt(np.mean(np.sum((x[:, :T] - xr) ** 2, axis=2), axis=1))
        state = np.sqrt(np.mean(np.sum(x**2, axis=2), axis=1))
    bad = ~np.all(np.isfinite(x), axis=(1, 2))
    track[bad] = np.inf
    state[bad] = np.inf
    return track, state


def _mean_ci(v: np.ndarray, level: float = 0.95) -> tuple[float, float, list[float] | None]:
    """Mean, sample std and the two-sided Student-t confidence interval of the mean (None for one value):
    :func:`deepmpc_verify.ablation.mean_ci` as a tuple."""
    from .ablation import mean_ci

    d = mean_ci(v, level)
    return d["mean"], d["std"], d["ci"]


def deep_vs_shallow(arrays: dict, deep: str = "deep", shallow: str = "shallow", level: float = 0.95) -> dict:
    """Deep against shallow MPC from the saved trajectories: RMS tracking error with a confidence interval.

    Per run ``r`` the RMS tracking error ``e_r = sqrt(mean_t |x_t - x^r_t|_2^2)`` (``t = 0..T-1``, the
    reference ``x^r`` is ``arrays[name]["x_ref"]``) and the RMS state ``sqrt(mean_t |x_t|_2^2)``.  Run
    ``r`` of both controllers sees the same noise (the seeds depend on the run only), so the difference
    is paired: ``deep_r - shallow_r``.  Intervals are two-sided Student-t intervals of the mean over runs
    (None with one run).  Diverged runs (a non-finite state) are listed and left out of the means.

    Returns ``{"available": False, "reason": ...}`` when a controller is missing, else::

        {"available": True, "level": 0.95, "runs": n, "paired": True,
         "metric": "...",
         "deep" / "shallow": {"rms_tracking": mean, "std": s, "ci": [lo, hi] | None,
                              "per_run": [...], "diverged_runs": [...],
                              "rms_state": mean of the RMS state},
         "difference": {"mean": m, "std": s, "ci": [lo, hi] | None, "relative": m / shallow mean,
                        "runs_used": k, "excludes_zero": bool},
         "verdict": "deep lower than shallow: ..." | "deep higher ..." | "no difference shown ...",
         "table": {"header": [...], "rows": [[...], ...]}}   # strings, ready to print
    """
    missing = [n for n in (deep, shallow) if n not in arrays]
    if missing:
        return {"available": False, "reason": f"no {' and no '.join(missing)} controller in the trajectories"}
    track, state = {}, {}
    for n in (deep, shallow):
        track[n], state[n] = _per_run_rms(arrays[n])
    runs = min(track[deep].size, track[shallow].size)
    out: dict = {"available": True, "level": level, "runs": int(runs), "paired": True,
                 "metric": "per run: RMS over t of |x_t - x^r_t|_2 (tracking error of the governor's reference)"}
    pct = f"{100 * level:g} %"
    rows = []
    for n in (deep, shallow):
        ok = np.isfinite(track[n])
        mean, sd, ci = _mean_ci(track[n][ok], level)
        out[n] = {"rms_tracking": mean, "std": sd, "ci": ci, "per_run": [float(v) for v in track[n]],
                  "diverged_runs": [int(r) for r in np.flatnonzero(~ok)],
                  "rms_state": float(np.mean(state[n][ok])) if ok.any() else float("nan")}
        rows.append([LABELS.get(n, n), _fmt(mean), _fmt_ci(ci), _fmt(out[n]["rms_state"]), str(int(ok.sum())),
                     ", ".join(map(str, out[n]["diverged_runs"])) or "none"])
    both = np.isfinite(track[deep][:runs]) & np.isfinite(track[shallow][:runs])
    diff = track[deep][:runs][both] - track[shallow][:runs][both]
    mean, sd, ci = _mean_ci(diff, level)
    ref = out[shallow]["rms_tracking"]
    excl = bool(ci is not None and (ci[0] > 0 or ci[1] < 0))
    out["difference"] = {"mean": mean, "std": sd, "ci": ci, "relative": mean / ref if ref and np.isfinite(ref) else None,
                         "runs_used": int(both.sum()), "excludes_zero": excl}
    if ci is None:
        verdict = f"no confidence interval from {int(both.sum())} run(s): deep - shallow = {_fmt(mean)}"
    elif excl:
        word = "lower" if mean < 0 else "higher"
        verdict = (f"deep {word} than shallow: deep - shallow = {_fmt(mean)} ({pct} CI {_fmt_ci(ci)}, "
                   f"{_fmt_pct(out['difference']['relative'])} of shallow)")
    else:
        verdict = f"no difference shown: deep - shallow = {_fmt(mean)}, {pct} CI {_fmt_ci(ci)} contains 0"
    out["verdict"] = verdict
    rows.append(["deep - shallow (paired)", _fmt(mean), _fmt_ci(ci),
                 _fmt(out[deep]["rms_state"] - out[shallow]["rms_state"]), str(int(both.sum())), ""])
    out["table"] = {"header": ["controller", "RMS |x - x^r| (mean over runs)", f"{pct} CI", "RMS |x|", "runs", "diverged runs"],
                    "rows": rows}
    return out


def _fmt(v) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{v:.4g}"


def _fmt_ci(ci) -> str:
    return "—" if ci is None else f"[{ci[0]:.4g}, {ci[1]:.4g}]"


def _fmt_pct(v) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{100 * v:+.1f} %"


def _tracking_error(arr: dict) -> np.ndarray:
    """``|x_t - x^r_t|_2`` per run and step (runs x T)."""
    x = np.asarray(arr["x"], dtype=float)
    xr = np.asarray(arr["x_ref"], dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        return np.linalg.norm(x[:, : xr.shape[1]] - xr, axis=2)


def paper_figure(arrays: dict, names: list[str], switches: list[int], dt: float | None,
                 state_name: str, x_bounds: tuple[float, float], path: Path, rms: dict[str, float]) -> Path:
    """The paper's Fig. 1 (first state over time per controller), the tracking error, and deep - shallow.

    Panels: (1) the first state, mean and 10-90 % band over runs; (2) the tracking error
    ``|x_t - x^r_t|`` (the reference is the governor's, the same for every controller,
    so this is what the controllers differ in); (3), with both deep and shallow MPC, the paired
    per-run difference deep - shallow of ``|x_t|`` with its band, and the RMS tracking-error
    difference with a 95 % confidence interval (:func:`deep_vs_shallow`) in its title.
    Limits follow the data; switch lines are drawn (and mentioned) only when there are switches.
    """
    return _save(_paper(_plt(), arrays, names, switches, dt, state_name, x_bounds, rms), path)


def _paper(plt, arrays: dict, names: list[str], switches: list[int], dt: float | None,
           state_name: str, x_bounds: tuple[float, float], rms: dict[str, float]):
    have_pair = "deep" in names and "shallow" in names and "x_ref" in arrays["deep"] and "x_ref" in arrays["shallow"]
    has_ref = all("x_ref" in arrays[n] for n in names)
    nrows = 1 + has_ref + have_pair
    fig, axes = plt.subplots(nrows, 1, figsize=(8.4, 2.35 + 2.05 * nrows), sharex=True, squeeze=False,
                             layout="constrained", height_ratios=[1.4] + [1.0] * (nrows - 1))
    axes = axes[:, 0]
    ax = axes[0]
    track_rms = {n: _per_run_rms(arrays[n])[0] for n in names} if has_ref else {}
    shown = []
    t_end = 0.0
    for n in names:
        x = np.asarray(arrays[n]["x"], dtype=float)[:, :, 0]
        t, tlabel = _time(x.shape[1], dt)
        t_end = max(t_end, float(t[-1]))
        r = rms.get(n)
        parts = [f"observed RMS |x| {r:.3g}" if (r is not None and np.isfinite(r)) else "diverged"]
        if has_ref:
            tr = track_rms[n][np.isfinite(track_rms[n])]
            if tr.size:
                parts.append(f"RMS |x - x^r| {tr.mean():.3g}")
        _, lo, hi = _band(ax, t, x, COLORS.get(n), f"{LABELS.get(n, n)} ({', '.join(parts)})", **STYLES.get(n, {}))
        shown += [lo, hi]
    lo_x, hi_x = x_bounds
    lim = _finite_limits(*shown, include=(0.0,))
    if lim:
        ax.set_ylim(*lim)
        for b in (lo_x, hi_x):
            if lim[0] <= b <= lim[1]:
                ax.axhline(b, color="r", lw=0.9, ls="--", gid="x_bound")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_ylabel(f"{state_name} (rad)" if "angle" in state_name else state_name)
    nsw = 0
    for a in axes:
        nsw = _switch_lines(a, switches, dt, t_end)
    note = f"X (the state constraints): [{lo_x:.3g}, {hi_x:.3g}] along {state_name}"
    if not (lim and lim[0] <= lo_x and hi_x <= lim[1]):
        first = np.concatenate([np.asarray(arrays[n]["x"], dtype=float)[:, :, 0].ravel() for n in names])
        first = first[np.isfinite(first)]
        note += (f", outside the axis (every run observed in [{first.min():.3g}, {first.max():.3g}])" if first.size
                 else ", outside the axis")
    if nsw:
        note += f"; dotted lines: the {nsw} switches of the uncertainty"
    _title(ax, f"{state_name} over time, observed: mean and 10-90 % band over {x.shape[0]} run(s)", note)
    ax.legend(loc="upper right", fontsize=7.5, framealpha=0.9)
    k = 1
    if has_ref:
        ax = axes[k]
        k += 1
        shown = []
        for n in names:
            e = _tracking_error(arrays[n])
            t, _ = _time(e.shape[1], dt)
            _, lo, hi = _band(ax, t, e, COLORS.get(n), LABELS.get(n, n), **STYLES.get(n, {}))
            shown += [lo, hi]
        pos = np.concatenate([np.ravel(v)[1:] for v in shown])
        pos = pos[np.isfinite(pos) & (pos > 0)]
        means = [float(np.mean(v[np.isfinite(v)])) for v in track_rms.values() if np.isfinite(v).any()]
        logscale = pos.size > 0 and len(means) > 1 and min(means) > 0 and max(means) > 5 * min(means)
        if logscale:  # tube's error far above the learners': a log axis shows both
            ax.set_yscale("log")
            ax.set_ylim(max(pos.min(), 1e-3 * pos.max()) / 1.5, pos.max() * 1.5)
        else:
            lim = _finite_limits(*shown, include=(0.0,))
            if lim:
                ax.set_ylim(max(lim[0], 0.0), lim[1])
        ax.set_ylabel("|x_t - x^r_t|")
        _title(ax, "Tracking error |x_t - x^r_t| of the governor's reference x^r" + (" (log axis)" if logscale else ""),
               "observed: mean and 10-90 % band; what the controllers differ in (|x_t| is dominated by the governor's "
               "transient, the same for all)")
        ax.legend(loc="upper right", fontsize=7.5, framealpha=0.9)
    if have_pair:
        ax = axes[k]
        xd = np.linalg.norm(np.asarray(arrays["deep"]["x"], dtype=float), axis=2)
        xs = np.linalg.norm(np.asarray(arrays["shallow"]["x"], dtype=float), axis=2)
        runs = min(xd.shape[0], xs.shape[0])
        diff = xd[:runs] - xs[:runs]
        t, _ = _time(diff.shape[1], dt)
        _, lo, hi = _band(ax, t, diff, "#6a3d9a", "deep - shallow, |x_t| (same noise per run)", lw=1.4)
        ax.axhline(0, color="k", lw=0.7)
        lim = _finite_limits(lo, hi, include=(0.0,))
        if lim:
            ax.set_ylim(*lim)
        ds = deep_vs_shallow(arrays)
        _title(ax, "Deep - shallow of |x_t|, observed, paired by run (run r of both sees the same noise)",
               f"RMS tracking error over {runs} run(s), the interval empirical (Student-t over the runs): {ds['verdict']}")
        ax.set_ylabel("deep - shallow\n|x_t|")
        ax.legend(loc="upper right", fontsize=7.5, framealpha=0.9)
    axes[-1].set_xlabel(tlabel)
    others = [LABELS.get(n, n) for n in names if n != "deep"]
    head = "Deep MPC against " + ("; ".join(others) or "nothing else")
    fig.suptitle("Deep MPC against shallow and tube MPC" if set(names) == {"deep", "shallow", "tube"} else head,
                 fontsize=11)
    return fig
def inputs_figure(arrays: dict, names: list[str], dt: float | None, u_max: np.ndarray,
                  ua_max: dict[str, np.ndarray], input_names: list[str], path: Path) -> Path:
    """Applied input ``u`` and adaptive input ``u^a`` per controller, with the bounds."""
    return _save(_inputs(_plt(), arrays, names, dt, u_max, ua_max, input_names), path)


def _inputs(plt, arrays: dict, names: list[str], dt: float | None, u_max: np.ndarray,
            ua_max: dict[str, np.ndarray], input_names: list[str]):
    """One row per controller, one column per input: ``u`` and ``u^a`` observed (mean and 10-90 % band over the
    runs), ``|u_i| <= u_max_i`` (the constraint) and ``|u^a_i| <= u^a_max_i = W_bar_i sigma`` (the sound bound
    the projection of the adaptive law keeps). The controller is each row's title, the input its y-label."""
    m = len(input_names)
    fig, axes = plt.subplots(len(names), m, figsize=(7.5 * max(1, m) ** 0.6 + 2.4, 0.7 + 2.3 * len(names)),
                             squeeze=False, sharex=True, layout="constrained")
    for r, n in enumerate(names):
        for i in range(m):
            ax = axes[r, i]
            u = arrays[n]["u"][:, :, i]
            ua = arrays[n]["u_a"][:, :, i]
            t, tlabel = _time(u.shape[1], dt)
            which = f"{input_names[i]}: " if m > 1 else ""
            _band(ax, t, u, "0.2", "u, observed (mean, 10-90 % band)")
            bound = _scalar(_item(u_max, i))
            if bound is not None:
                ax.axhline(bound, color="r", lw=0.8, label=f"{which}|u| <= u_max = {bound:.3g} (constraint)")
                ax.axhline(-bound, color="r", lw=0.8)
            if np.any(ua != 0):
                _band(ax, t, ua, COLORS.get(n, "C3"), "u^a, observed")
                bound = _scalar(_item(ua_max.get(n), i))
                if bound is not None:
                    ax.axhline(bound, color=COLORS.get(n, "C3"), lw=0.8, ls="--",
                               label=f"{which}|u^a| <= {bound:.3g} (sound bound: the projection)")
                    ax.axhline(-bound, color=COLORS.get(n, "C3"), lw=0.8, ls="--")
            ax.set_title(LABELS.get(n, n) + (f": {input_names[i]}" if m > 1 else ""), fontsize=9, loc="left")
            ax.set_ylabel(input_names[i], fontsize=8)
            if i == m - 1:  # beside the row: inside, it would hide the bounds
                ax.legend(*_row_legend(axes[r]), loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7,
                          borderaxespad=0.0)
            if r == len(names) - 1:
                ax.set_xlabel(tlabel)
    fig.suptitle("Inputs: applied u and adaptive u^a, observed over the runs, with their bounds", fontsize=10)
    return fig


def _row_legend(axes) -> tuple[list, list[str]]:
    """The handles and labels of a row of panels, each label once, wrapped (a legend beside the row)."""
    seen: dict[str, object] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, h)
    return list(seen.values()), [textwrap.fill(lab, 30) for lab in seen]


def _item(v, i: int):
    """``v[i]`` of a recorded vector, or None (no vector, too short)."""
    try:
        return v[i]
    except (TypeError, IndexError, KeyError):
        return None


def learned_figure(arrays: dict, names: list[str], dt: float | None, input_names: list[str], path: Path) -> Path | None:
    """The learned ``-u^a`` against the true ``h`` (without noise) for the learning controllers."""
    fig = _learned(_plt(), arrays, names, dt, input_names)
    return None if fig is None else _save(fig, path)


def _learned(plt, arrays: dict, names: list[str], dt: float | None, input_names: list[str]):
    """One row per learning controller (its name the row's title), one column per input; None without one."""
    learners = [n for n in names if n != "tube"]
    if not learners:
        return None
    m = len(input_names)
    fig, axes = plt.subplots(len(learners), m, figsize=(7.5 * max(1, m) ** 0.6, 0.7 + 2.4 * len(learners)),
                             squeeze=False, sharex=True, layout="constrained")
    for r, n in enumerate(learners):
        for i in range(m):
            ax = axes[r, i]
            h = arrays[n]["h_det"][:, :, i]
            ua = arrays[n]["u_a"][:, :, i]
            t, tlabel = _time(h.shape[1], dt)
            ax.plot(t, h.mean(axis=0), color="k", lw=1.2, label="true h without noise (the simulator's model)")
            _band(ax, t, -ua, COLORS.get(n, "C3"), "learned -u^a, observed (mean, 10-90 % band)")
            ax.set_title(LABELS.get(n, n) + (f": {input_names[i]}" if m > 1 else ""), fontsize=9, loc="left")
            ax.set_ylabel(input_names[i], fontsize=8)
            if r == 0:
                ax.legend(loc="upper right", fontsize=7, framealpha=0.9)
            if r == len(learners) - 1:
                ax.set_xlabel(tlabel)
    fig.suptitle("What the network learned: -u^a against the true uncertainty h", fontsize=10)
    return fig


# --------------------------------------------------------------------------- training of the hidden layers

#: The losses of a retraining (``run.json: training_events``), drawn by :func:`training_figure`.
TRAINING_LOSSES = ("loss_before", "loss_after", "loss_floor", "loss_floor_reachable")
#: The fractions of :func:`training_summary`: name, then (numerator, denominator) as differences of losses.
GAP_FRACTIONS = {
    "gap_closed": (("loss_before", "loss_after"), ("loss_before", "loss_floor")),
    "reachable_gap_closed": (("loss_before", "loss_after"), ("loss_before", "loss_floor_reachable")),
    "reachable_share": (("loss_before", "loss_floor_reachable"), ("loss_before", "loss_floor")),
}


def _num(v) -> float:
    """A recorded value as a float: NaN for None, a non-number or a non-finite value."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        return float("nan")
    v = float(v)
    return v if math.isfinite(v) else float("nan")


def _event_list(runs) -> list[list[dict]]:
    """The runs of one controller's events, each a list of event dicts (None or damaged entries dropped)."""
    return [[e for e in (run or []) if isinstance(e, dict)] for run in (runs or []) if isinstance(run, (list, type(None)))]


def _fraction(cols: dict[str, np.ndarray], prefix: str, num: tuple[str, str], den: tuple[str, str]) -> dict:
    """Median over events of ``(num[0] - num[1]) / (den[0] - den[1])`` (losses with ``prefix``), from the
    events' columns (:func:`_columns`).

    Events missing one of the values are not counted; events whose denominator (the gap) is ``<= 0``
    (nothing left to learn, or a floor above the loss) are left out and counted in ``left_out``.
    """
    a, b, c, d = (cols[prefix + k] for k in (*num, *den))
    known = np.isfinite(a) & np.isfinite(b) & np.isfinite(c) & np.isfinite(d)
    gap = c - d
    used = known & (gap > 0)
    vals = (a[used] - b[used]) / gap[used]
    return {"median": float(np.median(vals)) if vals.size else None, "events": int(vals.size),
            "left_out": int(np.count_nonzero(known & ~(gap > 0)))}


def _columns(flat: list[dict], keys) -> dict[str, np.ndarray]:
    """Each key's values over the events as a float array (:func:`_num`: NaN where missing or not a number)."""
    return {k: np.array([_num(e.get(k)) for e in flat], dtype=float) for k in keys}


def _column_median(v: np.ndarray) -> float | None:
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.1f} %"


def _training_reading(c: dict) -> str:
    tr = c["training"]
    closed, share = tr["gap_closed"]["median"], tr["reachable_share"]["median"]
    if closed is None:
        return "no retraining has its losses and the smooth fit's floor recorded: the gap closed is not known"
    out = (f"the median retraining closes {_pct(closed)} of the gap between the loss before training and what a smooth "
           "function of x reaches (the floor, an empirical estimate)")
    if share is not None:
        out += f"; with the output layer frozen as in the paper at most {_pct(share)} can be closed (estimated the same way)"
    return out


def training_summary(events: dict) -> dict:
    """What the retrainings of the hidden layers achieved, per learning controller.

    ``events`` is ``run.json: training_events``: ``{controller: [per run: [event dicts]]}``, each event
    with ``t_start, status, loss_before, loss_after, loss_floor, loss_floor_reachable``, the same with
    ``held_`` (held-out samples), ``epochs, n_train, n_held, seconds`` (values may be None).  Every event
    with the values a quantity needs counts, whatever its status.  Medians over the events:

    - ``gap_closed``: ``(before - after) / (before - floor)``, the share of what a smooth function of x
      could learn (``loss_floor``) that the retraining learned;
    - ``reachable_gap_closed``: ``(before - after) / (before - floor_reachable)``, the same against the
      floor reachable with the output layer frozen to ``-K`` (the paper's training);
    - ``reachable_share``: ``(before - floor_reachable) / (before - floor)``, the most of the gap a
      retraining with the output layer frozen can close.

    An event whose denominator is ``<= 0`` is left out of that median and counted (``left_out``).

    Returns ``{"controllers": {name: {"runs", "retrainings", "status": {status: n},
    "with_losses", "training" / "held_out": {"loss_before", "loss_after", "loss_floor",
    "loss_floor_reachable", "gap_closed" / "reachable_gap_closed" / "reachable_share": {"median",
    "events", "left_out"}}, "epochs", "seconds", "n_train", "n_held", "reading"}}}``;
    medians are None when no event has the value.
    """
    out: dict = {"controllers": {}}
    for name, runs in (events or {}).items():
        runs = _event_list(runs)
        flat = [e for run in runs for e in run]
        status: dict[str, int] = {}
        for e in flat:
            st = str(e.get("status"))
            status[st] = status.get(st, 0) + 1
        cols = _columns(flat, [p + q for p in ("", "held_") for q in TRAINING_LOSSES]
                        + ["epochs", "seconds", "n_train", "n_held"])
        c: dict = {"runs": len(runs), "retrainings": len(flat), "status": status,
                   "with_losses": int(np.count_nonzero(np.isfinite(cols["loss_before"])
                                                       & np.isfinite(cols["loss_after"])))}
        for key, prefix in (("training", ""), ("held_out", "held_")):
            part = {q: _column_median(cols[prefix + q]) for q in TRAINING_LOSSES}
            for f, (num, den) in GAP_FRACTIONS.items():
                part[f] = _fraction(cols, prefix, num, den)
            c[key] = part
        for q in ("epochs", "seconds", "n_train", "n_held"):
            c[q] = _column_median(cols[q])
        c["reading"] = _training_reading(c)
        out["controllers"][name] = c
    return out


def _training_series(runs: list[list[dict]], dt: float | None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per retraining index ``k``: the median ``t_start`` over runs (times ``dt``) and each loss (runs x K).

    Losses that are missing, not finite or ``<= 0`` are NaN (the axis is logarithmic).
    """
    K = max((len(r) for r in runs), default=0)
    t = np.full((len(runs), K), np.nan)
    data = {q: np.full((len(runs), K), np.nan) for q in TRAINING_LOSSES}
    for i, run in enumerate(runs):
        for k, e in enumerate(run):
            t[i, k] = _num(e.get("t_start"))
            for q in TRAINING_LOSSES:
                v = _num(e.get(q))
                data[q][i, k] = v if v > 0 else np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        tk = np.nanmedian(t, axis=0) if K else np.zeros(0)
    if np.isnan(tk).any():  # no t_start recorded: the retraining index
        tk = np.where(np.isnan(tk), np.arange(K, dtype=float), tk)
    elif dt:
        tk = tk * dt
    return tk, data


#: How each loss is drawn: colour (None: the controller's), line style, legend label.
_LOSS_STYLES = {
    "loss_before": ("0.45", "-", "loss before retraining (measured)"),
    "loss_after": (None, "-", "loss after retraining (measured; the controller's colour)"),
    "loss_floor": ("k", "--", "floor (empirical estimate): smooth fit of the labels in x (kernel ridge, leave-one-out)"),
    "loss_floor_reachable": ("#d62728", ":", "reachable floor (empirical estimate): the same, output layer frozen"),
}


def training_figure(events: dict, path: Path, dt: float | None = None) -> Path | None:
    """The training loss before and after each retraining of the hidden layers, and its two floors.

    One panel per learning controller of ``events`` (``run.json: training_events``): over the time of
    the retraining (``t_start``), the median over runs and the quartile band of ``loss_before``,
    ``loss_after``, ``loss_floor`` and ``loss_floor_reachable`` on a log axis; the title gives the
    median share of the gap closed (:func:`training_summary`). None when no event has a loss.
    """
    fig = _training(_plt(), events, dt)
    return None if fig is None else _save(fig, path)


def _training(plt, events: dict, dt: float | None = None):
    summary = training_summary(events)["controllers"]
    panels = []
    for name, runs in (events or {}).items():
        tk, data = _training_series(_event_list(runs), dt)
        if any(np.isfinite(d).any() for d in data.values()):
            panels.append((name, tk, data))
    if not panels:
        return None
    fig, axes = plt.subplots(len(panels), 1, figsize=(8.4, 0.8 + 2.9 * len(panels)), squeeze=False,
                             layout="constrained")
    for ax, (name, tk, data) in zip(axes[:, 0], panels):
        for q, (color, ls, label) in _LOSS_STYLES.items():
            d = data[q]
            if not np.isfinite(d).any():
                continue
            col = color or COLORS.get(name, "C2")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                med = np.nanmedian(d, axis=0)
                lo, hi = np.nanpercentile(d, [25, 75], axis=0)
            ax.plot(tk, med, color=col, ls=ls, lw=1.5, marker="o", ms=3, label=label)
            if d.shape[0] > 1:
                ax.fill_between(tk, lo, hi, color=col, alpha=0.15, lw=0)
        ax.set_yscale("log")
        ax.set_ylabel("training loss")
        ax.set_xlabel("time of the retraining t_start (s)" if dt else "step t_start of the retraining")
        c = summary[name]
        tr = c["training"]
        sub = (f"median gap closed {_pct(tr['gap_closed']['median'])}; at most {_pct(tr['reachable_share']['median'])} "
               "reachable with the output layer frozen (floors estimated)")
        _title(ax, f"{LABELS.get(name, name)}: {c['retrainings']} retrainings over {c['runs']} run(s), median and "
                   "quartile band over the runs", sub)
    handles: dict = {}
    for ax in axes[:, 0]:  # one legend for all panels, below them (it would hide the curves inside a panel)
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc="outside lower center", ncol=2, fontsize=7.5)
    fig.suptitle("Training of the hidden layers: loss before and after each retraining, and what could be learned",
                 fontsize=10)
    return fig


# --------------------------------------------------------------------------- exact projections

def project_box(lo, hi, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
    """The projection of the box ``[lo, hi]`` on coordinates ``(i, j)``: its sub-box."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    return lo[[i, j]], hi[[i, j]]


def box_vertices(lo, hi) -> np.ndarray:
    """The four corners of a 2-D box, counter-clockwise."""
    return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]], dtype=float)


def project_ellipsoid(P, i: int, j: int) -> np.ndarray:
    """The 2x2 matrix ``M`` with ``proj_(i,j) {x : x^T P x <= c} = {y : y^T M y <= c}`` for every ``c >= 0``.

    ``M = inv([P^-1]_(ij,ij))``, the Schur complement of the other coordinates' block of ``P``
    (minimising ``x^T P x`` over the other coordinates with ``(x_i, x_j) = y`` fixed gives ``y^T M y``).
    """
    P = np.asarray(P, dtype=float)
    S = np.linalg.inv(0.5 * (P + P.T))[np.ix_([i, j], [i, j])]
    M = np.linalg.inv(S)
    return 0.5 * (M + M.T)


def ellipse_points(M, level: float, n: int = 256) -> np.ndarray:
    """``n`` points on the boundary of ``{y : y^T M y <= level}`` (2-D), counter-clockwise."""
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    L = np.linalg.cholesky(np.linalg.inv(np.asarray(M, dtype=float)) * level)
    return (L @ np.vstack([np.cos(th), np.sin(th)])).T


def _ellipse(P: np.ndarray, level: float, n: int = 200) -> np.ndarray:
    """Boundary of ``{x : x^T P x <= level}`` (2-D)."""
    return ellipse_points(P, level, n)


def _is_box(A: np.ndarray) -> bool:
    return bool(np.all(np.count_nonzero(A, axis=1) == 1))


def _box_bounds(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = A.shape[1]
    lo, hi = np.full(d, -np.inf), np.full(d, np.inf)
    for a, bb in zip(A, b):
        k = int(np.flatnonzero(a)[0])
        if a[k] > 0:
            hi[k] = min(hi[k], bb / a[k])
        else:
            lo[k] = max(lo[k], bb / a[k])
    return lo, hi


def _support_point(A: np.ndarray, b: np.ndarray, i: int, j: int, c: np.ndarray) -> np.ndarray | None:
    """A maximiser of ``c_0 x_i + c_1 x_j`` over ``{A x <= b}`` (None when empty; ValueError when unbounded)."""
    from scipy.optimize import linprog

    obj = np.zeros(A.shape[1])
    obj[i] -= c[0]
    obj[j] -= c[1]
    res = linprog(obj, A_ub=A, b_ub=b, bounds=[(None, None)] * A.shape[1], method="highs")
    if res.status == 2:
        return None
    if res.status == 3:
        raise ValueError("the polytope is unbounded")
    if res.status != 0:
        raise ValueError(f"LP failed: {res.message}")
    return np.asarray(res.x)[[i, j]]


def project_polytope(A, b, i: int, j: int, tol: float = 1e-9, max_lps: int = 2000) -> np.ndarray | None:
    """Vertices (counter-clockwise) of the projection of ``{x : A x <= b}`` on coordinates ``(i, j)``.

    Exact up to the LP tolerance (no sampling of directions): a box projects to its sub-box; otherwise
    start from the LP maximisers in eight directions and, for every edge of the current polygon, ask
    the LP for the support in the edge's outward normal: a maximiser beyond the edge is a new vertex
    of the projection, and the loop stops when every edge supports the projection (is a facet of it).
    None when the polytope is empty; fewer than three points when the projection is a segment or a point.
    """
    from scipy.spatial import ConvexHull, QhullError

    A, b = np.asarray(A, dtype=float), np.asarray(b, dtype=float)
    if _is_box(A):
        lo, hi = _box_bounds(A, b)
        lo2, hi2 = lo[[i, j]], hi[[i, j]]
        if np.any(lo > hi):
            return None
        if not np.all(np.isfinite(np.r_[lo2, hi2])):
            raise ValueError("the polytope is unbounded")
        return box_vertices(lo2, hi2)
    th = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    pts = []
    for c in np.column_stack([np.cos(th), np.sin(th)]):
        p = _support_point(A, b, i, j, c)
        if p is None:
            return None
        pts.append(p)
    pts = np.array(pts)
    scale = max(1.0, float(np.abs(pts).max()))
    checked: set = set()
    lps = 8
    while True:
        uniq = np.unique(np.round(pts / (tol * scale * 10)) * (tol * scale * 10), axis=0)
        try:
            hull = ConvexHull(pts)
        except (QhullError, ValueError):
            return uniq  # a segment or a point
        verts = pts[hull.vertices]  # counter-clockwise in 2-D
        new = []
        for k in range(len(verts)):
            p, q = verts[k], verts[(k + 1) % len(verts)]
            key = (tuple(np.round(p, 12)), tuple(np.round(q, 12)))
            if key in checked:
                continue
            checked.add(key)
            e = q - p
            nrm = np.array([e[1], -e[0]])
            nn = np.linalg.norm(nrm)
            if nn == 0:
                continue
            nrm /= nn
            s = _support_point(A, b, i, j, nrm)
            lps += 1
            if s is not None and nrm @ s > nrm @ p + tol * scale:
                new.append(s)
        if not new or lps > max_lps:
            return verts
        pts = np.vstack([verts] + new)


# --------------------------------------------------------------------------- phase plane

#: Styles chosen so that two sets that coincide both stay visible: wide light lines under narrow dashed ones.
SET_STYLES = {
    "X": {"ec": "k", "lw": 2.6, "ls": "-", "zorder": 2},
    "X_r": {"ec": "#9467bd", "lw": 1.4, "ls": (0, (5, 3)), "zorder": 5},
    "Z": {"ec": "#9467bd", "fc": "#9467bd", "alpha_fill": 0.13, "lw": 2.4, "ls": "-", "zorder": 2},
    "S_direct": {"ec": "#2ca02c", "lw": 1.7, "ls": ":", "zorder": 4},
    "Z_direct": {"ec": "#2ca02c", "fc": "#2ca02c", "alpha_fill": 0.12, "lw": 1.1, "ls": (0, (4, 2)), "zorder": 5,
                 "hatch": "////"},
    "X_f": {"ec": "goldenrod", "lw": 3.8, "ls": "-", "alpha": 0.45, "zorder": 2},
    "X_c": {"ec": "#17becf", "lw": 1.5, "ls": (0, (6, 2)), "zorder": 5},
    "X_c_bar": {"ec": "#d62728", "lw": 1.5, "ls": "-.", "zorder": 5},
}
#: A set is drawn again in a zoomed panel when both its widths are below ``SMALL`` times X's; the panel
#: around X shows every set that reaches beyond X by at most ``LARGE`` times X's width on each side,
#: and an overview panel, every set, when one reaches farther.
SMALL, LARGE = 0.1, 1.0
#: A set reaching farther than this many times X's width gets no overview panel (X and the sets inside it would be
#: specks there, the panel would show that one set alone): the legend gives its width instead.
OVERVIEW_MAX = 20.0
#: The runs get a zoomed panel when they span less than this share of the panel around X along both states.
RUNS_ZOOM = 0.35
#: Every item of a zoomed panel (the runs, a small set) spans at least this share of it along one state.
VISIBLE = 0.2
#: Runs drawn per controller in the phase plane: every one up to this many, else the first ones (the legend says so).
MAX_RUNS_DRAWN = 50
#: Two boundaries closer than this (Hausdorff distance, relative to the larger set's size) "coincide".
COINCIDE = 0.02


@dataclass
class _Set:
    key: str
    name: str
    label: str
    poly: np.ndarray  # (k, 2) boundary of the 2-D projection, not closed
    fill: bool = False
    same_as: str | None = None  # equal by construction (X_r = X when the tube does not fit)
    notes: list[str] = field(default_factory=list)

    @property
    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        return self.poly.min(axis=0), self.poly.max(axis=0)


def _densify(poly: np.ndarray, n: int = 400) -> np.ndarray:
    closed = np.vstack([poly, poly[:1]])
    seg = np.diff(closed, axis=0)
    length = np.linalg.norm(seg, axis=1)
    total = length.sum()
    if total == 0:
        return poly
    s = np.linspace(0, total, n, endpoint=False)
    cum = np.r_[0, np.cumsum(length)]
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = np.where(length[k] > 0, (s - cum[k]) / np.where(length[k] > 0, length[k], 1), 0)
    return closed[k] + frac[:, None] * seg[k]


def boundary_distance(p: np.ndarray, q: np.ndarray) -> float:
    """Hausdorff distance between two closed polygonal boundaries, relative to the larger one's size.

    Each coordinate is scaled by the larger width of the two sets along it (so that a flat axis counts).
    """
    from scipy.spatial import cKDTree

    width = np.maximum(np.ptp(p, axis=0), np.ptp(q, axis=0))
    width = np.where(width > 0, width, 1.0)
    a, b = _densify(p) / width, _densify(q) / width
    return float(max(cKDTree(b).query(a)[0].max(), cKDTree(a).query(b)[0].max()))


def _poly_2d(entry, d: int, i: int, j: int) -> tuple[np.ndarray | None, str | None]:
    """The 2-D boundary of a polytope entry on states ``(i, j)`` (its vertices for ``d = 2``, else ``A x <= b``
    projected), or None and why it cannot be drawn (no finite data, empty, unbounded)."""
    if not isinstance(entry, dict) or not entry:
        return None, "not recorded"
    if d == 2:
        v = _array(entry.get("vertices"), 2)
        if v is not None and v.shape[1] == 2:
            return v, None
    A, b = _array(entry.get("A"), 2), _array(entry.get("b"), 1)
    if A is None or b is None:
        return None, "no finite vertices or inequalities (its support is not finite)"
    if A.shape != (len(b), d):
        return None, f"its inequalities are not of {d} states"
    try:
        v = project_polytope(A, b, i, j)
    except ValueError as exc:
        return None, str(exc)
    if v is None or len(v) == 0:
        return None, "empty"
    return np.asarray(v, dtype=float), None


def _ellipse_2d(P, level, d: int, i: int, j: int) -> tuple[np.ndarray | None, str | None]:
    """The boundary of the projection of ``{x : x^T P x <= level}`` on states ``(i, j)``, or None and why not
    (no finite level or matrix, a negative level: empty, a matrix that is not positive definite: unbounded).
    Level 0 is the point 0."""
    lv = _scalar(level)
    if lv is None:
        return None, "no finite level"
    if lv < 0:
        return None, f"empty (level {lv:.3g} < 0)"
    M = _array(P, 2)
    if M is None or M.shape != (d, d):
        return None, f"no finite {d} x {d} matrix"
    S = 0.5 * (M + M.T)
    w = np.linalg.eigvalsh(S)
    if not w[0] > 1e-12 * max(abs(w[-1]), 1e-300):
        return None, "its matrix is not positive definite (the set is unbounded or flat, not an ellipsoid)"
    if lv == 0:
        return np.zeros((1, 2)), None
    try:
        pts = ellipse_points(project_ellipsoid(S, i, j), lv)
    except np.linalg.LinAlgError:
        return None, "its projection is not computable (an ill-conditioned matrix)"
    return (pts, None) if np.all(np.isfinite(pts)) else (None, "its projection is not finite")


def _flat_tag(v: np.ndarray) -> str:
    """" (a point)" or " (flat: a segment)" for a degenerate 2-D boundary, else ""."""
    scale = max(float(np.max(np.abs(v))), 1e-300)
    if np.all(np.ptp(v, axis=0) <= 1e-12 * scale):
        return " (a point)"
    if len(v) < 3:
        return " (flat: a segment)"
    sv = np.linalg.svd(v - v.mean(axis=0), compute_uv=False)
    return " (flat: a segment)" if sv[-1] <= 1e-9 * sv[0] else ""


def _widths(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The widths of a box, a zero width (a flat X) replaced by the largest one (or 1): a scale to divide by."""
    w = np.asarray(hi, float) - np.asarray(lo, float)
    fallback = float(np.max(w)) if np.max(w) > 0 else max(float(np.max(np.abs(np.r_[lo, hi]))), 1.0)
    return np.where(w > 0, w, fallback)


def _verdict_tag(cert: dict, cond: str) -> str:
    c = cert.get("conditions", {}).get(cond)
    v = c.get("verdict") if isinstance(c, dict) else None
    return "" if v == "certified" else ", not proven"


def _entry(sets: dict, key: str) -> dict | None:
    e = sets.get(key)
    return e if isinstance(e, dict) and e else None


def _phase_sets(cert: dict, meta: dict, i: int, j: int) -> tuple[list[_Set], list[str]]:
    """Every set of the certificate, projected on states ``(i, j)``, and notes on those that cannot be drawn."""
    sets = cert["sets"]
    d = len(meta["x_min"])
    proj = "" if d == 2 else ", projected"
    lo, hi = np.asarray(meta["x_min"], dtype=float), np.asarray(meta["x_max"], dtype=float)
    xbox = box_vertices(*project_box(lo, hi, i, j))
    out = [_Set("X", "X", "X (the state constraints of the config)" + _flat_tag(xbox), xbox)]
    notes: list[str] = []

    def add(key: str, name: str, label: str, v, why, fill: bool = False) -> None:
        if v is None:
            notes.append(f"{name}: not drawn ({why})")
        else:
            out.append(_Set(key, name, label + _flat_tag(v), v, fill=fill))

    feasible = (sets.get("tightening") or {}).get("feasible") is True
    if "X_r" in sets:
        if not feasible:
            out.append(_Set("X_r", "X_r", "X_r = X (no tube: the tube Z does not fit in X, so the governor uses X and U')",
                            xbox, same_as="X"))
        else:
            v, why = _poly_2d(sets["X_r"], d, i, j)
            add("X_r", "X_r", f"X_r (the governor's reference set: X shrunk by Z{proj})", v, why)
    if "Z" in sets:
        z = _entry(sets, "Z")
        v, why = _poly_2d(z, d, i, j)
        why = why if feasible or v is not None else f"no tube: {why}"
        what = "" if d == 2 and z and _array(z.get("vertices"), 2) is not None else ", outer polytope" + proj
        add("Z", "Z", f"Z (tube cross-section around the nominal state, drawn at 0{what})", v, why, fill=True)
    direct = sets.get("direct") if isinstance(sets.get("direct"), dict) else {}
    tag = _verdict_tag(cert, "direct_invariance")
    for key, sub, text in (("S_direct", "S", f"S (direct route: invariant set{tag}{proj})"),
                           ("Z_direct", "Z", f"Z of A_0 (direct route: ultimate bound{tag}{proj})")):
        if sub in direct:
            v, why = _poly_2d(direct[sub], d, i, j)
            add(key, "S" if sub == "S" else "Z of A_0", text, v, why, fill=sub == "Z")
    if "X_f" in sets:
        xf = _entry(sets, "X_f") or {}
        alpha = _scalar(xf.get("alpha"))
        if alpha is not None and alpha <= 0:
            v, why = None, "no positive level alpha"
        else:
            v, why = _ellipse_2d(xf.get("Q_f"), alpha, d, i, j)
        add("X_f", "X_f", f"X_f (terminal set{proj}{_verdict_tag(cert, 'assumption1')}), level alpha = {_g(alpha)}", v, why)
    tag = _verdict_tag(cert, "proposition1")
    for key, name, what in (("X_c", "X_c(0)", "invariant tube"), ("X_c_bar", "X_c_bar(0)", "attractive tube")):
        if key not in sets:
            continue
        e = _entry(sets, key) or {}
        level = _scalar(e.get("level"))
        if level is None or level <= 0:
            notes.append(f"{name}: no sound level, not drawn")
            continue
        v = _array(e.get("boundary"), 2) if d == 2 else None
        if v is not None and v.shape[1] == 2:
            few = f"; boundary through {len(v)} points found on rays" if len(v) < 100 else ""
            out.append(_Set(key, name, f"{name} = {{V_m <= {level:.3g}}} (sound level; {what}{tag}{few})" + _flat_tag(v), v))
            continue
        v, why = _ellipse_2d(e.get("outer_ellipsoid"), level, d, i, j)
        add(key, name, f"{name} inside {{x'Px <= {level:.3g}}} (sound level; outer ellipsoid{proj}; {what}{tag})", v, why)
    return out, notes


def _g(v) -> str:
    return "—" if v is None else f"{v:.3g}"


def _draw_set(ax, s: _Set):
    import matplotlib.patches as mpatches
    from matplotlib.colors import to_rgba

    st = SET_STYLES[s.key]
    kw = {"closed": True, "ec": st["ec"], "lw": st["lw"], "ls": st["ls"], "zorder": st["zorder"], "gid": f"set:{s.key}"}
    if s.fill:
        kw["fc"] = to_rgba(st["fc"], st["alpha_fill"])
        kw["hatch"] = st.get("hatch")
    else:
        kw["fill"] = False
    if "alpha" in st:
        kw["ec"] = to_rgba(st["ec"], st["alpha"])
    patch = mpatches.Polygon(s.poly, **kw)
    ax.add_patch(patch)
    return patch


def _limits(boxes: list[tuple[np.ndarray, np.ndarray]], pad: float) -> tuple[np.ndarray, np.ndarray]:
    mn = np.min([b[0] for b in boxes], axis=0)
    mx = np.max([b[1] for b in boxes], axis=0)
    span = mx - mn
    # A flat extent (a segment, a point) is padded by the other axis's width, else by its distance from 0.
    flat = float(np.max(span)) if np.max(span) > 0 else max(float(np.max(np.abs(np.r_[mn, mx]))), 1e-9)
    w = np.where(span > 0, span, flat)
    return mn - pad * w, mx + pad * w


def _pairs(d: int) -> list[tuple[int, int]]:
    """The pairs of states drawn: the plane for d = 2, all three pairs for d = 3, the first three consecutive pairs beyond."""
    if d == 2:
        return [(0, 1)]
    if d == 3:
        return [(0, 1), (1, 2), (0, 2)]
    return [(k, k + 1) for k in range(min(3, d - 1))]


def phase_figure(arrays: dict, names: list[str], cert: dict, meta: dict, path: Path) -> Path:
    """Phase plane: X, X_r, Z, the direct route's S and Z, X_f, X_c(0), X_c_bar(0), and the trajectories.

    One row per pair of states (exact projections when ``d > 2``); in each row a panel around
    ``X``, zoomed panels on the runs and on the sets far smaller than ``X`` (:func:`_zoom_groups`),
    and an overview when a set reaches far beyond ``X`` (up to ``OVERVIEW_MAX`` times its width;
    a set larger still is named in the legend with its size, not drawn), so that every set drawn
    lies inside the axes of at least one panel and every panel shows what its title names.  Sets
    whose boundaries coincide are said to in the legend (which is outside the axes).
    """
    return _save(_phase(_plt(), arrays, names, cert, meta), path)


def _drawn_runs(n_runs: int) -> tuple[int, str]:
    """How many runs are drawn (every one up to ``MAX_RUNS_DRAWN``, else the first ones) and the legend's words."""
    k = min(n_runs, MAX_RUNS_DRAWN)
    if k == n_runs:
        return k, "the run" if k == 1 else f"all {k} runs"
    return k, f"runs 0 to {k - 1}, the first {k} of {n_runs} (more would hide the sets)"


def _span(box: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    return np.asarray(box[1], float) - np.asarray(box[0], float)


def _union(boxes: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


def _visible_in(box, frame) -> bool:
    """Whether ``box`` spans at least ``VISIBLE`` of ``frame`` along one state (a point or a flat set that no zoom can
    widen counts as visible: it is drawn as what it is)."""
    w, f = _span(box), _span(frame)
    if not np.any(w > 0):
        return True
    return bool(np.max(np.where(f > 0, w / np.where(f > 0, f, 1.0), 0.0)) >= VISIBLE)


def _zoom_groups(items: list[tuple[str, tuple]], frame) -> list[list[tuple[str, tuple]]]:
    """The zoomed panels of one row: ``items`` (name, bounding box), the runs and the sets far smaller than X,
    grouped from the largest down so that every item of a panel spans at least ``VISIBLE`` of it along one state;
    an item too small beside the others starts the next, closer panel."""
    fw = _span(frame)
    order = sorted(items, key=lambda it: -float(np.max(_span(it[1]) / np.where(fw > 0, fw, 1.0))))
    groups: list[list] = []
    for it in order:
        if groups:
            trial = groups[-1] + [it]
            frame_g = _union([b for _, b in trial])
            if all(_visible_in(b, frame_g) for _, b in trial):
                groups[-1] = trial
                continue
        groups.append([it])
    return groups


def _phase_row(cert: dict, meta: dict, i: int, j: int, traj: np.ndarray) -> dict:
    """The sets of one pair of states ``(i, j)``, sorted by scale, and the panels that show them and the runs
    (``traj``: the drawn runs' finite states on the pair, ``(k, 2)``)."""
    sets, notes = _phase_sets(cert, meta, i, j)
    X = sets[0]
    xlo, xhi = X.bbox
    xw = _widths(xlo, xhi)
    large, small, huge = [], [], []
    for s in sets[1:]:
        mn, mx = s.bbox
        if np.any(mn < xlo - LARGE * xw) or np.any(mx > xhi + LARGE * xw):
            (huge if np.max((mx - mn) / xw) > OVERVIEW_MAX else large).append(s)
        elif np.all(mx - mn < SMALL * xw):
            small.append(s)
    coincide: dict[str, list[tuple[str, float]]] = {}
    for k, s in enumerate(sets):
        for r in sets[:k]:
            if s.same_as == r.key:
                continue
            dist = boundary_distance(s.poly, r.poly)
            if dist < COINCIDE:
                coincide.setdefault(s.key, []).append((r.name, dist))
    beyond = {s.key for s in large + huge}
    main_boxes = [s.bbox for s in sets if s.key not in beyond]
    if len(traj):
        main_boxes.append((np.maximum(traj.min(axis=0), xlo - LARGE * xw), np.minimum(traj.max(axis=0), xhi + LARGE * xw)))
    main = _limits(main_boxes, 0.05)
    panels = [("main", main, "around X")]
    items = [(s.name, s.bbox) for s in small]
    if len(traj):
        box = (traj.min(axis=0), traj.max(axis=0))
        if np.all(_span(box) < RUNS_ZOOM * _span(main)):
            items.append(("the runs", box))
    for group in _zoom_groups(items, main):
        lim = _limits([b for _, b in group], 0.12 if any(n == "the runs" for n, _ in group) else 0.2)
        factor = float(np.min(xw / (lim[1] - lim[0])))
        what = [n for n, _ in group if n == "the runs"] + [n for n, _ in group if n != "the runs"]
        panels.append(("zoom", lim, f"zoom ({factor:.3g}x) on {_and(what)}"))
    if large:
        lim = _limits([s.bbox for s in sets if s not in huge], 0.04)
        factor = float(np.max((lim[1] - lim[0]) / xw))
        verb = "reaches" if len(large) == 1 else "reach"
        panels.append(("overview", lim, f"every set drawn ({factor:.3g}x the width of X): "
                                        f"{_and([s.name for s in large])} {verb} far beyond X"))
    return {"pair": (i, j), "sets": [s for s in sets if s not in huge], "notes": notes, "coincide": coincide,
            "huge": [(s, float(np.max((s.bbox[1] - s.bbox[0]) / xw))) for s in huge], "panels": panels}


def _and(names: list[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _phase(plt, arrays: dict, names: list[str], cert: dict, meta: dict):
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    d = len(meta["x_min"])
    states = list(meta["states"])
    if d == 1:
        return _phase_1d(plt, arrays, names, cert, meta)
    runs = {n: np.asarray(arrays[n]["x"], dtype=float) for n in names}
    drawn = {n: _drawn_runs(x.shape[0]) for n, x in runs.items()}
    rows = []
    for i, j in _pairs(d):
        traj = [runs[n][:drawn[n][0], :, [i, j]].reshape(-1, 2) for n in names]
        traj = np.vstack(traj) if traj else np.zeros((0, 2))
        rows.append(_phase_row(cert, meta, i, j, traj[np.all(np.isfinite(traj), axis=1)]))
    nzoom = max(sum(k == "zoom" for k, _, _ in r["panels"]) for r in rows)
    has_overview = any(k == "overview" for r in rows for k, _, _ in r["panels"])
    ncols = 1 + nzoom + has_overview
    col_w = 4.4 if ncols <= 3 else 3.7
    fig, axes = plt.subplots(len(rows), ncols, figsize=(col_w * ncols + 3.9, 3.9 * len(rows) + 0.5), squeeze=False,
                             layout="constrained")
    handles: dict[str, object] = {}
    for rk, row in enumerate(rows):
        i, j = row["pair"]
        sets = row["sets"]
        used = set()
        zoom = 0
        for kind, (plo, phi), title in row["panels"]:
            if kind == "zoom":
                zoom += 1
            c = {"main": 0, "zoom": zoom, "overview": ncols - 1}[kind]
            used.add(c)
            ax = axes[rk, c]
            for s in sets:
                art = _draw_set(ax, s)
                handles.setdefault(s.key, art)
            if kind == "main":
                art = _draw_transient(ax, cert, i, j, d)
                if art is not None:
                    handles.setdefault("transient", art)
            starts = []
            for n in names:
                x = runs[n][:drawn[n][0]][:, :, [i, j]]
                color = COLORS.get(n, "0.5")
                ax.add_collection(LineCollection(list(x), colors=color, lw=0.6 if kind != "zoom" else 0.8, alpha=0.55,
                                                 zorder=6 + STYLES.get(n, {}).get("zorder", 3) / 10, gid=f"runs:{n}"),
                                  autolim=False)
                handles.setdefault(f"traj:{n}", Line2D([], [], color=color, lw=1.2))
                starts.append(x[:, 0])
            if starts:
                s0 = np.unique(np.vstack(starts), axis=0)
                start, = ax.plot(s0[:, 0], s0[:, 1], "ko", ms=4 if len(s0) < 5 else 2.5, zorder=7, ls="none")
                handles.setdefault("x0", start)
                handles.setdefault("x0_count", len(s0))
            ax.set_xlim(plo[0], phi[0])
            ax.set_ylim(plo[1], phi[1])
            ax.xaxis.set_major_locator(MaxNLocator(5))
            ax.yaxis.set_major_locator(MaxNLocator(6))
            ax.ticklabel_format(style="sci", scilimits=(-2, 3), useMathText=True)
            ax.set_xlabel(states[i])
            ax.set_ylabel(states[j])
            prefix = f"({states[i]}, {states[j]}): " if d > 2 else ""
            ax.set_title(_wrap(ax, prefix + title, 9), fontsize=9)
        for c in range(ncols):
            if c not in used:
                axes[rk, c].set_axis_off()
    # Legend: one entry per set, with what it coincides with (in every pair, or in which ones).
    labels = {}
    pair_names = {r["pair"]: f"({states[r['pair'][0]]}, {states[r['pair'][1]]})" for r in rows}
    for row in rows:
        for s in row["sets"]:
            labels.setdefault(s.key, s.label)
    for key in list(labels):
        withs: dict[str, list] = {}
        for row in rows:
            for other, dist in row["coincide"].get(key, []):
                withs.setdefault(other, []).append((pair_names[row["pair"]], dist))
        extra = []
        for other, where in withs.items():
            worst = max(dist for _, dist in where)
            how = "" if worst < 1e-3 else f" to {100 * worst:.1f} % of its size"
            extra.append(f"coincides with {other}{how}"
                         + ("" if len(where) == len(rows) else " in " + ", ".join(w for w, _ in where)))
        if extra:
            labels[key] += "; " + "; ".join(extra)
        if key == "X_c_bar":
            for row in rows:
                s = next((s for s in row["sets"] if s.key == key), None)
                if s is not None and np.any(s.poly < row["sets"][0].bbox[0]) | np.any(s.poly > row["sets"][0].bbox[1]):
                    labels[key] += " (reaches outside X)"
                    break
    # A set too large to draw with the others: its size where it is not drawn; a note when it is drawn nowhere.
    huge: dict[str, tuple[_Set, list[str]]] = {}
    for row in rows:
        for s, factor in row["huge"]:
            where = f"{factor:.3g}x the width of X" + (f" on {pair_names[row['pair']]}" if d > 2 else "")
            huge.setdefault(s.key, (s, []))[1].append(where)
    notes = sorted({n for r in rows for n in r["notes"]})
    for key, (s, where) in huge.items():
        text = f"not drawn where it spans {', '.join(where)}" if key in labels else f"not drawn: it spans {', '.join(where)}"
        if key in labels:
            labels[key] += f" ({text})"
        else:
            notes.append(f"{s.label}: {text}")
    order = [k for k in SET_STYLES if k in handles]
    hs = [handles[k] for k in order]
    ls = [labels[k] for k in order]
    if "transient" in handles:
        tube = cert["transient"]["tube"]
        hs.append(handles["transient"])
        ls.append(f"transient of run {_text(tube.get('run'))}, sound: the proven reachable boxes xbar_t (+) F_t, t = 0 .. "
                  f"{_text(tube.get('steps'))}" + ("" if tube.get("proven") is True else " (its proof fails at the last one)"))
    for n in names:
        if f"traj:{n}" in handles:
            hs.append(handles[f"traj:{n}"])
            ls.append(f"{LABELS.get(n, n)}: observed, {drawn[n][1]}")
    if "x0" in handles:
        hs.append(handles["x0"])
        k0 = handles["x0_count"]
        ls.append("x_0" if k0 == 1 else f"x_0: the {k0} starts of the runs drawn")
    import matplotlib.patches as mpatches

    for note in notes:
        hs.append(mpatches.Patch(visible=False))
        ls.append(note)
    fig.legend(hs, [textwrap.fill(s, 46) for s in ls], loc="outside right upper", fontsize=7.2, framealpha=0.95)
    title = "Phase plane" if d == 2 else f"Phase plane: exact projections of the {d}-state sets on pairs of states"
    fig.suptitle(title, fontsize=11)
    return fig


def _transient_tube(cert: dict, d: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The transient's reachable boxes of ``certificate.json`` (``transient.tube``): nominal states and half widths,
    ``(T, d)`` each, the steps whose numbers are finite; None when there is none to draw."""
    tube = (cert.get("transient") or {}).get("tube") if isinstance(cert.get("transient"), dict) else None
    if not isinstance(tube, dict):
        return None
    try:
        c, h = np.asarray(tube.get("nominal"), dtype=float), np.asarray(tube.get("half_widths"), dtype=float)
    except (TypeError, ValueError, OverflowError):
        return None
    if c.ndim != 2 or c.shape != h.shape or c.shape[1] != d:
        return None
    ok = np.all(np.isfinite(c), axis=1) & np.all(np.isfinite(h), axis=1) & np.all(h >= 0, axis=1)
    return (c[ok], h[ok]) if ok.any() else None


def _draw_transient(ax, cert: dict, i: int, j: int, d: int):
    """The transient's reachable boxes of one run on the states ``(i, j)`` (one rectangle per step), or None."""
    tube = _transient_tube(cert, d)
    if tube is None:
        return None
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    c, h = tube
    boxes = [Rectangle((c[t, i] - h[t, i], c[t, j] - h[t, j]), 2 * h[t, i], 2 * h[t, j]) for t in range(len(h))]
    art = PatchCollection(boxes, facecolor="#ff7f0e", edgecolor="#ff7f0e", alpha=0.10, lw=0.4, zorder=3)
    ax.add_collection(art)
    line, = ax.plot(c[:, i], c[:, j], color="#ff7f0e", lw=1.0, ls="--", zorder=3)
    return line


def _text(v) -> str:
    return "?" if v is None else str(v)


def _interval_1d(kind: str, entry: dict) -> tuple[tuple[float, float] | None, str | None]:
    """A one-state set as an interval of x_1: a polytope ``{x : A x <= b}`` (``kind`` ``"polytope"``) or an
    ellipsoid ``{x : Q x^2 <= level}`` (``("ellipsoid", matrix key, level key)``), or None and why not."""
    if kind == "polytope":
        A, b = _array(entry.get("A"), 2), _array(entry.get("b"), 1)
        if A is None or b is None:
            return None, "no finite inequalities (its support is not finite)"
        if A.shape != (len(b), 1):
            return None, "its inequalities are not of 1 state"
        a = A[:, 0]
        if np.any((a == 0) & (b < 0)):
            return None, "empty"
        up, down = b[a > 0] / a[a > 0], b[a < 0] / a[a < 0]
        if not up.size or not down.size:
            return None, "unbounded"
        lo, hi = float(down.max()), float(up.min())
        return ((lo, hi), None) if lo <= hi else (None, "empty")
    _, mkey, lkey = kind
    level, Q = _scalar(entry.get(lkey)), _array(entry.get(mkey), 2)
    if level is None or level < 0:
        return None, "no finite level" if level is None else "empty (negative level)"
    if Q is None or Q.shape != (1, 1) or not Q[0, 0] > 0:
        return None, "no positive 1 x 1 matrix (unbounded, not an interval)"
    h = math.sqrt(level / Q[0, 0])
    return ((-h, h), None) if math.isfinite(h) else (None, "not finite")


def _phase_1d(plt, arrays: dict, names: list[str], cert: dict, meta: dict):
    """One state: the sets as intervals of x_1 (horizontal bands) over time, with the trajectories."""
    sets = cert["sets"]
    lo, hi = float(meta["x_min"][0]), float(meta["x_max"][0])
    iv = [("X", "X (the state constraints of the config)", (lo, hi))]
    notes = []

    def add(key, name, entry, kind):
        r, why = _interval_1d(kind, entry) if isinstance(entry, dict) and entry else (None, "not recorded")
        if r is None:
            notes.append(f"{name}: not drawn ({why})")
        else:
            iv.append((key, name, r))

    if "X_r" in sets:
        if (sets.get("tightening") or {}).get("feasible") is True:
            add("X_r", "X_r", sets["X_r"], "polytope")
        else:
            iv.append(("X_r", "X_r = X (no tube)", (lo, hi)))
    direct = sets.get("direct") if isinstance(sets.get("direct"), dict) else {}
    for key, name, where, sub in (("Z", "Z (drawn at 0)", sets, "Z"), ("S_direct", "S (direct)", direct, "S"),
                                  ("Z_direct", "Z of A_0 (direct)", direct, "Z")):
        if sub in where:
            add(key, name, where[sub], "polytope")
    if "X_f" in sets:
        alpha = _scalar((sets["X_f"] or {}).get("alpha")) if isinstance(sets["X_f"], dict) else None
        if alpha is None or alpha <= 0:
            notes.append("X_f: no positive level alpha, not drawn")
        else:
            add("X_f", f"X_f (terminal set{_verdict_tag(cert, 'assumption1')}), level alpha = {alpha:.3g}", sets["X_f"],
                ("ellipsoid", "Q_f", "alpha"))
    for key in ("X_c", "X_c_bar"):
        if key in sets:
            e = sets[key] if isinstance(sets[key], dict) else {}
            level = _scalar(e.get("level"))
            if level is None or level <= 0:
                notes.append(f"{key}(0): no sound level, not drawn")
            else:
                add(key, f"{key}(0), sound level {level:.3g}", e, ("ellipsoid", "outer_ellipsoid", "level"))
    fig, ax = plt.subplots(figsize=(9.5, 4.0), layout="constrained")
    from matplotlib.collections import LineCollection

    tlabel = "step t"
    for n in names:
        x = np.asarray(arrays[n]["x"], dtype=float)[:, :, 0]
        t, tlabel = _time(x.shape[1], meta.get("dt"))
        k, which = _drawn_runs(x.shape[0])
        ax.add_collection(LineCollection([np.column_stack([t, x[r]]) for r in range(k)], colors=COLORS.get(n, "0.5"),
                                         lw=0.6, alpha=0.55, gid=f"runs:{n}"), autolim=False)
        ax.plot([], [], color=COLORS.get(n, "0.5"), lw=1.2, label=f"{LABELS.get(n, n)}: observed, {which}")
        ax.set_xlim(float(t[0]), float(t[-1]) if len(t) > 1 else float(t[0]) + 1.0)
    # The axis frames X, the sets reaching at most LARGE times its width beyond it, and the runs (so far as they stay
    # as close); an interval reaching farther is named in the legend with its ends, its lines off the axis.
    width = (hi - lo) or max(abs(lo), abs(hi), 1.0)
    near = lambda v: lo - LARGE * width <= v <= hi + LARGE * width  # noqa: E731
    vals = [v for _, _, ab in iv for v in ab if near(v)]
    for n in names:
        x = np.asarray(arrays[n]["x"], dtype=float)[:_drawn_runs(len(arrays[n]["x"]))[0], :, 0]
        x = x[np.isfinite(x)]
        vals += [float(np.clip(x.min(), lo - LARGE * width, hi + LARGE * width)),
                 float(np.clip(x.max(), lo - LARGE * width, hi + LARGE * width))] if x.size else []
    for key, name, (a, b) in iv:
        st = SET_STYLES[key]
        off = "" if near(a) and near(b) else " (beyond the axis)"
        for k, v in enumerate((a, b) if b != a else (a,)):
            ax.axhline(v, color=st["ec"], lw=min(st["lw"], 2.0), ls=st["ls"], gid=f"set:{key}",
                       label=f"{name}: [{a:.3g}, {b:.3g}]" + (" (a point)" if a == b else "") + off if k == 0 else None)
    for note in notes:
        ax.plot([], [], " ", label=note)
    span = (max(vals) - min(vals)) or max(abs(max(vals)), abs(min(vals)), 1.0)
    ax.set_ylim(min(vals) - 0.05 * span, max(vals) + 0.05 * span)
    ax.set_xlabel(tlabel)
    ax.set_ylabel(meta["states"][0])
    ax.set_title("One state: the sets as intervals, the runs over time", fontsize=10)
    fig.legend(loc="outside right upper", fontsize=7.2)
    return fig


# --------------------------------------------------------------------------- value function

def value_figure(arr: dict, name: str, cert: dict, meta: dict, path: Path) -> Path:
    """``V_m(x_t)`` of the certified controller from ``t = 1`` on, with the levels ``c`` and ``c_bar``.

    ``V_m(x_0)`` is ~0 (the governor's reference starts at ``x_0``), so step 0 is left out and the
    log axis starts at the smallest later value (not below ``1e-6`` of the largest): the title says so.
    A level far above the values (more than four decades) is named in the legend, not drawn.
    """
    return _save(_value(_plt(), arr, name, cert, meta), path)


def _value(plt, arr: dict, name: str, cert: dict, meta: dict):
    fig, ax = plt.subplots(figsize=(9.6, 3.9), layout="constrained")
    V = np.asarray(arr["V"], dtype=float)
    t, tlabel = _time(V.shape[1], meta.get("dt"))
    dt = _scalar(meta.get("dt")) if tlabel == "time (s)" else None
    Vs, ts = V[:, 1:], t[1:]
    ok = np.isfinite(Vs) & (Vs > 0)
    vmax = float(Vs[ok].max()) if ok.any() else 1.0
    floor = 1e-6 * vmax
    vmin = max(float(Vs[ok].min()), floor) if ok.any() else floor
    below = int(np.sum(np.isfinite(Vs) & (Vs < vmin)))
    from matplotlib.collections import LineCollection

    ax.set_yscale("log")
    ax.add_collection(LineCollection([np.column_stack([ts, np.where(ok[r], Vs[r], np.nan)]) for r in range(V.shape[0])],
                                     colors=COLORS.get(name, "C0"), lw=0.7, alpha=0.45, gid="V"), autolim=False)
    ax.plot([], [], color=COLORS.get(name, "C0"), lw=0.7,
            label=f"V_m(x_t), observed: {'the run' if V.shape[0] == 1 else f'all {V.shape[0]} runs'}")
    consts = cert.get("constants") or {}
    c, cbar = ((_scalar((consts.get(k) or {}).get("sound")) if isinstance(consts.get(k), dict) else None)
               for k in ("c", "c_bar"))
    p1 = (cert.get("conditions", {}).get("proposition1") or {}).get("verdict", "not in the certificate")
    status = "proven" if p1 == "certified" else f"not proven: Proposition 1 {p1}"
    top = vmax
    far = min(1e4 * max(vmax, c if c is not None and c > 0 else 0.0), 1e300)  # a level above is named, not drawn
    for level, color, ls, what, sym in ((c, "C2", "-", "invariant tube", "c"), (cbar, "C3", "-.", "attractive tube", "c_bar")):
        if level is None:
            ax.plot([], [], " ", label=f"{sym}: no sound value ({what})")
        elif level <= 0:
            ax.plot([], [], " ", label=f"{sym} = {level:.3g} (sound value; {what}, {status}): not positive, not drawn "
                                       "on the log axis")
        elif level <= far:
            ax.axhline(level, color=color, lw=1.2, ls=ls, label=f"{sym} = {level:.3g} (sound value; {what}, {status})",
                       gid=f"level:{sym}")
            top = max(top, level)
        else:
            ax.plot([], [], " ", label=f"{sym} = {level:.3g} (sound value; {what}, {status}): "
                                       f"{math.log10(level / vmax):.0f} decades above the largest value, not drawn")
    ng = meta.get("governor_horizon")
    if isinstance(ng, int) and not isinstance(ng, bool) and 0 <= ng < V.shape[1]:
        ax.axvline(ng * dt if dt else ng, color="0.4", ls=":", lw=0.9, label="reference reaches 0")
    ax.set_ylim(vmin / 2, top * 3)
    ax.set_xlim(t[0], t[-1])
    ax.set_xlabel(tlabel)
    ax.set_ylabel("V_m(x_t)")
    first = ("no step after t = 0" if not len(ts) else f"t = {ts[0]:.3g} s" if dt else "step 1")
    sub = (f"from {first} on: V_m(x_0) ~ 0 since the governor's reference starts at x_0"
           + (f"; {below} value(s) below {vmin:.2g} (1e-6 of the largest) are off the axis" if below else ""))
    _title(ax, f"Value function along the runs ({LABELS.get(name, name)})", sub)
    h, lab = ax.get_legend_handles_labels()
    fig.legend(h, [textwrap.fill(v, 40) for v in lab], fontsize=7, loc="outside right upper", framealpha=0.9)
    return fig
