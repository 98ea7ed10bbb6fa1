"""Figures of a simulation: the paper's roll-angle figure, inputs, learned disturbance."""

from __future__ import annotations

from pathlib import Path

import numpy as np

COLORS = {"tube": "#1f77b4", "shallow": "#ff7f0e", "deep": "#2ca02c"}
LABELS = {"tube": "tube MPC", "shallow": "shallow MPC", "deep": "deep MPC"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 10})
    return plt


def _save(fig, path: Path) -> None:
    """Render to memory, then write atomically (no half-written image on a crash)."""
    import io

    from .output import write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    write_bytes(Path(path), buf.getvalue())


def _time(steps: int, dt: float | None) -> tuple[np.ndarray, str]:
    t = np.arange(steps)
    return (t * dt, "time (s)") if dt else (t, "step t")


def _band(ax, t, data, color, label):
    """Mean over runs with the 10-90 % band (data: runs x T; NaN after a divergence)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns after a divergence
        mean = np.nanmean(data, axis=0) if np.isnan(data).any() else data.mean(axis=0)
    ax.plot(t, mean, color=color, lw=1.6, label=label)
    if data.shape[0] > 1:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            lo, hi = np.nanpercentile(data, [10, 90], axis=0)
        ax.fill_between(t, lo, hi, color=color, alpha=0.2, lw=0)


def _switch_lines(ax, switches, dt):
    for s in switches:
        ax.axvline(s * dt if dt else s, color="0.4", lw=0.8, ls=":", zorder=0)


def paper_figure(arrays: dict, names: list[str], switches: list[int], dt: float | None,
                 state_name: str, x_bounds: tuple[float, float], path: Path, rms: dict[str, float]) -> Path:
    """First state over time for each controller (the paper's Fig. 1)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    for n in names:
        x = arrays[n]["x"][:, :, 0]
        t, tlabel = _time(x.shape[1], dt)
        r = rms.get(n)
        label = f"{LABELS.get(n, n)} (RMS |x| {r:.4f})" if (r is not None and np.isfinite(r)) else f"{LABELS.get(n, n)} (diverged)"
        _band(ax, t, x, COLORS.get(n, None), label)
    _switch_lines(ax, switches, dt)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel(tlabel)
    ax.set_ylabel(f"{state_name} (rad)" if "angle" in state_name else state_name)
    ax.set_title("Deep MPC against shallow and tube MPC: mean and 10-90 % band over runs")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    lo, hi = x_bounds
    ymax = max(abs(v) for v in (ax.get_ylim()))
    ymax = min(ymax, 3 * max(abs(lo), abs(hi)))  # a diverged run must not flatten the others
    ax.set_ylim(-ymax, ymax)
    ax.text(0.01, 0.02, f"X: [{lo:.3g}, {hi:.3g}]; dotted lines: switches of the uncertainty",
            transform=ax.transAxes, fontsize=7, color="0.3")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def inputs_figure(arrays: dict, names: list[str], dt: float | None, u_max: np.ndarray,
                  ua_max: dict[str, np.ndarray], input_names: list[str], path: Path) -> Path:
    """Applied input ``u`` and adaptive input ``u^a`` per controller, with the bounds."""
    plt = _plt()
    m = len(input_names)
    fig, axes = plt.subplots(len(names), m, figsize=(7.5 * max(1, m) ** 0.6, 2.3 * len(names)), squeeze=False, sharex=True)
    for r, n in enumerate(names):
        for i in range(m):
            ax = axes[r, i]
            u = arrays[n]["u"][:, :, i]
            ua = arrays[n]["u_a"][:, :, i]
            t, tlabel = _time(u.shape[1], dt)
            _band(ax, t, u, "0.2", "u")
            if np.any(ua != 0):
                _band(ax, t, ua, COLORS.get(n, "C3"), "u^a")
                ax.axhline(ua_max[n][i], color=COLORS.get(n, "C3"), lw=0.8, ls="--")
                ax.axhline(-ua_max[n][i], color=COLORS.get(n, "C3"), lw=0.8, ls="--")
            ax.axhline(u_max[i], color="r", lw=0.8)
            ax.axhline(-u_max[i], color="r", lw=0.8)
            ax.set_ylabel(f"{LABELS.get(n, n)}\n{input_names[i]}", fontsize=8)
            if r == 0:
                ax.legend(loc="upper right", fontsize=7)
            if r == len(names) - 1:
                ax.set_xlabel(tlabel)
    fig.suptitle("Inputs: u (grey), adaptive u^a (colour), |u| <= u_max (red), |u^a| <= u^a_max (dashed)", fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def learned_figure(arrays: dict, names: list[str], dt: float | None, input_names: list[str], path: Path) -> Path | None:
    """The learned ``-u^a`` against the true ``h`` (without noise) for the learning controllers."""
    learners = [n for n in names if n != "tube"]
    if not learners:
        return None
    plt = _plt()
    m = len(input_names)
    fig, axes = plt.subplots(len(learners), m, figsize=(7.5, 2.5 * len(learners)), squeeze=False, sharex=True)
    for r, n in enumerate(learners):
        for i in range(m):
            ax = axes[r, i]
            h = arrays[n]["h_det"][:, :, i]
            ua = arrays[n]["u_a"][:, :, i]
            t, tlabel = _time(h.shape[1], dt)
            ax.plot(t, h.mean(axis=0), color="k", lw=1.2, label="true h (no noise)")
            _band(ax, t, -ua, COLORS.get(n, "C3"), "learned -u^a")
            ax.set_ylabel(f"{LABELS.get(n, n)}\n{input_names[i]}", fontsize=8)
            if r == 0:
                ax.legend(loc="upper right", fontsize=7)
            if r == len(learners) - 1:
                ax.set_xlabel(tlabel)
    fig.suptitle("What the network learned: -u^a against the true uncertainty", fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def _ellipse(P: np.ndarray, level: float, n: int = 200) -> np.ndarray:
    """Boundary of ``{x : x^T P x <= level}`` (2-D)."""
    th = np.linspace(0, 2 * np.pi, n)
    L = np.linalg.cholesky(np.linalg.inv(P) * level)
    return (L @ np.vstack([np.cos(th), np.sin(th)])).T


def _direct_sets(ax, direct: dict | None, verdict: str | None) -> None:
    """The direct route's invariant set ``S`` and ultimate bound ``Z`` (2-D vertices, when computed)."""
    import matplotlib.patches as mpatches

    if not direct:
        return
    tag = "" if verdict == "certified" else ", not proven"
    S, Z = direct.get("S") or {}, direct.get("Z") or {}
    if S.get("vertices"):
        ax.add_patch(mpatches.Polygon(np.asarray(S["vertices"]), fill=False, ec="#2ca02c", lw=1.4, ls=":",
                                      label=f"S (direct route: invariant{tag})"))
    if Z.get("vertices"):
        ax.add_patch(mpatches.Polygon(np.asarray(Z["vertices"]), fc="#2ca02c", alpha=0.18, ec="#2ca02c", lw=0.8,
                                      label=f"Z of A_0 (direct route: ultimate bound{tag})"))


def phase_figure(arrays: dict, names: list[str], cert: dict, meta: dict, path: Path) -> Path:
    """Phase plane of the first two states: X, X_r, Z, the direct route's S and Z, X_f, X_c, X_c_bar, trajectories."""
    import matplotlib.patches as mpatches

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.8, 5.2))
    lo, hi = np.asarray(meta["x_min"][:2]), np.asarray(meta["x_max"][:2])
    ax.add_patch(mpatches.Rectangle(lo, *(hi - lo), fill=False, ec="k", lw=1.4, label="X"))
    sets = cert["sets"]
    d = len(meta["x_min"])
    xr = sets.get("X_r", {})
    if "vertices" in xr and sets["tightening"]["feasible"]:
        v = np.asarray(xr["vertices"])
        ax.add_patch(mpatches.Polygon(v, fill=False, ec="purple", ls="--", lw=1.1, label="X_r"))
    if "Z" in sets and "vertices" in sets["Z"]:
        v = np.asarray(sets["Z"]["vertices"])
        ax.add_patch(mpatches.Polygon(v, fc="purple", alpha=0.12, ec="purple", lw=0.8, label="Z (tube section, drawn at 0)"))
    _direct_sets(ax, sets.get("direct"), cert["conditions"].get("direct_invariance", {}).get("verdict"))
    if d == 2:
        Qf, alpha = np.asarray(sets["X_f"]["Q_f"]), sets["X_f"]["alpha"]
        if alpha and np.isfinite(alpha):
            e = _ellipse(Qf, alpha)
            ax.plot(e[:, 0], e[:, 1], color="goldenrod", lw=1.2, ls="--", label=f"X_f, level {alpha:.3g}")
        proven = cert["conditions"]["proposition1"]["verdict"] == "certified"
        tag = "" if proven else ", not proven"
        for key, color, lab in (("X_c", "#17becf", f"X_c(0) (invariant tube{tag})"),
                                ("X_c_bar", "#d62728", f"X_c_bar(0) (attractive tube{tag})")):
            b = sets.get(key, {}).get("boundary")
            if b:
                b = np.asarray(b)
                b = np.vstack([b, b[:1]])
                outside = bool(np.any(b < lo) or np.any(b > hi))
                ax.plot(b[:, 0], b[:, 1], color=color, lw=1.6, ls="-." if key == "X_c_bar" else "-",
                        label=f"{lab}, level {sets[key]['level']:.3g}" + (" (reaches outside X)" if outside else ""))
    for n in names:
        x = arrays[n]["x"]
        for r in range(min(x.shape[0], 12)):
            ax.plot(x[r, :, 0], x[r, :, 1], color=COLORS.get(n, "0.5"), lw=0.5, alpha=0.45,
                    label=LABELS.get(n, n) if r == 0 else None)
        ax.plot(x[0, 0, 0], x[0, 0, 1], "ko", ms=4)
    ax.set_xlabel(meta["states"][0])
    ax.set_ylabel(meta["states"][1] if len(meta["states"]) > 1 else "")
    title = "Phase plane" + (" (projection on the first two states)" if d > 2 else "")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.9)
    pad = 0.08 * (hi - lo)
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
    ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def value_figure(arr: dict, name: str, cert: dict, meta: dict, path: Path) -> Path:
    """``V_m(x_t)`` of the certified controller over time with the levels ``c`` and ``c_bar``."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    V = arr["V"]
    t, tlabel = _time(V.shape[1], meta["dt"])
    for r in range(V.shape[0]):
        ax.semilogy(t, np.maximum(V[r], 1e-12), color=COLORS.get(name, "C0"), lw=0.7, alpha=0.4)
    c = cert["constants"]["c"]["sound"]
    cbar = cert["constants"]["c_bar"]["sound"]
    p1 = cert["conditions"]["proposition1"]["verdict"]
    status = "proven" if p1 == "certified" else f"not proven: Proposition 1 {p1}"
    ax.axhline(c, color="C2", lw=1.2, label=f"c = {c:.3g} (invariant tube, {status})")
    if cbar:
        ax.axhline(cbar, color="C3", lw=1.2, ls="-.", label=f"c_bar = {cbar:.3g} (attractive tube, {status})")
    ng = meta["governor_horizon"]
    ax.axvline(ng * meta["dt"] if meta["dt"] else ng, color="0.4", ls=":", lw=0.9, label="reference reaches 0")
    ax.set_xlabel(tlabel)
    ax.set_ylabel("V_m(x_t)")
    ax.set_title(f"Value function along the runs ({LABELS.get(name, name)})")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path
