"""Benchmark of the Monte Carlo stage of ``certify`` on the paper's config, against its physical floor.

    .venv/bin/python -m benchmarks.montecarlo [--runs N | --quick] [--workers 2] [--no-profile] [--out DIR]

The stage is timed as ``certify --runs N --workers W`` runs it: ``pipeline.simulate`` with a results
folder (every finished run saved in ``.runs``), the pool's start-up included, on the paper's config
(``deepmpc_verify/examples/wing-rock.yaml``, all its controllers). ``--runs 1000`` is the default,
``--quick`` is 100 runs.

Beside it the physical floor: ``runs x steps x median step time`` summed over the controllers (each
controller's own median step, from the same runs), divided by the workers, i.e. what the stage would
cost if a run were nothing but its control steps; and their ratio. Where the rest of the workers' time
goes is read from the runs themselves (the retraining events' ``seconds``, the loss floors'
``diagnostics_s``, ``run_s``), and once from cProfile over a few runs in this process (``--no-profile``
skips it): the share of the SGD steps (the gradient passes and the momentum updates of the trainer).

Target: the Monte Carlo stage <= 45 s for 1000 runs on 2 workers (a shorter ``--runs`` is
extrapolated linearly, its fixed start-up counted in full), judged twice: on the wall time, and on
the CPU seconds of the stage's processes divided by the workers (what the stage takes on an idle
machine: on a shared one the other users' load inflates the wall time, not the work). Prints a
table (measure, value, target, status), writes ``DIR/montecarlo.json`` and exits 1 when a target
is missed.
"""

from __future__ import annotations

import os

# One BLAS thread in this process too, as in the workers (start_forkserver sets it for them): the cProfile
# pass runs here, and a multi-threaded BLAS on a shared 2-core machine made its small eigh calls 10x slower.
# It must be set before numpy is first imported.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import cProfile  # noqa: E402
import json  # noqa: E402
import pstats  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks.run import PAPER, ROOT, table_header, table_row

TARGET_S, TARGET_RUNS = 45.0, 1000


def _plan():
    from deepmpc_verify.pipeline import design, load

    text = PAPER.read_text()
    return design(load(PAPER), text=text)


class _TreeCPU:
    """CPU seconds of this process and of every process below it (the pool's forkserver and workers), polled.

    On a shared machine the wall time of the stage depends on the other users' load; its CPU time much less:
    ``cpu / workers`` estimates the wall time on an idle machine (the stage's processes each on a core).
    A process is polled every ``interval`` seconds while it lives; its last reading counts.
    """

    def __init__(self, interval: float = 0.2) -> None:
        import threading

        import psutil

        self._psutil, self.interval = psutil, interval
        self._me = psutil.Process()
        self._start = self._me.cpu_times()
        self._seen: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    def _poll(self) -> None:
        while not self._stop.wait(self.interval):
            self._read()

    def _read(self) -> None:
        for p in self._me.children(recursive=True):
            try:
                t = p.cpu_times()
                self._seen[p.pid] = t.user + t.system
            except self._psutil.Error:
                pass

    def __enter__(self) -> "_TreeCPU":
        self._read()
        self._before = dict(self._seen)  # a forkserver started earlier: only what it spends from now on counts
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self._read()
        end = self._me.cpu_times()
        self.main_s = (end.user + end.system) - (self._start.user + self._start.system)
        self.children_s = sum(v - self._before.get(pid, 0.0) for pid, v in self._seen.items())


def stage_time(runs: int, workers: int) -> tuple[float, object, dict]:
    """Wall time of ``pipeline.simulate`` as ``certify`` calls it (a results folder: runs saved in ``.runs``),
    the result, and the CPU seconds of this process and of the pool (:class:`_TreeCPU`)."""
    from deepmpc_verify.pipeline import simulate

    plan = _plan()
    with tempfile.TemporaryDirectory(prefix="deepmpc-mc-bench-") as tmp:
        with _TreeCPU() as cpu:
            t0 = time.perf_counter()
            sim = simulate(plan, runs, workers=workers, resume=tmp)
            wall = time.perf_counter() - t0
    return wall, sim, {"main_s": cpu.main_s, "pool_s": cpu.children_s}


