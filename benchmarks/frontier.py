"""Benchmark of the certification frontier (``deepmpc-verify frontier``) on the paper's config.

    .venv/bin/python -m benchmarks.frontier [--runs 3] [--workers 2] [--baseline DIR] [--json FILE]

Times :func:`deepmpc_verify.frontier.frontier` on
``deepmpc_verify/examples/wing-rock.yaml`` with 2 worker processes and the
sensitivity study included (what ``deepmpc-verify frontier CONFIG --workers 2``
runs), ``--runs`` times, each in a fresh interpreter (the pool's start-up
and the first proof in each worker included), and prints:

* the wall time (median, min, max over the runs) against the target
  ``TARGET_S`` (20 s);
* the CPU time of all the study's processes (this one, the forkserver and
  the workers, polled with psutil), and half of it: about the wall time on
  2 idle cores;
* the number of proofs (evaluations: a design and a proof at one scale),
  the wall time per proof and, where the code records it, the CPU time
  per proof and in all proofs (the machines are shared: CPU seconds do not
  grow with the load as wall seconds do; ``cpu / workers`` is about what
  an idle machine would take);
* the load average before and after;
* unless ``--no-cpu``, the CPU time of the whole study run once in one
  process (``workers=1``: everything is in that process), and half of it,
  about what 2 idle cores would take;
* whether every run (2 workers, and the one-process run) gave the same
  ``frontier.json`` (a miss if not);
* per condition, the largest certified scale and its bracket's relative
  width ``hi / lo - 1`` against ``TARGET_WIDTH`` (0.1 %), and the widths of
  the sensitivity study (``sensitivity_tol``).

``--baseline DIR`` also times the same call with the code of another
checkout (e.g. ``git archive`` of an older commit unpacked in DIR) in the
same session, runs interleaved, and prints both (before / after).

The command exits 1 when a target is missed (and says which), 0 when all
are met.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "deepmpc_verify" / "examples" / "wing-rock.yaml"
#: Wall time of the whole study (base frontiers and sensitivity) on 2 workers, seconds.
TARGET_S = 20.0
#: Relative width ``hi / lo - 1`` of every base bracket.
TARGET_WIDTH = 1e-3

#: Run in a child interpreter whose working directory is the checkout timed: one study, its result as JSON.
_CHILD = r"""
import json, os, sys, threading, time
import psutil
t0, c0 = time.perf_counter(), time.process_time()
me, seen, stop = psutil.Process(), {}, threading.Event()

def read():  # the CPU seconds of every process below this one (the forkserver, the workers), while they live
    for p in me.children(recursive=True):
        try:
            t = p.cpu_times()
            seen[p.pid] = t.user + t.system
        except psutil.Error:
            pass

def poll():
    while not stop.wait(0.2):
        read()

