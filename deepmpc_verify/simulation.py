"""The ``simulate`` job: Monte Carlo runs, summary, files and figures (DESIGN section 6)."""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from controller.closed_loop import Trajectory

from .ablation import ablation, episode_means, tracking_errors
from .build import Plan, switch_instants
from .config import Config, config_sha256
from .montecarlo import Executor, Task, run_monte_carlo
from .output import begin_generation, figures_wanted, write_json, write_manifest, write_npz

TRAJECTORY_FIELDS = ("x", "u", "u_a", "u_m", "h", "h_det", "x_ref", "u_ref", "V", "K_norms", "predicted_next", "terminal", "mpc_inputs", "phi")


def state_violation(x: np.ndarray, x_min: np.ndarray, x_max: np.ndarray) -> float:
    """Largest Euclidean distance of any row of ``x`` from the box ``X`` (0 inside; NaN rows skipped)."""
    excess = np.maximum(np.maximum(x - x_max, x_min - x), 0.0)
    dist = np.linalg.norm(excess, axis=-1)
    dist = dist[np.isfinite(dist)]
    return float(np.max(dist)) if dist.size else 0.0


def input_violation(u: np.ndarray, u_max: np.ndarray) -> float:
    """Largest amount by which any ``|u_i|`` exceeds ``u_max_i`` (0 if none; NaN skipped)."""
    ex = np.maximum(np.abs(u) - u_max, 0.0)
    ex = ex[np.isfinite(ex)]
    return float(np.max(ex)) if ex.size else 0.0


def stack(trajs: list[Trajectory]) -> dict[str, np.ndarray]:
    return {f: np.stack([getattr(tr, f) for tr in trajs]) for f in TRAJECTORY_FIELDS}


@dataclass
class SimulationResult:
    plan: Plan
    trajectories: dict[str, list[Trajectory]]
    arrays: dict[str, dict[str, np.ndarray]]
    summary: dict
    run_info: dict

    @property
    def runs(self) -> int:
        """Runs per controller."""
        return int(next(iter(self.arrays.values()))["x"].shape[0])

    @classmethod
    def load(cls, directory: Path, plan: Plan | None = None) -> SimulationResult:
        """The saved evidence of a results folder (``simulation.json``, ``trajectories.npz``, ``run.json``).

        The per-run ``Trajectory`` objects are not saved: ``trajectories`` is empty.
        """
        from .output import read_json

        d = Path(directory)
        run = d / "run.json"
        return cls(plan=plan, trajectories={}, arrays=load_arrays(d / "trajectories.npz"),
                   summary=read_json(d / "simulation.json"),
                   run_info=read_json(run) if run.exists() else {})


def rms_tracking(tr: Trajectory) -> float:
    """RMS over steps of the tracking error ``|x_t - x^r_t|_2`` (``t = 0 .. T-1``); infinite for a diverged run.

    Unlike ``|x_t|``, which the governor's transient dominates (the same for every controller), this is what
    the controllers differ in.
    """
    if tr.diverged_at is not None:
        return float("inf")
    return float(np.sqrt(np.mean(tracking_errors(tr.x, tr.x_ref) ** 2)))


