"""The ``certify`` job: certificate, Monte Carlo, claims along trajectories, report."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from certificates.certificate import CertificateInputs, build_certificate
from controller.network import init_weights

from .build import CONTROLLERS, DesignFailure, Plan, make_plan, network_spec, nonlinear_lipschitz, run_seeds
from .config import Config, config_sha256
from .output import dumps, write_json


class CertifyFailure(RuntimeError):
    """A valid design that cannot be analysed (exit 1, with the reason)."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during the Monte Carlo runs; the message says what was saved."""


def run_cache(out: Path, cfg: Config, names: list[str]):
    """Where finished runs are kept until the job completes (resume after an interruption)."""
    import hashlib

    from .montecarlo import RunCache

    key = hashlib.sha256((config_sha256(cfg) + "|" + ",".join(names)).encode()).hexdigest()
    return RunCache(out / ".runs", key)


def certified_controller(cfg: Config) -> str:
    """The controller the certificate is about: deep, else shallow, else tube."""
    names = cfg.simulation.controllers
    for n in ("deep", "shallow", "tube"):
        if n in names:
            return n
    return names[0]


def assumption3_evidence(cfg: Config) -> dict:
    model = cfg.uncertainty.model
    if model.noise_bound > 0:
        return {
            "refuted": True,
            "reason": (
                f"h contains the noise omega_t on [-{model.noise_bound:g}, {model.noise_bound:g}]: at x = 0, "
                "eps_j(0) = h(0) - W*^T phi_j(0) is random and nonzero with positive probability for every W*, "
                "while |eps_j(0)| <= beta |0|^2 = 0 is required"
            ),
        }
    if model.kind == "wing_rock_paper" and model.amplitude != 0:
        return {
            "refuted": True,
            "reason": "h switches with v_t between amplitude and 0 at the same state, so no fixed W* makes "
                      "eps_j(0) = 0 on both phases",
        }
    return {"refuted": False, "reason": "h is a function of the state: a quadratic bound on eps_j is possible but not proven"}


def initial_network(cfg: Config, name: str):
    if name == "tube":
        return None
    layers, acts = network_spec(cfg, name)
    seeds = run_seeds(cfg.seed, 0)
    rng = np.random.default_rng([seeds["network"], CONTROLLERS.index(name)])
    return init_weights(layers, rng), tuple(acts), f"the initial {name} network of run 0 (layers {layers})"


def certificate_for(cfg: Config, plan: Plan, beta: dict | None = None, updates: dict | None = None) -> tuple[dict, dict]:
    name = certified_controller(cfg)
    dz = plan.dz
    inp = CertificateInputs(
        name=cfg.name,
        config_sha256=config_sha256(cfg),
        controller=name,
        A=dz.A, B=dz.B, Q=dz.Q, R=dz.R, N=dz.N, u_max=dz.u_max, x_min=dz.x_min, x_max=dz.x_max,
        theta=dz.theta, W_bar=dz.W_bar,
        ingredients=plan.ingredients,
        h_bound=plan.h_bound,
        state_names=dz.states, input_names=dz.inputs,
        network=initial_network(cfg, name),
        assumption3_evidence=assumption3_evidence(cfg),
        beta_empirical=beta,
        empirical_updates=updates or {},
        notes=list(plan.governor_notes.values()),
        prior=dz.prior if dz.nonlinear else None,
        lipschitz=nonlinear_lipschitz(dz) if dz.nonlinear else None,
    )
    return build_certificate(inp)


