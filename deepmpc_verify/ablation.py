"""The ablation: does the learned network help? (``simulation.json: ablation``)

Deep MPC against shallow MPC, against deep MPC with its random initial
features frozen (``deep_frozen``: the same network as deep at the start of
each run, never retrained) and against tube MPC, on the same runs: run
``r`` of every controller sees the same noise and starts at the same state,
so differences are paired by run.

Two measures per run, both of the tracking error ``e_t = |x_t - x^r_t|_2``
against the governor's reference (the transient of ``x^r`` itself is the
same for every controller):

``rms_tracking``
    ``sqrt(mean_t e_t^2)`` over the run (``t = 0 .. T-1``).
``switch_tracking``
    ``sqrt(mean e_t^2)`` over the ``window`` steps that start at each
    switching instant of the uncertainty (where ``h`` jumps and the
    adaptation has to catch up); None when ``h`` does not switch.

Means over runs come with two-sided Student-t confidence intervals; a
paired difference "excludes zero" when its interval does. Diverged runs are
listed and left out. With several episodes (``simulation.episodes``) the
measures are of the last episode, and ``episodes`` gives the mean RMS
tracking error of every episode.
"""

from __future__ import annotations

import math

import numpy as np

#: Steps after a switching instant that ``switch_tracking`` covers (at most the time between two switches).
SWITCH_WINDOW = 10
#: The paired comparisons made, when both controllers ran: (a, b) gives a - b.
PAIRS = (("deep", "shallow"), ("deep", "deep_frozen"), ("shallow", "tube"), ("deep", "tube"))
LABELS = {"tube": "tube MPC", "shallow": "shallow MPC", "deep": "deep MPC", "deep_frozen": "deep MPC, frozen features"}
METRICS = {
    "rms_tracking": "per run: RMS over t of |x_t - x^r_t|_2 (tracking error of the governor's reference)",
    "switch_tracking": "per run: RMS of |x_t - x^r_t|_2 over the {w} steps from each switching instant of h",
}


def mean_ci(v, level: float = 0.95) -> dict:
    """``{"mean", "std", "ci"}`` of the values: sample mean, sample std, two-sided Student-t interval of the
    mean at ``level`` (None for fewer than two values; mean NaN for none)."""
    v = np.asarray(v, dtype=float)
    n = v.size
    if n == 0:
        return {"mean": float("nan"), "std": float("nan"), "ci": None}
    mean = float(v.mean())
    if n < 2:
        return {"mean": mean, "std": 0.0, "ci": None}
    # scipy.stats.t.ppf's own ufunc (the same float; scipy.stats takes 0.4 s to import in every process).
    from scipy.special import stdtrit

    sd = float(v.std(ddof=1))
    half = float(stdtrit(n - 1, 0.5 + level / 2)) * sd / math.sqrt(n)
    return {"mean": mean, "std": sd, "ci": [mean - half, mean + half]}