def summarise(plan: Plan, trajectories: dict[str, list[Trajectory]], text_sha: str) -> dict:
    cfg, dz = plan.cfg, plan.dz
    controllers = {}
    for name, trajs in trajectories.items():
        rms = np.array([tr.rms_state() for tr in trajs])
        track = np.array([rms_tracking(tr) for tr in trajs])
        diverged = [r for r, tr in enumerate(trajs) if tr.diverged_at is not None]
        events = [e for tr in trajs for e in tr.events]
        controllers[name] = {
            "runs": len(trajs),
            "steps": int(trajs[0].u.shape[0]),
            "rms_state": float(rms.mean()),
            "rms_state_std": float(rms.std(ddof=1)) if len(rms) > 1 else 0.0,
            "rms_state_per_run": [float(v) for v in rms],
            "rms_tracking": float(track.mean()),
            "rms_tracking_std": float(track.std(ddof=1)) if len(track) > 1 else 0.0,
            "rms_tracking_per_run": [float(v) for v in track],
            "max_state_violation": max(state_violation(tr.x, dz.x_min, dz.x_max) for tr in trajs),
            "max_input_violation": max(input_violation(tr.u, dz.u_max) for tr in trajs),
            "max_abs_u_a": float(max(np.abs(tr.u_a).max() for tr in trajs)),
            "final_abs_state": float(np.mean([np.linalg.norm(tr.x[-1]) for tr in trajs])),
            "retrainings_applied": sum(1 for e in events if e["status"] == "applied"),
            "retrainings_other": sorted({e["status"] for e in events if e["status"] != "applied"}),
            "qp_fallbacks": int(sum(tr.qp_fallbacks for tr in trajs)),
            "diverged_runs": diverged,
            "trainer_died_runs": [r for r, tr in enumerate(trajs) if any(e["status"] == "trainer_died" for e in tr.events)],
            "governor_sets_per_run": ["X_r, U_r" if plan.sets(name, r).tightened else "X, U'" for r in range(len(trajs))],
        }
        if cfg.simulation.episodes > 1:
            controllers[name]["rms_tracking_per_episode"] = episode_means([tr.episode_rms_tracking for tr in trajs])
    comparison = {}
    if "tube" in controllers:
        base = controllers["tube"]["rms_state"]
        for name in controllers:
            if name != "tube" and base > 0:
                comparison[f"{name}_vs_tube_rms_reduction"] = 1.0 - controllers[name]["rms_state"] / base
    design = {}
    for name, ing in plan.ingredients.items():
        design[name] = {
            "u_prime": [float(v) for v in ing.u_prime],
            "ua_max": [float(v) for v in ing.bounds.ua_max_i],
            "terminal": ing.terminal.method,
            "tightening": ing.tightening,
            "tightening_feasible": ing.tightening_feasible,
            "tightening_reason": ing.tightening_reason,
            "governor_sets": "X_r, U_r" if plan.governor_sets[name].tightened else "X, U'",
            "X_r": {"lo": [float(v) for v in plan.governor_sets[name].lo], "hi": [float(v) for v in plan.governor_sets[name].hi]},
            "U_r": [float(v) for v in plan.governor_sets[name].u_r],
            "notes": ing.notes + ([plan.governor_notes[name]] if name in plan.governor_notes else []),
        }
    meta = {
        "dt": dz.dt,
        "states": dz.states,
        "inputs": dz.inputs,
        "x_min": [float(v) for v in dz.x_min],
        "x_max": [float(v) for v in dz.x_max],
        "u_max": [float(v) for v in dz.u_max],
        "switch_instants": switch_instants(cfg, cfg.simulation.steps),
        "governor_horizon": dz.N_gov,
        "horizon": dz.N,
        "ua_max": {n: [float(v) for v in i.bounds.ua_max_i] for n, i in plan.ingredients.items()},
    }
    steps = cfg.simulation.steps
    runs = {name: [{"x": tr.x, "x_ref": tr.x_ref, "episode_rms_tracking": tr.episode_rms_tracking} for tr in trajs]
            for name, trajs in trajectories.items()}
    return {
        "schema": "deepmpc-verify/simulation/v1",
        "config_sha256": text_sha,
        "meta": meta,
        "name": cfg.name,
        "seed": cfg.seed,
        "h_bound": plan.h_bound.to_dict(),
        "controllers": controllers,
        "comparison": comparison,
        "design": design,
        "ablation": ablation(runs, switch_instants(cfg, steps), steps),
    }


def run_simulation(
    cfg: Config,
    text: str,
    plan: Plan,
    controllers: list[str],
    runs: int,
    executor: Executor,
    on_done: Callable[[Task, Trajectory], None] | None = None,
    cache=None,
) -> SimulationResult:
    from .montecarlo import install_plan

    start = time.perf_counter()
    install_plan(text, tuple(controllers), plan)
    trajs = run_monte_carlo(text, controllers, runs, executor, on_done=on_done, cache=cache)
    total = time.perf_counter() - start
    arrays = {name: stack(ts) for name, ts in trajs.items()}
    summary = summarise(plan, trajs, config_sha256(cfg))
    timings = {"total_s": total, "controllers": {}}
    for name, ts in trajs.items():
        us = np.concatenate([tr.step_us for tr in ts])
        entry = {"step_us": {"median": float(np.median(us)), "p99": float(np.percentile(us, 99))}}
        # Wall time of one run (set-up, steps and training; per worker), and how it compares with
        # its steps at the median step time (runs loaded from the run cache have none).
        run_s = [tr.run_s for tr in ts if tr.run_s is not None]
        if run_s:
            med = float(np.median(run_s))
            steps = float(np.median([tr.step_us.size * tr.episodes for tr in ts]))
            entry["run_s"] = {"median": med, "p99": float(np.percentile(run_s, 99)), "runs": len(run_s)}
            step_s = steps * entry["step_us"]["median"] * 1e-6
            entry["run_over_steps"] = med / step_s if step_s > 0 else None
        diag = [tr.diagnostics_s for tr in ts if tr.diagnostics_s is not None]
        if diag:
            # Measured after each run and not part of run_s: the loss floors of the training events.
            entry["diagnostics_s"] = {"median": float(np.median(diag))}
        timings["controllers"][name] = entry
    run_info = {
        "schema": "deepmpc-verify/run/v1",
        "timings": timings,
        "workers": getattr(executor, "workers", 1),
        "qp_fallbacks": {name: int(sum(tr.qp_fallbacks for tr in ts)) for name, ts in trajs.items()},
        "training_events": {name: [tr.events for tr in ts] for name, ts in trajs.items() if name != "tube"},
        "versions": _versions(),
    }
    return SimulationResult(plan=plan, trajectories=trajs, arrays=arrays, summary=summary, run_info=run_info)