def verdict_table(cert: dict) -> str:
    """A plain-text table of the verdicts (for the terminal)."""
    rows = [("condition", "verdict", "lhs", "rhs", "margin")]

    def fmt(v):
        return "—" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))

    for name, c in cert["conditions"].items():
        rows.append((name, c["verdict"], fmt(c.get("lhs")), fmt(c.get("rhs")), fmt(c.get("margin"))))
        for sub, s in c.get("sub_conditions", {}).items():
            rows.append((f"  {sub}", s["verdict"], fmt(s.get("lhs")), fmt(s.get("rhs")), fmt(s.get("margin"))))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    lines = ["  ".join(r[i].ljust(widths[i]) for i in range(5)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def choices(cfg: Config, plan: Plan) -> list[str]:
    """The values this design uses where the paper is silent (stated in every report)."""
    dz, n = plan.dz, cfg.network
    model = cfg.uncertainty.model
    std = model.noise_std if model.noise_std is not None else model.noise_bound / 3
    return [
        f"MPC horizon N = {dz.N}; governor horizon N_g = {dz.N_gov} (x^r_N = 0 needs it; the terminal cost is taken about x^r_(t+N) while the reference moves, and Proposition 1 and Theorem 1 are analysed from t = N_g on)",
        f"Q = {np.round(dz.Q, 6).tolist()}, R = {np.round(dz.R, 6).tolist()} for the MPC and the governor"
        + ("" if (np.array_equal(dz.Q, dz.Q_gov) and np.array_equal(dz.R, dz.R_gov)) else " (governor: its own Q, R)"),
        ("terminal ingredients: DARE on the linearisation at 0 with the stage weight Q + lambda_min(Q) I; alpha the largest "
         "level where the nonlinear decrease is proven by interval arithmetic" if dz.nonlinear else
         f"terminal ingredients: {cfg.mpc.terminal}" + (" with Q_f = (1 + 1e-6) P_DARE so that the decrease holds strictly" if cfg.mpc.terminal == "dare" else "")),
        f"theta = {dz.theta:g}, W_bar_i = {dz.W_bar.tolist()}, K_0 = 0",
        f"buffer p_max = {n.buffer.p_max}, p0 = {n.buffer.p0}, selection {n.buffer.selection} on the {n.buffer.svd_on} vector",
        f"retraining every {n.retrain_every} steps, {n.trainer} trainer, weights applied {n.training_delay} steps later; {n.epochs} epochs of {('mini-batches of ' + str(n.batch_size)) if n.batch_size else ('the full batch of p0 = ' + str(n.buffer.p0))}, lr {n.lr:g}, momentum {n.momentum:g}; labels: {n.labels}",
        f"shallow network: layers {n.shallow_layers}, activations {n.shallow_activations}",
        f"noise: truncated normal on [-{model.noise_bound:g}, {model.noise_bound:g}] with deviation {std:g}",
        f"run length {cfg.simulation.steps} steps, {cfg.monte_carlo.runs} Monte Carlo runs (unless --runs), seed {cfg.seed}",
        ("tightening: a Lipschitz-based ellipsoidal tube (contraction of the error map in the P-norm over X x U')"
         if dz.nonlinear and cfg.mpc.tightening == "rpi" else
         f"tightening: {cfg.mpc.tightening if isinstance(cfg.mpc.tightening, str) else 'explicit margins'} with the {cfg.mpc.disturbance_set} disturbance set W'"),
        "governor state constraints on x^r_1 .. x^r_(N-1) (x^r_0 = x_0 is given)",
    ]


def run_certify(cfg: Config, text: str, out: Path, runs=None, workers=None, scheduler=None,
                as_json=False, quiet=False) -> int:
    from .claims import check_claims, defects
    from .cli import Failure, _progress, expected_trainings
    from .montecarlo import WorkerDied, make_executor
    from .observed import empirical_beta, ultimate_bounds, witnesses
    from .output import write_npz, write_text
    from .report import render
    from .simulate import run_simulation

    t0 = time.perf_counter()
    try:
        plan = make_plan(cfg)
    except DesignFailure as exc:
        raise Failure(str(exc)) from None
    cert0, timings0 = certificate_for(cfg, plan)
    t_cert = time.perf_counter() - t0
    names = list(cfg.simulation.controllers)
    n_runs = runs or cfg.monte_carlo.runs
    executor = make_executor(workers) if scheduler is None else _dask_executor(scheduler)
    cache = run_cache(out, cfg, names)
    try:
        with _progress(quiet, n_runs * len(names), "Monte Carlo runs", expected_trainings(cfg, names, n_runs)) as tick:
            sim = run_simulation(cfg, text, plan, names, n_runs, executor, on_done=tick, cache=cache)
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted: {cache.count()} finished runs are saved in {cache.folder}; "
                          "rerun the same command to resume") from None
    except WorkerDied as exc:
        raise RuntimeError(f"{exc}; {cache.count()} runs are saved in {cache.folder}: rerun the same command to resume") from None
    finally:
        if hasattr(executor, "close"):
            executor.close()
    t_sim = time.perf_counter()
    claims = check_claims(plan, cert0, sim.arrays)
    ctrl = cert0["controller"]
    arr = sim.arrays.get(ctrl)
    beta = updates = ub = None
    if arr is not None:
        c_hat = cert0["constants"]["c3_hat"]["details"].get("c_hat_sound", cert0["constants"]["c"]["sound"])
        beta = empirical_beta(plan, ctrl, arr, c_hat) if ctrl != "tube" else None
        updates = witnesses(plan, ctrl, arr, cert0["constants"]["c"]["sound"])
    cert, timings = certificate_for(cfg, plan, beta=beta, updates=updates)
    if arr is not None:
        ub = ultimate_bounds(plan, ctrl, arr, cert)
    bad = defects(claims)
    breached = cert.get("tripwire", {}).get("breaches", {})
    diverged = {n: c["diverged_runs"] for n, c in sim.summary["controllers"].items() if c["diverged_runs"]}
    cert["simulation"] = {
        "runs": n_runs,
        "controllers": names,
        "claims": {k: c.to_dict() for k, c in claims.items()},
        "defects": bad,
        "diverged_runs": diverged,
        "observed": {"ultimate_bounds": ub, "beta": beta},
    }
    cert["choices"] = choices(cfg, plan)
    t_claims = time.perf_counter()

    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "config.yaml", text)
    write_json(out / "certificate.json", cert)
    write_json(out / "simulation.json", sim.summary)
    flat = {f"{name}/{k}": v for name, arrs in sim.arrays.items() for k, v in arrs.items()}
    write_npz(out / "trajectories.npz", flat)
    run_info = dict(sim.run_info)
    run_info["timings"] = {
        **sim.run_info["timings"],
        "certificate_s": t_cert,
        "monte_carlo_s": sim.run_info["timings"]["total_s"],
        "claims_s": t_claims - t_sim,
        "certificate": timings,
    }
    run_info["choices"] = cert["choices"]
    write_json(out / "run.json", run_info)
    render(out)
    run_info["timings"]["total_s"] = time.perf_counter() - t0
    write_json(out / "run.json", run_info)
    cache.clear()

    if as_json:
        sys.stdout.write(dumps(cert))
    if not quiet or bad or diverged or breached:
        lines = []
        if breached:
            lines.append("DEFECT: sound sides beaten by their own witnesses (tripwire; nothing that uses them is "
                         "certified): " + "; ".join(
                             f"{n} sound {b['sound']:.6g} {'<' if b['role'] == 'upper' else '>'} empirical {b['empirical']:.6g}"
                             + (f" at x = {b['witness']['x']}" if "witness" in b else "") for n, b in breached.items()))
        if diverged:
            lines.append("DIVERGED: the closed loop left every bound in " + "; ".join(
                f"{n} runs {runs_}" for n, runs_ in diverged.items()) + " (those runs stop there)")
        if bad:
            lines.append("DEFECT: certified claims violated in simulation: " + ", ".join(
                f"{n} ({claims[n].certified_violated} of {claims[n].certified_steps} certified steps, worst slack "
                f"{claims[n].min_slack:.3g} at {claims[n].worst})" for n in bad))
        if not quiet:
            lines.append(verdict_table(cert))
            if not cert["sets"]["tightening"]["feasible"]:
                lines.append(f"tightening: infeasible: {cert['sets']['tightening']['reason']}")
            unc = [n for n, c in claims.items() if c.violated > c.certified_violated]
            lines.append(f"claims: {sum(c.checked for c in claims.values())} checks of {len(claims)} claims; "
                         f"defects: {len(bad)}; uncertified claims violated: {', '.join(unc) or 'none'}")
            lines.append(f"results and report in {out}/ (report.html)")
        sys.stderr.write("\n".join(lines) + "\n")
    return 0 if (cert["all_certified"] and not bad and not diverged and not breached) else 1


def _dask_executor(address: str):
    from .montecarlo import DaskExecutor

    return DaskExecutor(address)