def tracking_errors(x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """``|x_t - x^r_t|_2`` for ``t = 0 .. T-1`` (``x`` may have ``T + 1`` rows)."""
    T = x_ref.shape[0]
    with np.errstate(invalid="ignore", over="ignore"):
        return np.sqrt(np.sum((np.asarray(x, float)[:T] - np.asarray(x_ref, float)) ** 2, axis=1))


def window(switches: list[int], steps: int) -> int:
    """Steps covered after each switch: :data:`SWITCH_WINDOW`, at most the shortest time between two switches."""
    gaps = np.diff([0, *switches, steps])
    return int(max(1, min(SWITCH_WINDOW, gaps.min()))) if len(gaps) else SWITCH_WINDOW


def switch_steps(switches: list[int], steps: int, w: int) -> np.ndarray:
    """The instants ``s, ..., s + w - 1`` of every switch ``s`` inside ``[0, steps)``."""
    t = np.unique(np.concatenate([np.arange(s, s + w) for s in switches])) if switches else np.zeros(0, int)
    return t[t < steps].astype(int)


def run_measures(x: np.ndarray, x_ref: np.ndarray, at: np.ndarray) -> tuple[float, float | None]:
    """``(rms_tracking, switch_tracking)`` of one run; ``inf`` for a run with a non-finite state."""
    if not np.all(np.isfinite(x)):
        return float("inf"), (float("inf") if at.size else None)
    e = tracking_errors(x, x_ref)
    rms = float(np.sqrt(np.mean(e**2)))
    return rms, (float(np.sqrt(np.mean(e[at] ** 2))) if at.size else None)


def episode_means(per_run: list[list[float]]) -> list[float | None]:
    """Mean over runs of each episode's RMS tracking error (infinite, diverged, values left out; None: none left)."""
    out = []
    for k in range(max((len(v) for v in per_run), default=0)):
        v = np.array([r[k] for r in per_run if len(r) > k], dtype=float)
        v = v[np.isfinite(v)]
        out.append(float(v.mean()) if v.size else None)
    return out


def _fmt(v) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{v:.4g}"


def _fmt_ci(ci) -> str:
    return "—" if ci is None else f"[{ci[0]:.4g}, {ci[1]:.4g}]"


def _difference(a: str, b: str, metric: str, va: np.ndarray, vb: np.ndarray, level: float) -> dict:
    n = min(va.size, vb.size)
    both = np.isfinite(va[:n]) & np.isfinite(vb[:n])
    d = mean_ci(va[:n][both] - vb[:n][both], level)
    ref = float(np.mean(vb[:n][both])) if both.any() else float("nan")
    ci = d["ci"]
    excl = bool(ci is not None and (ci[0] > 0 or ci[1] < 0))
    rel = d["mean"] / ref if ref and np.isfinite(ref) and np.isfinite(d["mean"]) else None
    pct = f"{100 * level:g} %"
    what = "RMS tracking error" if metric == "rms_tracking" else "tracking error after the switches"
    name_a, name_b = LABELS.get(a, a), LABELS.get(b, b)
    if ci is None:
        verdict = f"{what}: no confidence interval from {int(both.sum())} run(s): {a} - {b} = {_fmt(d['mean'])}"
    elif excl:
        word = "lower" if d["mean"] < 0 else "higher"
        verdict = (f"{what}: {name_a} {word} than {name_b}: {a} - {b} = {_fmt(d['mean'])} ({pct} CI {_fmt_ci(ci)}"
                   + (f", {100 * rel:+.1f} % of {b}" if rel is not None else "") + ")")
    else:
        verdict = (f"{what}: no difference shown between {name_a} and {name_b}: {a} - {b} = {_fmt(d['mean'])}, "
                   f"{pct} CI {_fmt_ci(ci)} contains 0")
    return {"a": a, "b": b, "metric": metric, **d, "relative": rel, "runs_used": int(both.sum()),
            "excludes_zero": excl, "verdict": verdict}


def ablation(runs: dict[str, list[dict]], switches: list[int], steps: int, level: float = 0.95) -> dict:
    """The ablation of ``simulation.json`` from per-run data.

    ``runs[name]`` is one dict per run with ``x`` ((T+1, d) or (T, d)), ``x_ref`` ((T, d)) and optionally
    ``episode_rms_tracking`` (list, one per episode). Returns the dict described in the module docstring
    (``{"available": False, "reason"}`` without runs).
    """
    runs = {n: r for n, r in runs.items() if r}
    if not runs:
        return {"available": False, "reason": "no simulated runs"}
    w = window(switches, steps)
    at = switch_steps(switches, steps, w)
    per: dict[str, dict[str, np.ndarray]] = {}
    out_c: dict[str, dict] = {}
    rows = []
    for name, rs in runs.items():
        meas = [run_measures(r["x"], r["x_ref"], at) for r in rs]
        rms = np.array([m[0] for m in meas])
        sw = np.array([np.nan if m[1] is None else m[1] for m in meas])
        per[name] = {"rms_tracking": rms, "switch_tracking": sw}
        ok = np.isfinite(rms)
        entry = {"rms_tracking": mean_ci(rms[ok], level),
                 "switch_tracking": mean_ci(sw[ok], level) if at.size else None,
                 "runs_used": int(ok.sum()), "diverged_runs": [int(k) for k in np.flatnonzero(~ok)],
                 "retraining": name in ("shallow", "deep")}  # tube MPC has no network: False
        out_c[name] = entry
        s = entry["switch_tracking"]
        rows.append([LABELS.get(name, name), "—" if name == "tube" else ("yes" if entry["retraining"] else "no"),
                     _fmt(entry["rms_tracking"]["mean"]), _fmt_ci(entry["rms_tracking"]["ci"]),
                     *((_fmt(s["mean"]), _fmt_ci(s["ci"])) if at.size else ()),
                     str(entry["runs_used"]), ", ".join(map(str, entry["diverged_runs"])) or "none"])
    diffs = []
    for a, b in PAIRS:
        if a in per and b in per:
            for metric in ("rms_tracking", "switch_tracking") if at.size else ("rms_tracking",):
                diffs.append(_difference(a, b, metric, per[a][metric], per[b][metric], level))
    for a, b in PAIRS:
        pair = {d["metric"]: d for d in diffs if (d["a"], d["b"]) == (a, b)}
        if pair:
            cells = [_fmt(pair["rms_tracking"]["mean"]), _fmt_ci(pair["rms_tracking"]["ci"])]
            if at.size:
                cells += [_fmt(pair["switch_tracking"]["mean"]), _fmt_ci(pair["switch_tracking"]["ci"])]
            rows.append([f"{LABELS[a]} - {LABELS[b]} (paired)", "", *cells, str(pair["rms_tracking"]["runs_used"]), ""])
    lists = {name: [r.get("episode_rms_tracking") or [] for r in rs] for name, rs in runs.items()}
    count = max(len(v) for vs in lists.values() for v in vs)
    episodes = None
    if count > 1:
        episodes = {"count": count, "rms_tracking": {name: episode_means(vs) for name, vs in lists.items()}}
    pct = f"{100 * level:g} %"
    return {
        "available": True, "level": level, "runs": int(min(len(r) for r in runs.values())), "paired": True,
        "switches": [int(s) for s in switches], "window": w if at.size else None,
        "metrics": {"rms_tracking": METRICS["rms_tracking"],
                    "switch_tracking": METRICS["switch_tracking"].format(w=w) if at.size else None},
        "controllers": out_c, "differences": diffs, "episodes": episodes,
        "table": {"header": ["controller", "retrained", "RMS |x - x^r|", f"{pct} CI",
                             *(("after switches", f"{pct} CI") if at.size else ()), "runs", "diverged runs"],
                  "rows": rows},
    }