def floor_and_shares(sim, workers: int) -> dict:
    """The physical floor of the runs in ``sim`` and where the workers' time went, from the runs' own records."""
    out = {"controllers": {}}
    cpu_floor = cpu_total = train_s = floors_s = 0.0
    for name, trs in sim.trajectories.items():
        med = float(np.median(np.concatenate([tr.step_us for tr in trs])))
        steps = sum(tr.step_us.size * tr.episodes for tr in trs)
        floor = steps * med * 1e-6
        run_s = sum(tr.run_s or 0.0 for tr in trs)
        diag = sum(tr.diagnostics_s or 0.0 for tr in trs)
        train = sum(e.get("seconds") or 0.0 for tr in trs for e in tr.events)
        out["controllers"][name] = {"median_step_us": med, "steps": steps, "floor_cpu_s": floor, "run_s": run_s,
                                    "diagnostics_s": diag, "training_s": train, "runs": len(trs)}
        cpu_floor += floor
        cpu_total += run_s + diag
        train_s += train
        floors_s += diag
    out.update(floor_cpu_s=cpu_floor, floor_wall_s=cpu_floor / workers, worker_cpu_s=cpu_total,
               training_share=train_s / cpu_total if cpu_total else None,
               floors_share=floors_s / cpu_total if cpu_total else None)
    return out


#: cProfile groups: (label, file suffix, alternatives). An alternative is a tuple of functions whose cumulative
#: times add up (none of them calling another); the group takes the first alternative found in the profile, so
#: that one table reads the code before and after a function was split or renamed.
PROFILE_GROUPS = (
    # The SGD loops: _sgd_epochs (one job) and _stacked_epochs (jobs in lockstep); in older code the loop was
    # inline in train_hidden_layers, and only its gradient passes ("grads") can be told apart (a lower bound).
    ("SGD steps (gradient passes, momentum updates)", "controller/trainer.py", (("_sgd_epochs", "_stacked_epochs"),
                                                                              ("grads",))),
    ("trainings (train_hidden_layers, train_many)", "controller/trainer.py", (("train_many",),
                                                                            ("train_hidden_layers",))),
    # _floors: the floors of one training (fill_floors is the name of a function and of a method calling it).
    ("loss floors (diagnostics after each run)", "controller/trainer.py", (("_floors",),)),
    ("buffer selection (svd rule)", "controller/buffer.py", (("flush_many", "flush"),)),
    ("controller act (features, adaptive input, QP)", "controller/controllers.py", (("act",),)),
    ("controller learn (update, buffer, schedule, trainings)", "controller/controllers.py", (("learn",),)),
)