threading.Thread(target=poll, daemon=True).start()
from deepmpc_verify.frontier import frontier
res = frontier(sys.argv[1], workers=int(sys.argv[2]), sensitivity=True)
stop.set()
read()
res["timings"]["process_wall_s"] = time.perf_counter() - t0
res["timings"]["process_cpu_s"] = time.process_time() - c0  # this process (all of the study with workers=1)
res["timings"]["tree_cpu_s"] = res["timings"]["process_cpu_s"] + sum(seen.values())
print(json.dumps({k: res[k] for k in ("scale", "sensitivity", "timings", "headline")}, default=str))
"""


def _load() -> float:
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def run_once(checkout: Path, config: Path, workers: int) -> dict:
    """One study in a fresh interpreter running the code of ``checkout``; its scale, sensitivity and timings."""
    env = {**os.environ, "PYTHONPATH": str(checkout), "PYTHONDONTWRITEBYTECODE": "1"}
    load0 = _load()
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(config), str(workers)], cwd=checkout, env=env,
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"the study in {checkout} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["load"] = [load0, _load()]
    t = out["timings"]
    print(f"  {checkout}, {workers} worker{'s' if workers > 1 else ''}: {t['process_wall_s']:.1f} s wall, "
          f"{t['evaluations']} proofs (load {load0:.1f}->{out['load'][1]:.1f})", file=sys.stderr, flush=True)
    return out


def summary(runs: list[dict], single: dict | None = None) -> dict:
    """Median, min and max wall time; proofs; per-proof times; brackets' widths (of the last run); the CPU time of
    the study in one process (``single``, a workers=1 run), if any."""
    walls = [r["timings"]["process_wall_s"] for r in runs]
    t = runs[-1]["timings"]
    n = t["evaluations"]
    cpu = t.get("evaluation_cpu_s")
    trees = [r["timings"]["tree_cpu_s"] for r in runs]
    results = {json.dumps({k: r[k] for k in ("scale", "sensitivity", "headline")}, sort_keys=True)
               for r in runs + ([single] if single else [])}
    out = {
        "identical": len(results) == 1,
        "wall_s": {"median": statistics.median(walls), "min": min(walls), "max": max(walls), "runs": walls},
        "tree_cpu_s": {"median": statistics.median(trees), "runs": trees},
        "frontier_total_s": [r["timings"]["total_s"] for r in runs],
        "proofs": n,
        "proofs_base": t.get("evaluations_base"),
        "wall_per_proof_s": statistics.median(walls) / n,
        "proof_wall_s_mean": t["evaluation_s"]["mean"],
        "proof_cpu_s_mean": None if cpu is None else cpu["mean"],
        "proofs_cpu_s": None if cpu is None else cpu["total"],
        "rounds": t.get("rounds"),
        "load": [r["load"] for r in runs],
        "headline": runs[-1]["headline"],
        "brackets": {},
        "sensitivity_brackets": {},
        "one_process": None if single is None else {
            "wall_s": single["timings"]["process_wall_s"], "cpu_s": single["timings"]["process_cpu_s"],
            "proofs": single["timings"]["evaluations"], "load": single["load"],
            "cpu_per_proof_s": single["timings"]["process_cpu_s"] / single["timings"]["evaluations"]},
    }
    for name, c in runs[-1]["scale"]["conditions"].items():
        lo, hi = c.get("bracket", [None, None])
        out["brackets"][name] = {"largest_certified": lo, "bracket": [lo, hi],
                                 "width": None if None in (lo, hi) else hi / lo - 1.0}
    for knob, entry in ((runs[-1].get("sensitivity") or {}).get("knobs") or {}).items():
        for name, c in entry.items():
            if isinstance(c, dict) and "bracket" in c:
                lo, hi = c["bracket"]
                out["sensitivity_brackets"][f"{knob}: {name}"] = None if None in (lo, hi) else hi / lo - 1.0
    return out


def study(runs: int = 3, workers: int = 2, config: Path = PAPER, cpu: bool = False) -> dict:
    """The summary of ``runs`` studies of this checkout (for ``benchmarks.run``), with the one-process CPU run
    when ``cpu``."""
    done = [run_once(ROOT, Path(config).resolve(), workers) for _ in range(runs)]
    return summary(done, run_once(ROOT, Path(config).resolve(), 1) if cpu else None)


def _fmt(v, spec=".3g") -> str:
    return "-" if v is None else format(v, spec)


def report(label: str, s: dict) -> list[str]:
    w = s["wall_s"]
    lines = [f"{label}:",
             f"  wall time (2 workers, sensitivity included)  median {w['median']:.1f} s  "
             f"(min {w['min']:.1f}, max {w['max']:.1f}, {len(w['runs'])} runs; target <= {TARGET_S:g} s)",
             f"  proofs  {s['proofs']}" + (f" ({s['proofs_base']} for the base frontiers)" if s["proofs_base"] else "")
             + (f", {s['rounds']} rounds" if s["rounds"] else ""),
             f"  per proof  wall {s['wall_per_proof_s']:.2f} s of the study's wall time; one proof {s['proof_wall_s_mean']:.2f} s "
             f"wall, {_fmt(s['proof_cpu_s_mean'], '.2f')} s CPU (all proofs: {_fmt(s['proofs_cpu_s'], '.1f')} CPU s)",
             f"  frontier.json the same in every run (2 workers and 1): {'yes' if s['identical'] else 'NO'}",
             f"  CPU of the study's processes (this one, the forkserver, the workers)  median "
             f"{s['tree_cpu_s']['median']:.1f} s: on 2 idle cores about {s['tree_cpu_s']['median'] / 2:.1f} s",
             "  load average  " + ", ".join(f"{a:.1f}->{b:.1f}" for a, b in s["load"])]
    one = s.get("one_process")
    if one:
        lines.append(f"  in one process (workers=1): {one['cpu_s']:.1f} CPU s, {one['wall_s']:.1f} s wall, "
                     f"{one['cpu_per_proof_s']:.2f} CPU s per proof (load {one['load'][0]:.1f}->{one['load'][1]:.1f}); "
                     f"on 2 idle cores about {one['cpu_s'] / 2:.1f} s + start-up")
    for name, b in s["brackets"].items():
        lines.append(f"  {name:18s} largest certified {_fmt(b['largest_certified'], '.7g')}  bracket "
                     f"[{_fmt(b['bracket'][0], '.7g')}, {_fmt(b['bracket'][1], '.7g')}]  width "
                     f"{_fmt(None if b['width'] is None else 100 * b['width'], '.3g')} % (target <= {100 * TARGET_WIDTH:g} %)")
    if s["sensitivity_brackets"]:
        widths = [v for v in s["sensitivity_brackets"].values() if v is not None]
        lines.append(f"  sensitivity brackets  {len(widths)} closed, widest {_fmt(100 * max(widths) if widths else None)} %")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="studies timed (the median is reported); default 3")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--config", type=Path, default=PAPER)
    ap.add_argument("--baseline", type=Path, default=None,
                    help="a checkout of older code to time in the same session (before / after)")
    ap.add_argument("--json", type=Path, default=None, help="write the numbers here")
    ap.add_argument("--no-cpu", action="store_true",
                    help="skip the one-process run (workers=1) that measures the study's CPU time")
    args = ap.parse_args(argv)
    config = args.config.resolve()
    after, before = [], []
    for _ in range(args.runs):
        if args.baseline is not None:
            before.append(run_once(args.baseline.resolve(), config, args.workers))
        after.append(run_once(ROOT, config, args.workers))
    single_after = single_before = None
    if not args.no_cpu:
        if args.baseline is not None:
            single_before = run_once(args.baseline.resolve(), config, 1)
        single_after = run_once(ROOT, config, 1)
    results = {"config": str(config), "workers": args.workers, "target_s": TARGET_S, "target_width": TARGET_WIDTH,
               "after": summary(after, single_after)}
    lines = []
    if before:
        results["before"] = summary(before, single_before)
        lines += report(f"before ({args.baseline})", results["before"]) + [""]
        speedup = results["before"]["wall_s"]["median"] / results["after"]["wall_s"]["median"]
        results["speedup"] = speedup
    lines += report("after (this checkout)", results["after"])
    if before:
        lines += ["", f"speed-up of the median wall time: {results['speedup']:.1f}x"]
    misses = []
    a = results["after"]
    if not a["wall_s"]["median"] <= TARGET_S:
        misses.append(f"wall time {a['wall_s']['median']:.1f} s > {TARGET_S:g} s")
    if not a["identical"]:
        misses.append("frontier.json differs between runs (workers 1 and 2 must give the same)")
    for name, b in a["brackets"].items():
        if b["width"] is not None and not b["width"] <= TARGET_WIDTH * (1 + 1e-9):
            misses.append(f"{name}: bracket width {100 * b['width']:.3g} % > {100 * TARGET_WIDTH:g} %")
    results["misses"] = misses
    lines.append("targets met" if not misses else "MISSED: " + "; ".join(misses))
    print("\n".join(lines))
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 1 if misses else 0


if __name__ == "__main__":
    sys.exit(main())
