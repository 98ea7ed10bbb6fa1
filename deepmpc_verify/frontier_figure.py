"""The frontier's figure: each condition's margin against the disturbance scale, one panel per condition.

Apart from :mod:`deepmpc_verify.frontier` so that the report can draw a saved ``frontier.json`` without importing
the stages that compute one.
"""

from __future__ import annotations

from pathlib import Path

from .output import write_bytes


def plot_frontier(result: dict, path: str | Path) -> Path:
    """Each condition's margin against ``s`` (log axis), the zero line and the frontier, one panel per condition."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 10})
    names = [n for n, c in result["scale"]["conditions"].items() if not c.get("skipped")]
    fig, axes = plt.subplots(max(1, len(names)), 1, figsize=(7.5, 2.4 * max(1, len(names))), sharex=True,
                             squeeze=False)
    for ax, n in zip(axes[:, 0], names):
        _panel(ax, n, result)
    axes[-1, 0].set_xlabel("disturbance scale s (uncertainty.scale)")
    fig.suptitle(result.get("headline", ""), fontsize=8, wrap=True)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return write_bytes(Path(path), buf.getvalue())


def _panel(ax, name: str, result: dict) -> None:
    pts = [(e["scale"], e["conditions"].get(name, {})) for e in result["evaluations"]]
    pts = [(s, c) for s, c in pts if c]
    ok = [(s, c["margin"]) for s, c in pts if c.get("verdict") == "certified"]
    no = [(s, c["margin"]) for s, c in pts if c.get("verdict") != "certified"]
    line = sorted((s, c["margin"]) for s, c in pts if c.get("margin") is not None)
    if line:
        ax.plot([s for s, _ in line], [m for _, m in line], color="0.5", lw=0.8, zorder=1)
    for group, style in ((ok, {"color": "#2ca02c", "marker": "o", "label": "certified"}),
                         (no, {"color": "#d62728", "marker": "x", "label": "not certified"})):
        if group:
            ax.scatter([s for s, _ in group], [0.0 if m is None else m for _, m in group], zorder=2, s=18, **style)
    ax.axhline(0.0, color="k", lw=0.8)
    c = result["scale"]["conditions"][name]
    lo, hi = c["bracket"]
    if lo is not None:
        ax.axvline(lo, color="#2ca02c", ls="--", lw=1.0, label=f"frontier s = {lo:.4g}")
    if lo is not None and hi is not None:
        ax.axvspan(lo, hi, color="#2ca02c", alpha=0.15, lw=0)
    ax.set_xscale("log")
    ax.set_ylabel("margin")
    missing = any(cond.get("margin") is None for _, cond in pts)
    shown = "not certified at any scale tried" if lo is None else f"largest certified s = {lo:.4g}"
    ax.set_title(f"{name}: {shown}" + (" (a verdict without a margin is plotted at 0)" if missing else ""),
                 fontsize=9)
    ax.legend(fontsize=7, loc="best")