def profile(runs: int) -> dict:
    """cProfile over ``runs`` runs of every controller in this process, as a worker runs them (one batch of
    runs side by side per controller where the code has ``run_batch``): the shares of :data:`PROFILE_GROUPS`."""
    import deepmpc_verify.montecarlo as mc

    plan = _plan()
    names = tuple(plan.ingredients)
    mc.install_plan(plan.text, names, plan)
    batched = hasattr(mc, "run_batch")

    def work(r0: int, n: int) -> None:
        for name in names:
            if batched:
                mc.run_batch(plan.text, names, mc.Batch(name, tuple(range(r0, r0 + n))))
            else:
                for r in range(r0, r0 + n):
                    mc.run_task(plan.text, names, mc.Task(name, r))

    work(0, 2)  # warm: imports, first calls
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    work(0, runs)
    prof.disable()
    total = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats

    def cum(func: str, suffix: str) -> float:
        return sum(st[3] for (file, _, fn), st in stats.items() if fn == func and file.endswith(suffix))

    groups = {}
    for label, suffix, alternatives in PROFILE_GROUPS:
        s = next((t for t in (sum(cum(f, suffix) for f in alt) for alt in alternatives) if t > 0), 0.0)
        groups[label] = {"s": s, "share": s / total if total else None}
    top = sorted(((st[2], f"{Path(file).name}:{line}({fn})") for (file, line, fn), st in stats.items()), reverse=True)[:12]
    return {"runs": runs, "controllers": list(names), "batched": batched, "total_s": total, "groups": groups,
            "top_tottime": [{"s": s, "function": f} for s, f in top]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=TARGET_RUNS, help=f"runs per controller (default {TARGET_RUNS})")
    ap.add_argument("--quick", action="store_true", help="100 runs (the target is extrapolated)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-profile", action="store_true", help="skip the cProfile pass")
    ap.add_argument("--profile-runs", type=int, default=10, help="runs per controller of the cProfile pass")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    runs = 100 if args.quick else args.runs
    lines, missed = [table_header()], []

    def row(what, value, target="", ok=None):
        lines.append(table_row(what, value, target, ok))
        if ok is False:
            missed.append(what)

    load_before = os.getloadavg()[0]
    wall, sim, cpu = stage_time(runs, args.workers)
    fs = floor_and_shares(sim, args.workers)
    load_after = os.getloadavg()[0]
    idle = (cpu["main_s"] + cpu["pool_s"]) / args.workers
    res = {"runs": runs, "workers": args.workers, "monte_carlo_s": wall, "cpu": cpu, "idle_estimate_s": idle,
           "load_average": [load_before, load_after], "floor": fs,
           "machine": {"cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M")}}
    scale = TARGET_RUNS / runs
    what = f"Monte Carlo stage, paper config, {runs} runs, {args.workers} workers (s)"
    per = "" if runs == TARGET_RUNS else f", per {TARGET_RUNS} runs (linear; start-up counted in full)"
    if runs == TARGET_RUNS:
        row(what, f"{wall:.1f} s", f"<= {TARGET_S:g} s", wall <= TARGET_S)
    else:
        row(what, f"{wall:.1f} s")
        row(f"  the same{per}", f"{wall * scale:.1f} s", f"<= {TARGET_S:g} s", wall * scale <= TARGET_S)
    row("  CPU seconds: this process (run cache, results) / the pool (workers)",
        f"{cpu['main_s']:.1f} / {cpu['pool_s']:.1f} s")
    row(f"  CPU / {args.workers} workers: the stage on an idle machine (estimate{per})", f"{idle * scale:.1f} s",
        f"<= {TARGET_S:g} s", idle * scale <= TARGET_S)
    for name, c in fs["controllers"].items():
        row(f"  {name}: median step (us), steps x median / {args.workers} workers (s)",
            f"{c['median_step_us']:.1f} us, {c['floor_cpu_s'] / args.workers:.1f} s")
    row(f"physical floor: runs x steps x median step / {args.workers} workers (s)", f"{fs['floor_wall_s']:.1f} s")
    row("Monte Carlo stage / physical floor (wall; CPU estimate)",
        f"{wall / fs['floor_wall_s']:.2f}x; {idle / fs['floor_wall_s']:.2f}x")
    row("  workers' time in trainings (events' seconds) / in loss floors",
        f"{100 * fs['training_share']:.0f} % / {100 * fs['floors_share']:.0f} %")
    row("  load average before / after (the machine is shared)", f"{load_before:.1f} / {load_after:.1f}")
    if not args.no_profile:
        pr = profile(args.profile_runs)
        res["profile"] = pr
        how = "side by side" if pr["batched"] else "one by one"
        row(f"cProfile, {pr['runs']} runs of each controller in process, {how} (s)", f"{pr['total_s']:.1f} s")
        for label, g in pr["groups"].items():
            row(f"  {label}", f"{100 * g['share']:.0f} %")
    res["targets"] = {"missed": missed, "all_met": not missed}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "montecarlo.json").write_text(json.dumps(res, indent=2) + "\n")
    print("\n".join(lines))
    print(f"\nwritten: {args.out / 'montecarlo.json'}")
    if missed:
        print(f"targets missed ({len(missed)}): " + "; ".join(missed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
