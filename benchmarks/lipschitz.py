"""Benchmark of the proven Lipschitz bound of the feature network (``certificates.lipschitz``).

    .venv/bin/python -m benchmarks.lipschitz [--quick] [--timeout S] [--json FILE] [--cache FILE] [--only N,...]

For random networks (``controller.network.init_weights``, weights and
biases times ``SCALE``) of the sizes ``[2,5,5,3]``, ``[2,32,32,16]``,
``[8,64,64,32]``, ``[8,128,128]`` and ``[8,64,64,64,64]`` (256 hidden
neurons each, the second in widths a config accepts today), each with the
activation patterns of ``PATTERNS`` (two of them above
``CLARABEL_MAX_NEURONS`` neurons, where the reference takes minutes), it prints:

* the tool's proven bound (``lipsdp_neuron(...).bound``: the verified
  LipSDP bound, or the product of norms when the proof failed) and whether it
  was verified;
* its wall time, the median of 3 calls in one process (the first call
  included; the 3 bounds must be byte-identical);
* the float LipSDP-Neuron optimum of an independent, plain cvxpy model
  (``reference_lipsdp``: ``minimise rho`` over ``rho`` and one multiplier
  per neuron, one LMI of order ``d + neurons``), solved by a named solver:
  ``cp.CLARABEL`` up to ``CLARABEL_MAX_NEURONS`` hidden neurons, ``cp.SCS``
  (``eps_abs = eps_rel = SCS_EPS``) above, and its wall time;
* for context, the wall time of one ``network_lipschitz`` (the certificate's
  ``L_phi``: both bounds and the empirical side on ``[-1, 1]^d``);
* the ratio bound / optimum and the targets: the tool's median time at most
  ``TARGET_S`` seconds, the ratio at most ``TARGET_RATIO``, the 3 bounds equal.

Every measurement runs in its own child process (a fresh interpreter, cut
off after ``--timeout`` seconds: the solvers of a big SDP can run for
minutes and take gigabytes), so a hang is a miss, not a stuck benchmark.
The command exits 1 when any target is missed (and says which), 0 when all
are met.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: The last has 256 hidden neurons in the widths a config takes today (at most 64 a layer).
SIZES = ([2, 5, 5, 3], [2, 32, 32, 16], [8, 64, 64, 32], [8, 128, 128], [8, 64, 64, 64, 64])
#: Activation patterns, one per hidden layer (cycled to the depth); the last of each is bounded, as configs need.
PATTERNS = {
    "relu": ("relu", "relu", "tanh"),
    "tanh": ("tanh", "tanh", "tanh"),
    "mixed": ("leaky_relu", "sigmoid", "tanh"),
    "other": ("elu", "softplus", "sigmoid"),
}
#: The identity activation (a linear layer, multiplied into its neighbours) on the smallest size only.
IDENTITY = ("tanh", "identity", "tanh")
SCALE = 2.0
SEED = 20240601
TARGET_S = 10.0
TARGET_RATIO = 1.01
CLARABEL_MAX_NEURONS = 80
SCS_EPS = 1e-5
REPEATS = 3

SLOPES = {"relu": (0.0, 1.0), "tanh": (0.0, 1.0), "sigmoid": (0.0, 0.25), "softplus": (0.0, 1.0),
          "elu": (0.0, 1.0), "leaky_relu": (0.01, 1.0), "identity": (1.0, 1.0)}


def network(sizes, acts, seed):
    from controller.network import init_weights

    w = init_weights(list(sizes), np.random.default_rng(seed))
    return tuple((SCALE * W, SCALE * b) for W, b in w)


def activations(pattern: tuple[str, ...], depth: int) -> tuple[str, ...]:
    if depth == len(pattern):
        return tuple(pattern)
    acts = [pattern[k % (len(pattern) - 1)] for k in range(depth - 1)] + [pattern[-1]]
    return tuple(acts)


def cases(quick: bool):
    out = []
    for sizes in SIZES:
        depth = len(sizes) - 1
        # The reference SDP of the big sizes takes minutes: two patterns there, all four on the small ones.
        names = ("relu", "mixed") if quick or sum(sizes[1:]) > CLARABEL_MAX_NEURONS else tuple(PATTERNS)
        pats = [(name, activations(PATTERNS[name], depth)) for name in names]
        if sizes == SIZES[0]:
            pats.append(("identity", IDENTITY))
        for k, (name, acts) in enumerate(pats):
            out.append({"sizes": list(sizes), "pattern": name, "acts": list(acts), "seed": SEED + 97 * k + sum(sizes)})
    return out


# --------------------------------------------------------------------------- the independent reference


def reference_lipsdp(weights, acts, solver: str) -> float:
    """The float LipSDP-Neuron optimum ``sqrt(rho*)`` of a plain cvxpy model (not the tool's code).

    Identity layers are multiplied into their neighbours in floats; one
    diagonal multiplier ``T_k`` per non-identity layer; the LMI is written by
    blocks over ``(x, z_1, ..., z_L)``.
    """
    import cvxpy as cp

    d = weights[0][0].shape[1]
    layers, slopes = [], []
    pend = np.eye(d)
    for (W, _), act in zip(weights, acts):
        cur = np.asarray(W, float) @ pend
        if act == "identity":
            pend = cur
            continue
        layers.append(cur)
        slopes.append(SLOPES[act])
        pend = np.eye(cur.shape[0])
    C = pend
    sizes = [d] + [W.shape[0] for W in layers]
    rho = cp.Variable(nonneg=True)
    lams = [cp.Variable(n, nonneg=True) for n in sizes[1:]]
    K = len(sizes)
    blocks = [[np.zeros((sizes[i], sizes[j])) for j in range(K)] for i in range(K)]
    blocks[0][0] = -rho * np.eye(d)
    for k, (W, (a, b), lam) in enumerate(zip(layers, slopes, lams), start=1):
        T = cp.diag(lam)
        if a * b != 0.0:
            blocks[k - 1][k - 1] = blocks[k - 1][k - 1] - 2 * a * b * (W.T @ T @ W)
        blocks[k][k - 1] = (a + b) * (T @ W)
        blocks[k - 1][k] = (a + b) * (W.T @ T)
        blocks[k][k] = blocks[k][k] - 2 * T
    blocks[K - 1][K - 1] = blocks[K - 1][K - 1] + C.T @ C
    M = cp.bmat(blocks)
    prob = cp.Problem(cp.Minimize(rho), [0.5 * (M + M.T) << 0])
    if solver == "CLARABEL":
        prob.solve(solver=cp.CLARABEL)
    elif solver == "SCS":
        prob.solve(solver=cp.SCS, eps_abs=SCS_EPS, eps_rel=SCS_EPS, max_iters=200_000)
    else:
        raise ValueError(solver)
    if rho.value is None:
        raise RuntimeError(f"{solver}: {prob.status}")
    return float(np.sqrt(max(float(rho.value), 0.0)))


def reference_solver(sizes) -> str:
    return "CLARABEL" if sum(sizes[1:]) <= CLARABEL_MAX_NEURONS else "SCS"


# --------------------------------------------------------------------------- children


def child(spec: dict) -> dict:
    weights = network(spec["sizes"], spec["acts"], spec["seed"])
    acts = tuple(spec["acts"])
    if spec["what"] == "tool":
        from certificates.lipschitz import lipsdp_neuron

        times, bounds, res = [], [], None
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            res = lipsdp_neuron(weights, acts)
            times.append(time.perf_counter() - t0)
            bounds.append(float(res.bound).hex())
        from certificates.lipschitz import network_lipschitz

        d = spec["sizes"][0]
        t0 = time.perf_counter()
        network_lipschitz(weights, acts, -np.ones(d), np.ones(d))
        whole = time.perf_counter() - t0
        return {"times": times, "bounds": bounds, "bound": float(res.bound), "verified": bool(res.verified),
                "product": float(res.product), "method": res.method, "network_lipschitz_s": whole}
    solver = reference_solver(spec["sizes"])
    import cvxpy  # noqa: F401  - its import is not the solve's time

    t0 = time.perf_counter()
    value = reference_lipsdp(weights, acts, solver)
    return {"optimum": value, "solver": solver, "time": time.perf_counter() - t0}


def run_child(spec: dict, timeout: float) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.lipschitz", "--child", json.dumps(spec)]
    try:
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                              env={**os.environ, "PYTHONPATH": str(ROOT)})
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout:g} s"}
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["?"])[-1]
        return {"error": f"exit {proc.returncode}: {tail}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- main


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.lipschitz", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="two activation patterns per size (relu, mixed)")
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds allowed to one child (default 120)")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows to this file")
    ap.add_argument("--cache", type=Path, default=None,
                    help="keep the reference optima in this JSON file and reuse them (keyed by network and solver)")
    ap.add_argument("--only", default=None, help="comma-separated neuron counts to run (e.g. 13,256)")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        print(json.dumps(child(json.loads(args.child))))
        return 0

    cache = json.loads(args.cache.read_text()) if args.cache and args.cache.exists() else {}
    rows, misses = [], []
    header = (f"{'network':<18} {'acts':<8} {'bound':>12} {'ver':>3} {'time_s':>7} {'L_phi_s':>7} {'ref':>8} "
              f"{'optimum':>12} {'ref_s':>7} {'ratio':>9}  status")
    print(header)
    print("-" * len(header))
    for spec in cases(args.quick):
        if args.only and str(sum(spec["sizes"][1:])) not in args.only.split(","):
            continue
        tool = run_child({**spec, "what": "tool"}, args.timeout * REPEATS)
        key = json.dumps({**spec, "solver": reference_solver(spec["sizes"]), "scs_eps": SCS_EPS,
                          "scale": SCALE}, sort_keys=True)
        ref = cache.get(key)
        if ref is None:
            ref = run_child({**spec, "what": "reference"}, args.timeout)
            if "error" not in ref and args.cache:
                cache[key] = ref
                args.cache.parent.mkdir(parents=True, exist_ok=True)
                args.cache.write_text(json.dumps(cache, indent=1) + "\n")
        name = "[" + ",".join(map(str, spec["sizes"])) + "]"
        status, row = [], {**spec, "tool": tool, "reference": ref}
        if "error" in tool:
            status.append(f"tool {tool['error']}")
            t_med, bound, ver, whole = float("nan"), float("nan"), False, float("nan")
        else:
            t_med, bound, ver = float(np.median(tool["times"])), tool["bound"], tool["verified"]
            whole = tool.get("network_lipschitz_s", float("nan"))
            if t_med > TARGET_S:
                status.append(f"time {t_med:.2f} s > {TARGET_S:g} s")
            if len(set(tool["bounds"])) != 1:
                status.append("bounds differ between calls")
            if not ver:
                status.append("not verified")
        if "error" in ref:
            status.append(f"reference {ref['error']}")
            ratio, opt, ref_s, solver = float("nan"), float("nan"), float("nan"), reference_solver(spec["sizes"])
        else:
            opt, ref_s, solver = ref["optimum"], ref["time"], ref["solver"]
            ratio = bound / opt if opt > 0 else float("nan")
            if not ratio <= TARGET_RATIO:
                status.append(f"ratio {ratio:.4f} > {TARGET_RATIO}")
            if ratio < 1 - 1e-5:
                status.append(f"bound below the optimum ({ratio:.6f}): check the reference")
        row.update(median_s=t_med, ratio=ratio, status=status)
        rows.append(row)
        misses += [f"{name} {spec['pattern']}: {s}" for s in status]
        print(f"{name:<18} {spec['pattern']:<8} {bound:>12.6g} {'yes' if ver else 'no':>3} {t_med:>7.3f} "
              f"{whole:>7.2f} {solver:>8} {opt:>12.6g} {ref_s:>7.2f} {ratio:>9.6f}  "
              f"{'ok' if not status else '; '.join(status)}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    print()
    print(f"targets: median time <= {TARGET_S:g} s, bound / optimum <= {TARGET_RATIO}, the same bound every call")
    if misses:
        print(f"MISSED ({len(misses)}):")
        for m in misses:
            print(f"  {m}")
        return 1
    print("all targets met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
