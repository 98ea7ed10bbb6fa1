"""Benchmark of the judge stage and of the deep step, with targets.

    .venv/bin/python -m benchmarks.judge [--runs 200,1000] [--workers 2] [--fresh] [--skip judge,step]

(judge) The ``judge`` stage (claims along every trajectory, the transient of every run, the observed
    bounds, the verdicts) on the paper's config (``deepmpc_verify/examples/wing-rock.yaml``) for each
    number of runs. The simulation is built once per config and number of runs with ``--workers``
    processes and kept under ``/tmp/deepmpc-judge-bench/<config sha256>-<runs>/`` (the saved
    ``trajectories.npz`` and ``simulation.json``), so that a rerun times the judge alone;
    ``--fresh`` simulates again. The design and the proof are made in this process (a few seconds)
    and every judge call gets a fresh plan, so that no transient proof is reused from an earlier call.
    Target: judge <= 5 s for 1000 runs.
(step) The deep step (features, adaptive input, MPC solve, adaptive update, buffer) against a bare
    warm-started DAQP solve of the same QP, measured as section (a) of ``benchmarks/run.py`` does
    (its own functions, three alternating repetitions, the median ratio). Target: <= 4x.

Prints a table (measure, value, target, status) and exits 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.run import PAPER, STEP_TARGET, qp_baselines, step_latencies, table_header, table_row

CACHE = Path("/tmp/deepmpc-judge-bench")
JUDGE_TARGET_S, JUDGE_TARGET_RUNS = 5.0, 1000


def _simulation(plan, runs: int, workers: int, fresh: bool):
    """The simulation of ``runs`` runs of the plan's config: from the cache, or simulated and saved there."""
    from deepmpc_verify.config import config_sha256
    from deepmpc_verify.pipeline import simulate
    from deepmpc_verify.simulation import SimulationResult, write_simulation

    folder = CACHE / f"{config_sha256(plan.cfg)}-{runs}"
    if fresh or not (folder / "trajectories.npz").exists():
        t0 = time.perf_counter()
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "trajectories.npz").unlink(missing_ok=True)
        # Finished runs are kept in folder/.runs until the simulation is written: an interrupted rerun resumes.
        sim = simulate(plan, runs, workers=workers, resume=folder)
        print(f"simulated {runs} runs with {workers} workers in {time.perf_counter() - t0:.0f} s; saved in {folder}",
              file=sys.stderr)
        write_simulation(sim, folder, figures=False)
    return SimulationResult.load(folder, plan)


def judge_time(runs: int, workers: int, fresh: bool, repeat: int) -> dict:
    """Seconds of ``judge`` for ``runs`` runs of the paper's config, median of ``repeat`` calls.

    Every call gets a plan and a proof of its own: the transient laws and proofs a plan caches are not reused.
    """
    from deepmpc_verify.pipeline import design, judge, prove

    text = PAPER.read_text()
    sim = None
    times = []
    for _ in range(repeat):
        plan = design(text_config(text), text=text)
        proved = prove(plan)
        if sim is None:
            sim = _simulation(plan, runs, workers, fresh)
        sim.plan = plan
        t0 = time.perf_counter()
        judge(plan, proved, sim)
        times.append(time.perf_counter() - t0)
    return {"runs": runs, "median_s": float(np.median(times)), "times_s": times}


def text_config(text: str):
    from deepmpc_verify.config import load_config_text

    return load_config_text(text)


def step_ratio(repetitions: int, samples: int) -> dict:
    """Section (a) of benchmarks/run.py: deep step median over a bare DAQP solve, alternating, median ratio."""
    text = PAPER.read_text()
    ratios, deep, bare = [], [], []
    for _ in range(repetitions):
        steps, trajs = step_latencies(text, 400)
        base = qp_baselines(text, trajs["deep"], samples)
        deep.append(steps["deep"]["median_us"])
        bare.append(base["bare_daqp_us"]["median"])
        ratios.append(deep[-1] / bare[-1])
    k = int(np.argsort(ratios)[len(ratios) // 2])
    return {"ratio": ratios[k], "ratios": ratios, "deep_us": deep, "bare_us": bare, "median_repetition": k,
            "steps": steps}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=f"200,{JUDGE_TARGET_RUNS}", help="comma-separated numbers of runs to judge")
    ap.add_argument("--workers", type=int, default=2, help="workers of the simulation that is cached")
    ap.add_argument("--fresh", action="store_true", help="simulate again rather than use the cached simulation")
    ap.add_argument("--repeat", type=int, default=1, help="judge calls per number of runs (median)")
    ap.add_argument("--skip", default="", help="comma-separated sections to skip: judge,step")
    ap.add_argument("--samples", type=int, default=300, help="QP solves of the bare DAQP baseline per repetition")
    args = ap.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))
    lines, missed = [table_header()], []

    def row(what, value, target="", ok=None):
        lines.append(table_row(what, value, target, ok))
        if ok is False:
            missed.append(what)

    if "judge" not in skip:
        for runs in sorted({int(r) for r in args.runs.split(",") if r}):
            jt = judge_time(runs, args.workers, args.fresh, args.repeat)
            if runs == JUDGE_TARGET_RUNS:
                row(f"judge, paper config, {runs} runs (s)", f"{jt['median_s']:.2f} s", f"<= {JUDGE_TARGET_S:g} s",
                    jt["median_s"] <= JUDGE_TARGET_S)
            else:
                row(f"judge, paper config, {runs} runs (s)", f"{jt['median_s']:.2f} s")
    if "step" not in skip:
        st = step_ratio(3, args.samples)
        for name in ("tube", "shallow", "deep"):
            s = st["steps"][name]
            row(f"{name} step median / p99 (us, last repetition)", f"{s['median_us']:.2f} / {s['p99_us']:.0f}")
        row("deep step / bare DAQP (us, per repetition)",
            ", ".join(f"{d:.1f}/{b:.2f}" for d, b in zip(st["deep_us"], st["bare_us"])))
        row("deep step / bare DAQP solve (median of repetitions)", f"{st['ratio']:.2f}x", f"<= {STEP_TARGET:g}x",
            st["ratio"] <= STEP_TARGET)
    print("\n".join(lines))
    if missed:
        print(f"targets missed ({len(missed)}): " + "; ".join(missed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