def _versions() -> dict:
    """The versions of the libraries the results depend on, from the packages' metadata where the module is not
    loaded (importing torch for its version string alone cost this process 1.4 s of CPU beside the workers)."""
    import sys
    from importlib.metadata import PackageNotFoundError, version

    def of(module: str, dist: str | None = None) -> str | None:
        loaded = sys.modules.get(module)
        if loaded is not None and getattr(loaded, "__version__", None):
            return loaded.__version__
        try:
            return version(dist or module)
        except PackageNotFoundError:
            return None

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": of("scipy"),
        "cvxpy": of("cvxpy"),
        "torch": of("torch"),
        "daqp": version("daqp"),
    }


def write_simulation(result: SimulationResult, out: Path, figures: bool = True) -> list[Path]:
    """``simulation.json``, ``trajectories.npz``, ``run.json`` and the figures in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    begin_generation(out, ("fig_states.png", "fig_inputs.png", "fig_learned.png"))
    written = [write_json(out / "simulation.json", result.summary)]
    flat = {f"{name}/{k}": v for name, arrs in result.arrays.items() for k, v in arrs.items()}
    written.append(write_npz(out / "trajectories.npz", flat))
    if figures and figures_wanted():
        written += make_figures(result, out)
    written.append(write_json(out / "run.json", result.run_info))
    written.append(write_manifest(out, ("simulation.json", "trajectories.npz", "run.json"), command="simulate",
                                  config_sha256=result.summary.get("config_sha256")))
    return written


def make_figures(result: SimulationResult, out: Path) -> list[Path]:
    return figures_from_saved(result.arrays, result.summary, out)


def figures_from_saved(arrays: dict, summary: dict, out: Path) -> list[Path]:
    """The simulation figures from saved data only (so ``report DIR`` can redraw them)."""
    from . import figures

    meta = summary["meta"]
    names = list(arrays)
    dt = meta["dt"]
    rms = {n: summary["controllers"][n]["rms_state"] for n in names}
    paths = [
        figures.paper_figure(arrays, names, meta["switch_instants"], dt, meta["states"][0],
                             (meta["x_min"][0], meta["x_max"][0]), out / "fig_states.png", rms),
        figures.inputs_figure(arrays, names, dt, np.asarray(meta["u_max"]),
                              {n: np.asarray(meta["ua_max"][n]) for n in names}, meta["inputs"], out / "fig_inputs.png"),
    ]
    learned = figures.learned_figure(arrays, names, dt, meta["inputs"], out / "fig_learned.png")
    if learned:
        paths.append(learned)
    return paths


def load_arrays(path: Path, digests: dict | None = None) -> dict[str, dict[str, np.ndarray]]:
    """``trajectories.npz`` back into ``{controller: {field: array}}``, read once through
    :func:`~deepmpc_verify.config.read_guarded` (a FIFO, a device or a file above ``MAX_NPZ_BYTES`` is refused,
    never waited on); its SHA-256 goes to ``digests`` (keyed by the file name) when given.

    Read without pickle (an object array is refused) and every array
    loaded now, so a damaged file fails here.

    Raises
    ------
    ConfigError
        The file is not a readable npz of numeric ``controller/field``
        arrays (truncated, pickled objects, other names or dtypes); the message names the file.
    """
    import hashlib
    import io
    import zipfile
    import zlib

    from .config import ConfigError, read_guarded
    from .output import MAX_NPZ_BYTES

    path = Path(path)
    data = read_guarded(path, MAX_NPZ_BYTES)
    if digests is not None:
        digests[path.name] = hashlib.sha256(data).hexdigest()
    magic = data[:6]
    if magic.startswith(b"\x93NUMPY"):
        raise ConfigError(f"{path}: not an npz archive (a single array)")
    if not magic.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        raise ConfigError(f"{path}: not an npz archive" + ("" if magic else " (empty)"))
    out: dict[str, dict[str, np.ndarray]] = {}
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            for key in npz.files:
                name, sep, field = key.partition("/")
                if not (sep and name and field):
                    raise ConfigError(f"{path}: array {key!r} is not named controller/field")
                try:
                    arr = npz[key]
                except ValueError as exc:
                    if "pickle" in str(exc).lower():
                        raise ConfigError(f"{path}: array {key!r} holds objects (pickled data, which is not loaded)") from None
                    raise
                if arr.dtype.kind not in "biuf":
                    raise ConfigError(f"{path}: array {key!r} holds {arr.dtype} values, not numbers")
                out.setdefault(name, {})[field] = arr
    except ConfigError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, KeyError, NotImplementedError) as exc:
        raise ConfigError(f"{path}: damaged or not an npz archive ({type(exc).__name__}: {exc})") from None
    if not out:
        raise ConfigError(f"{path}: holds no arrays")
    return out
