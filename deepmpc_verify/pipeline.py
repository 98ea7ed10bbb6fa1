"""The one pass of ``certify``: load → design → prove → simulate → judge → report.

Each stage is a function of the previous stages' artefacts (docs/ARCHITECTURE.md):

========== ================================================ ==========================================
stage      artefact                                          saved as
========== ================================================ ==========================================
load       :class:`~deepmpc_verify.config.Config`            ``config.yaml`` (the text it was read from)
design     :class:`~deepmpc_verify.build.Plan`               rebuilt from the config (a pure function)
prove      :class:`Certificate` without simulation,          ``.runs/<key>.proof.json`` while a job runs
           holding the :class:`~certificates.certificate.Proof`
simulate   :class:`~deepmpc_verify.simulation.SimulationResult` ``simulation.json``, ``trajectories.npz``
judge      :class:`Certificate`                              ``certificate.json``
report     the files of the results folder                   ``report.html``, ``report.md``, figures
========== ================================================ ==========================================

The expensive proofs (SDPs, exact checks, LipSDP, IBP) run once, in
``prove``; ``judge`` only moves empirical sides with the simulated evidence
and decides the verdicts again from the stored constants. Progress goes to
a :class:`Reporter` passed in by the caller; nothing here prints.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from certificates.certificate import CertificateInputs, Proof
from certificates.certificate import judge as judge_proof
from certificates.certificate import prove as prove_inputs
from certificates.constants import Constant
from controller.network import init_weights

from .build import DesignFailure, Plan, make_plan, network_spec, network_stream, run_seeds
from .config import (
    Config,
    ConfigError,
    check_controllers,
    check_runs,
    check_workers,
    config_sha256,
    config_text,
    load_config_source,
)
from .output import (
    RESULT_FILES,
    begin_generation,
    check_out_folder,
    dumps,
    write_json,
    write_manifest,
    write_npz,
    write_text,
)

# For the CLI, which talks to the stages only (tests/test_architecture.py): the output folder's checks, SIGTERM and
# DEEPMPC_FIGURES.
from .montecarlo import sigterm_as_interrupt  # noqa: E402,F401
from .output import WRITES, check_writable, figures_wanted, os_reason  # noqa: E402,F401

__all__ = [
    "Certificate",
    "DesignFailure",
    "Interrupted",
    "Reporter",
    "certify",
    "design",
    "judge",
    "load",
    "prove",
    "report",
    "simulate",
    "write_simulation",
]


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during the Monte Carlo runs; the message says what was saved."""


class Reporter:
    """Receives the progress of the long stages. This one says nothing; the CLI passes a progress bar.

    :meth:`runs` is a context manager yielding ``tick(task, trajectory)``,
    called once per finished run.
    """

    @contextmanager
    def runs(self, label: str, total: int, trainings: int = 0) -> Iterator[Callable[..., None]]:
        yield lambda *_: None

    def note(self, text: str) -> None:
        """A one-line remark on the job (e.g. that it resumes from saved runs); this one says nothing."""


# --------------------------------------------------------------------------- artefacts


@dataclass
class Certificate:
    """A judged certificate (``certificate.json`` as :attr:`data`), with the artefacts it came from.

    Attributes
    ----------
    data : dict
        The certificate exactly as written to ``certificate.json``.
    proof : certificates.certificate.Proof
        The sound sides it was judged from (re-judge with :func:`judge`).
    plan : Plan or None
        The design (None for a certificate read back from a folder).
    simulation : SimulationResult or None
        The Monte Carlo evidence, or None for :func:`prove` alone.
    claims : dict
        The claims along trajectories (``Claim`` objects), empty without simulation.
    out : Path or None
        The results folder, once written.
    """

    data: dict
    proof: Proof | None = None
    plan: Plan | None = field(default=None, repr=False)
    simulation: Any = field(default=None, repr=False)
    claims: dict = field(default_factory=dict, repr=False)
    timings: dict = field(default_factory=dict, repr=False)
    out: Path | None = None

    @property
    def verdicts(self) -> dict[str, str]:
        """``{condition: "certified" | "inconclusive" | "refuted"}``."""
        return dict(self.data["verdicts"])

    @property
    def conditions(self) -> dict[str, dict]:
        return self.data["conditions"]

    @property
    def constants(self) -> dict[str, Constant]:
        """Every constant as a :class:`~certificates.constants.Constant` (``.sound``, ``.empirical``, ...)."""
        return {k: Constant(c["sound"], c["empirical"], c["paper"], c["method"], c["role"], c.get("details", {}))
                for k, c in self.data["constants"].items()}

    @property
    def all_certified(self) -> bool:
        return bool(self.data["all_certified"])

    @property
    def defects(self) -> list[str]:
        """Certified claims that a simulated trajectory violates."""
        return list(self.data.get("simulation", {}).get("defects", []))

    @property
    def breaches(self) -> dict:
        """Sound sides beaten by their own witnesses (the tripwire)."""
        return dict(self.data.get("tripwire", {}).get("breaches", {}))

    @property
    def diverged(self) -> dict[str, list[int]]:
        return dict(self.data.get("simulation", {}).get("diverged_runs", {}))

    @property
    def requirement(self) -> dict:
        """What exit 0 requires and whether it is met (``certificate.json``'s ``require``; default ``safety``).

        See :func:`deepmpc_verify.requirements.evaluate`: ``{"spec", "conditions",
        "status", "also", "notes", "satisfied", "unmet"}``.
        """
        from .requirements import evaluate

        # Recomputed from the verdicts (a stored flag, e.g. of a certificate read back from disk, is not believed).
        saved = self.data.get("require")
        spec = saved.get("spec", "safety") if isinstance(saved, dict) else "safety"
        return evaluate(self.data, spec)

    @property
    def exit_code(self) -> int:
        """What ``certify`` exits with: 0 the required conditions certified, no defect, no divergence, no breach; else 1.

        The requirement is the one the certificate was judged with
        (``require=`` of :func:`certify` and :func:`judge`, default ``safety``);
        ``require="all"`` asks for every condition of the paper.
        """
        return 0 if self.requirement["satisfied"] else 1

    def to_json(self) -> str:
        """``certificate.json`` (deterministic: sorted keys, non-finite numbers as null)."""
        return dumps(self.data)

    @classmethod
    def load(cls, directory: str | Path) -> Certificate:
        """The certificate of a results folder (``certificate.json``)."""
        path = Path(directory) / "certificate.json"
        return cls(data=json.loads(path.read_text()), out=Path(directory))


# --------------------------------------------------------------------------- stages


def load(source: str | Path | dict | Config) -> Config:
    """Stage ``load``: a validated :class:`~deepmpc_verify.config.Config`.

    Parameters
    ----------
    source : path, dict or Config
        A YAML file, a mapping with the same sections (a ``control.StateSpace``
        in discrete time may stand for the linear prior: ``system: {plant: ss,
        states: [...], inputs: [...]}``), or an already validated config.

    Raises
    ------
    ConfigError
        One line naming what is wrong.
    """
    return load_config_source(source)[0]


def design(config: Config | str | Path | dict, controllers: list[str] | None = None, *, text: str | None = None) -> Plan:
    """Stage ``design``: the prior, each controller's ingredients and sets, the governors' plans.

    Parameters
    ----------
    config : Config, path or dict
        The validated config (or anything :func:`load` accepts).
    controllers : list of str, optional
        A subset of ``tube``, ``shallow``, ``deep`` (default ``simulation.controllers``).
    text : str, optional
        The YAML text the config was read from (written as ``config.yaml``);
        default: the config's own YAML.

    Returns
    -------
    Plan
        ``plan.prior`` (a :class:`certificates.priors.Prior`), ``plan.ingredients``,
        ``plan.references``, ``plan.governor_sets``, ``plan.h_bound``.

    Raises
    ------
    DesignFailure
        A valid config without a design (an empty ``U'``, an infeasible governor, ...).
    """
    controllers = check_controllers(controllers)
    if not isinstance(config, Config):
        config, text = load_config_source(config)
    plan = make_plan(config, controllers)
    plan.text = text if text is not None else config_text(config)
    return plan


def prove(plan: Plan) -> Certificate:
    """Stage ``prove``: every sound side, judged without simulated evidence.

    Parameters
    ----------
    plan : Plan
        From :func:`design`.

    Returns
    -------
    Certificate
        Verdicts and constants from the proofs and the tool's own sampling
        (no ``simulation`` section). ``.proof`` holds the
        :class:`~certificates.certificate.Proof`; :func:`judge` re-judges it
        with the evidence of a simulation without proving anything again.
    """
    proof = prove_inputs(certificate_inputs(plan))
    return _judged(plan, proof)


def simulate(plan: Plan, runs: int | None = None, *, controllers: list[str] | None = None, workers: int | None = None,
             scheduler: str | None = None, reporter: Reporter | None = None, resume: str | Path | None = None,
             label: str = "Monte Carlo runs"):
    """Stage ``simulate``: the Monte Carlo runs of the closed loop.

    Parameters
    ----------
    plan : Plan
        From :func:`design`.
    runs : int, optional
        Runs per controller (default ``monte_carlo.runs``).
    controllers : list of str, optional
        Which of the plan's controllers to run (default: all).
    workers, scheduler
        Local worker processes (default: the cores), or a Dask scheduler address.
    reporter : Reporter, optional
        Receives a tick per finished run (default: silent).
    resume : path, optional
        A results folder: finished runs are kept in ``resume/.runs`` and an
        interrupted call resumes from them.

    Returns
    -------
    SimulationResult
        ``.arrays`` (per controller, every run's ``x``, ``u``, ``u_a``, ``h``, ``V``, ...),
        ``.summary`` (``simulation.json``), ``.run_info`` (timings, training events).

    Raises
    ------
    Interrupted
        Ctrl-C; the message says how many runs are saved.
    """
    from .montecarlo import ClusterLost, WorkerDied, dask_stall_limit, make_executor
    from .simulation import run_simulation

    names = check_controllers(controllers) or list(plan.ingredients)
    missing = [n for n in names if n not in plan.ingredients]
    if missing:
        raise ConfigError(f"controllers: {missing!r} not designed in this plan (it has {', '.join(plan.ingredients)})")
    check_runs(plan.cfg, runs)
    check_workers(workers)
    n_runs = runs or plan.cfg.monte_carlo.runs
    if not plan.text:  # a plan made without the design stage: the workers rebuild it from the config's YAML
        plan.text = config_text(plan.cfg)
    reporter = reporter or Reporter()
    cache = run_cache(Path(resume), plan.cfg, names, reporter) if resume is not None else None
    if scheduler is None:
        executor = make_executor(workers)
    else:  # every wait on the cluster bounded and noted (montecarlo.DaskExecutor)
        executor = _dask_executor(scheduler)
        executor.note = reporter.note
        if executor.stall_s is None:
            executor.stall_s = dask_stall_limit(plan.cfg)

    def saved() -> str:
        if cache is None:
            return "no runs are saved (no results folder to resume from)"
        return f"{cache.count()} finished runs are saved in {cache.folder}; rerun the same command to resume"

    try:
        with sigterm_as_interrupt():  # SIGTERM is handled like Ctrl-C: finished runs saved, workers stopped
            if hasattr(executor, "connect"):  # a Dask scheduler: a bad address fails here, before any progress
                executor.connect()
            total = n_runs * len(names)
            kept = cache.saved(names, n_runs) if cache is not None else 0  # each saved run checked (and noted) now
            if kept:
                reporter.note(f"resuming: {kept} of {total} runs are saved in {cache.folder}")
            if kept < total and hasattr(executor, "wait_for_workers"):  # no Dask worker yet: a bounded, noted wait
                executor.wait_for_workers()
            with reporter.runs(label, total, expected_trainings(plan.cfg, names, n_runs)) as tick:
                return run_simulation(plan.cfg, plan.text, plan, names, n_runs, executor, on_done=tick, cache=cache)
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted: {saved()}") from None
    except WorkerDied as exc:
        raise RuntimeError(f"{exc}; {saved()}") from None
    except ClusterLost as exc:  # the cluster stopped mid-run: exit 1 from the CLI, one line naming what is saved
        raise ClusterLost(f"{exc}; {saved()}") from None
    finally:
        if hasattr(executor, "close"):
            executor.close()


def judge(plan: Plan, proved: Certificate, simulation=None, *, confidence: float = 0.99,
          require: str = "safety") -> Certificate:
    """Stage ``judge``: the claims along the trajectories, the evidence on the empirical sides, the verdicts.

    Parameters
    ----------
    plan : Plan
        From :func:`design`.
    proved : Certificate
        From :func:`prove`; its sound sides are used as they are, never recomputed.
    simulation : SimulationResult, optional
        From :func:`simulate` (or ``SimulationResult.load(folder)``); None
        judges the proof alone.
    confidence : float
        ``1 - delta`` of the Clopper-Pearson bounds on the claims that are
        not proven (``simulation.claims.<name>.statistical``), in (0, 1).
    require : str
        What exit 0 requires (``safety``, ``all`` or condition names, comma
        separated; :mod:`deepmpc_verify.requirements`), recorded as ``require``.

    Returns
    -------
    Certificate
        With ``simulation`` (claims, defects, diverged runs, observed bounds,
        statistical bounds), the verdicts decided again with the simulated
        witnesses, and ``require``.

    Raises
    ------
    ConfigError
        ``confidence`` outside (0, 1), or an unknown name in ``require``.
    """
    from .claims import CLAIM_RTOL, check_claims, defects, direct_entries, verdict_statistics
    from .observed import empirical_beta, ultimate_bounds, witnesses
    from .safety import leaving_X, run_transients

    confidence, require = check_confidence(confidence), check_require(require)
    if proved.proof is None:
        raise ValueError("judge needs the proof of prove(plan) (a certificate read back from a folder has none)")
    if simulation is None:
        return _judged(plan, proved.proof, require)
    t0 = time.perf_counter()
    cert0 = proved.data
    transients = run_transients(plan, cert0, simulation.runs, simulation.arrays)
    entries = direct_entries(plan, cert0, simulation.arrays)
    claims = check_claims(plan, cert0, simulation.arrays, transients, entries)
    ctrl = cert0["controller"]
    arr = simulation.arrays.get(ctrl)
    beta = updates = ub = None
    if arr is not None:
        c_hat = cert0["constants"]["c3_hat"]["details"].get("c_hat_sound", cert0["constants"]["c"]["sound"])
        beta = empirical_beta(plan, ctrl, arr, c_hat) if ctrl != "tube" else None
        updates = witnesses(plan, ctrl, arr, cert0["constants"]["c"]["sound"])
    data = judge_proof(proved.proof, beta, updates)
    if arr is not None:
        ub = ultimate_bounds(plan, ctrl, arr, data)
    diverged = {n: c["diverged_runs"] for n, c in simulation.summary["controllers"].items() if c["diverged_runs"]}
    data["simulation"] = {
        "runs": simulation.runs,
        "controllers": list(simulation.arrays),
        "claims": {k: c.to_dict(confidence, ctrl) for k, c in claims.items()},
        "defects": defects(claims),
        "diverged_runs": diverged,
        "observed": {"ultimate_bounds": ub, "beta": beta},
        "statistics": statistics_header(confidence),
        "verdict_statistics": verdict_statistics(data, claims, confidence),
        "direct_invariance": entries,
    }
    dz = plan.dz
    leaving = leaving_X(arr, dz.x_min, dz.x_max, dz.states, CLAIM_RTOL * max(1.0, float(np.abs(dz.x_max).max())))
    _safety(plan, data, transients, require, leaving)
    return Certificate(data=data, proof=proved.proof, plan=plan, simulation=simulation, claims=claims,
                       timings={**proved.timings, "judge_s": time.perf_counter() - t0})


def _safety(plan: Plan, data: dict, transients, require: str, leaving: list[dict]) -> None:
    """The transient condition, the sets each run's governor used, the requirement and the guarantee (into ``data``)."""
    from .safety import governor_uses, guarantee

    cond = transients.condition(data["conditions"]["direct_invariance"]["verdict"], leaving)
    data["conditions"]["transient"] = cond
    data["verdicts"]["transient"] = cond["verdict"]
    data["transient"] = transients.to_dict()
    data["sets"]["governor_uses"], data["sets"]["governor_uses_per_run"] = governor_uses(plan, data, transients)
    data["choices"] = choices(plan)
    data["require"] = evaluate_requirement(data, require)
    data["guarantee"] = guarantee(data, transients)


def write_simulation(plan: Plan, result, out: str | Path) -> Path:
    """``simulate``'s own results folder: ``simulation.json``, ``trajectories.npz``, ``run.json``, figures.

    The finished runs kept for resuming (``out/.runs``) are removed once the files are written.
    """
    from .simulation import write_simulation as write

    out = Path(out)
    write(result, out)
    run_cache(out, plan.cfg, list(result.arrays)).clear()
    return out


def report(cert: Certificate, out: str | Path, *, text: str | None = None, run_info: dict | None = None) -> Path:
    """Stage ``report``: write the results folder and render ``report.html`` and ``report.md`` from it.

    Writes ``config.yaml``, ``certificate.json``, and with a simulation
    ``simulation.json``, ``trajectories.npz``, ``run.json``; the report is
    rendered from those files only (``deepmpc-verify report DIR`` runs the
    same rendering). A certificate of :func:`prove` alone gets a report
    without the simulation's sections.
    """
    from .reporting import render

    out = Path(out)
    check_out_folder(out, "out", RESULT_FILES)
    plan, sim = cert.plan, cert.simulation
    begin_generation(out)
    write_text(out / "config.yaml", text if text is not None else plan.text)
    write_json(out / "certificate.json", cert.data)
    if sim is not None:
        summary = sim.summary
        if "transient" in cert.data:  # the runs the proof covers from t = 0, and those it does not, by name
            t = cert.data["transient"]
            summary = {**summary, "transient": {
                "controller": t["controller"], "proven_runs": t["proven_runs"], "unproven_runs": t["unproven_runs"],
                "governor_fallback_runs": t["governor_fallback_runs"],
                "unproven": [{"run": r["run"], "why": r.get("failure_text")} for r in t["runs"] if not r["proven"]]}}
        write_json(out / "simulation.json", summary)
        flat = {f"{name}/{k}": v for name, arrs in sim.arrays.items() for k, v in arrs.items()}
        write_npz(out / "trajectories.npz", flat)
    info = dict(run_info if run_info is not None else (sim.run_info if sim is not None else {}))
    if info:
        write_json(out / "run.json", info)
    render(out)
    write_manifest(out, command="certify", config_sha256=cert.data.get("config_sha256"))
    cert.out = out
    return out


def certify(config: str | Path | dict | Config, runs: int | None = None, out: str | Path | None = None, *,
            workers: int | None = None, scheduler: str | None = None, reporter: Reporter | None = None,
            text: str | None = None, confidence: float = 0.99, require: str = "safety") -> Certificate:
    """The whole pass: load, design, prove, simulate, judge and (with ``out``) report.

    Parameters
    ----------
    config : path, dict or Config
        The design (see :func:`load`).
    runs : int, optional
        Monte Carlo runs per controller (default ``monte_carlo.runs``).
    out : path, optional
        Results folder: ``certificate.json``, ``simulation.json``,
        ``trajectories.npz``, ``run.json``, ``config.yaml``, the figures and
        ``report.html``. Finished runs are kept in ``out/.runs`` until the
        job completes, so an interrupted call resumes. Without ``out``
        nothing is written.
    workers, scheduler
        Local worker processes (default: the cores), or a Dask scheduler address.
    reporter : Reporter, optional
        Receives progress (default: silent).
    text : str, optional
        With a ``Config``: the YAML text it was read from (written as ``config.yaml``).
    confidence : float
        Of the statistical bounds on what is not proven (see :func:`judge`), in (0, 1).
    require : str
        What ``.exit_code`` 0 requires: ``safety`` (default), ``all`` or
        condition names, comma separated (see :func:`judge`).

    Returns
    -------
    Certificate
        ``.verdicts``, ``.constants``, ``.exit_code``, ``.requirement``, ``.data`` (``certificate.json``).

    Raises
    ------
    ConfigError
        Bad input (the config, ``runs``, ``confidence``, ``require``, with ``out`` a ``DEEPMPC_FIGURES`` other
        than 0 or 1), before any work.

    Examples
    --------
    >>> cert = certify("deepmpc_verify/examples/wing-rock-small.yaml", runs=2)  # doctest: +SKIP
    >>> cert.verdicts["proposition1"]  # doctest: +SKIP
    'certified'
    """
    t0 = time.perf_counter()
    confidence, require = check_confidence(confidence), check_require(require)
    check_workers(workers)
    cfg, canonical = load_config_source(config)
    check_runs(cfg, runs)
    if out is not None:  # refused before any work, as the CLI's --out (and a bad DEEPMPC_FIGURES)
        figures_wanted()
        check_out_folder(Path(out), "out", RESULT_FILES)
    text = text if (text is not None and isinstance(config, Config)) else canonical
    t_load = time.perf_counter()
    names = list(cfg.simulation.controllers)
    cache = run_cache(Path(out), cfg, names) if out is not None else None
    with _interruptible("during the design or the proof", cache, out):
        plan = design(cfg, text=text)
        t_design = time.perf_counter()
        proved, resumed = _prove_or_resume(plan, cache, reporter)
    t_prove = time.perf_counter()
    sim = simulate(plan, runs, workers=workers, scheduler=scheduler, reporter=reporter, resume=out)
    t_sim = time.perf_counter()
    with _interruptible("while judging", cache, out):
        cert = judge(plan, proved, sim, confidence=confidence, require=require)
    t_judge = time.perf_counter()
    run_info = dict(sim.run_info)
    run_info["timings"] = {
        **sim.run_info["timings"],
        "certificate_s": t_prove - t_load,
        "monte_carlo_s": sim.run_info["timings"]["total_s"],
        "claims_s": t_judge - t_sim,
        "certificate": proved.timings,
        "stages": {"load_s": t_load - t0, "design_s": t_design - t_load, "prove_s": t_prove - t_design,
                   "simulate_s": t_sim - t_prove, "judge_s": t_judge - t_sim},
        "proof_passes": 0 if resumed else 1,
    }
    run_info["choices"] = cert.data["choices"]
    cert.timings = run_info["timings"]
    if out is not None:
        with _interruptible("while writing the results", cache, out):
            report(cert, out, text=text, run_info=run_info)
            run_info["timings"]["stages"]["report_s"] = time.perf_counter() - t_judge
            run_info["timings"]["total_s"] = time.perf_counter() - t0
            write_json(Path(out) / "run.json", run_info)
            write_manifest(out, command="certify", config_sha256=cert.data.get("config_sha256"))  # run.json changed
        cache.clear()
    return cert


@contextmanager
def _interruptible(stage: str, cache, out):
    """Ctrl-C (or SIGTERM, which the CLI turns into it) in a stage: :class:`Interrupted` with one line saying
    where it stopped, what is saved and that a rerun resumes; a results folder being written is left without
    ``manifest.json``, so it cannot pass for a finished job (``report DIR`` refuses it)."""
    try:
        yield
    except Interrupted:
        raise
    except KeyboardInterrupt:
        if cache is None:
            saved = "nothing is saved (no results folder)"
        else:
            saved = f"{cache.count()} finished runs are saved in {cache.folder}"
        folder = (f"; {out} holds no finished results (no manifest.json)" if stage == "while writing the results"
                  else "")
        raise Interrupted(f"interrupted {stage}: {saved}{folder}; rerun the same command to resume") from None


# --------------------------------------------------------------------------- helpers of the stages


def check_confidence(confidence: float) -> float:
    """The confidence of the statistical bounds, in (0, 1); else a one-line ``ConfigError`` naming ``--confidence``."""
    from .statistics import check_confidence as check

    try:
        return check(confidence, "--confidence")
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def check_require(spec: str | None) -> str:
    """``--require`` checked and canonical (:func:`deepmpc_verify.requirements.parse`); ``ConfigError`` if unknown."""
    from .requirements import parse

    return parse(spec)


def evaluate_requirement(data: dict, spec: str) -> dict:
    """``require`` of ``certificate.json``: the requirement ``spec`` judged on ``data``."""
    from .requirements import evaluate

    return evaluate(data, spec)


def statistics_header(confidence: float) -> dict:
    """``simulation.statistics``: the confidence of the bounds and what they mean."""
    return {
        "confidence": confidence,
        "method": "exact one-sided Clopper-Pearson upper bound on the per-run violation probability "
                  "(P(Binomial(n, p) <= k) = 1 - confidence), rounded up and checked in directed-rounding arithmetic",
        "applies_to": "claims not proven at every step they are checked at (uncertified premises or steps), "
                      "over the independent Monte Carlo runs; a statement about the sampled distribution of "
                      "initial states and noise, not a worst case",
    }


def _judged(plan: Plan, proof: Proof, require: str = "safety") -> Certificate:
    from .safety import run_transients

    data = judge_proof(proof)
    _safety(plan, data, run_transients(plan, data, None), require, [])
    return Certificate(data=data, proof=proof, plan=plan, timings=dict(proof.timings))


def _prove_or_resume(plan: Plan, cache, reporter: Reporter | None = None) -> tuple[Certificate, bool]:
    """The proof of an interrupted job with the same config when it is saved and passes every check, else a new one
    (saved).

    The saved proof is used only if its envelope names this job (the
    config's hash, the controllers and the code fingerprint, each compared
    on its own), its checksum matches its content, its header names this
    config and certified controller, and it reads back as a proof
    (:meth:`~deepmpc_verify.montecarlo.RunCache.get_proof`); anything else gets
    one notice line through ``reporter``, is deleted, and the proof is
    computed again. No saved file can make this fail or hang.
    """
    reporter = reporter or Reporter()
    if cache is not None:
        cache.note = reporter.note
        payload = cache.get_proof({"config_sha256": config_sha256(plan.cfg), "controller": certified_controller(plan.cfg)})
        if payload is not None:
            try:
                proved = _judged(plan, Proof.from_dict(payload))
            except Exception as exc:  # noqa: BLE001 - a payload this code cannot judge: prove again
                cache.reject_proof(f"not a proof this code reads: {type(exc).__name__}")
            else:
                reporter.note(f"resuming: the proof saved in {cache.folder} is used (not proved again)")
                return proved, True
    proved = prove(plan)
    if cache is not None:
        cache.put_proof(proved.proof.to_dict())
    return proved, False


def run_cache(out: Path, cfg: Config, names: list[str], reporter: Reporter | None = None):
    """Where finished runs (and the proof) are kept until the job completes (resume after an interruption).

    ``out/.runs``, keyed by the config's hash, the controllers and the code
    fingerprint; every saved entry is checked against them, its checksums
    and the config's shapes before reuse (:class:`~deepmpc_verify.montecarlo.RunCache`).

    Raises
    ------
    ConfigError
        ``out/.runs`` exists but is not a folder, cannot be listed or cannot be written (one line naming it).
    """
    from .montecarlo import CacheIdentity, RunCache, RunShape, check_cache_folder

    identity = CacheIdentity(config_sha256(cfg), tuple(names), code_fingerprint())
    folder = Path(out) / ".runs"
    check_cache_folder(folder)
    return RunCache(folder, identity.key, identity=identity, shape=RunShape.of(cfg, names),
                    note=reporter.note if reporter is not None else None)


def code_fingerprint() -> str:
    """A hash of the source of the three packages: saved runs and proofs are reused only by the same code."""
    global _FINGERPRINT
    if _FINGERPRINT is None:
        digest = hashlib.sha256()
        root = Path(__file__).resolve().parent.parent
        for pkg in ("controller", "certificates", "deepmpc_verify"):
            for path in sorted((root / pkg).glob("*.py")):
                digest.update(path.name.encode() + b"\0" + path.read_bytes())
        _FINGERPRINT = digest.hexdigest()
    return _FINGERPRINT


_FINGERPRINT: str | None = None


def expected_trainings(cfg: Config, names: list[str], runs: int) -> int:
    """Retraining instants over all runs of the learning controllers (for a progress bar)."""
    n = cfg.network
    per_run = len([t for t in range(1, cfg.simulation.steps)
                   if t % n.retrain_every == 0 and min(t + 1, n.buffer.p_max) >= n.buffer.p0])
    return per_run * cfg.simulation.episodes * runs * sum(1 for c in names if c in ("shallow", "deep"))


def certified_controller(cfg: Config) -> str:
    """The controller the certificate is about: deep, else shallow, else deep_frozen, else tube."""
    names = cfg.simulation.controllers
    for n in ("deep", "shallow", "deep_frozen", "tube"):
        if n in names:
            return n
    return names[0]


def assumption3_evidence(cfg: Config) -> dict:
    """What the uncertainty model says about Assumption 3 before any simulation."""
    model = cfg.uncertainty.model
    noise = float(cfg.uncertainty.scale) * model.noise_bound  # the noise the plant sees
    if noise > 0:
        return {
            "refuted": True,
            "reason": (
                f"h contains the noise omega_t on [-{noise:g}, {noise:g}]: at x = 0, "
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
    """``(weights, activations, description)`` of the initial network of run 0 (None for tube MPC)."""
    if name == "tube":
        return None
    layers, acts = network_spec(cfg, name)
    seeds = run_seeds(cfg.seed, 0)
    rng = np.random.default_rng([seeds["network"], network_stream(name)])
    return init_weights(layers, rng), tuple(acts), f"the initial {name} network of run 0 (layers {layers})"


def certificate_inputs(plan: Plan) -> CertificateInputs:
    """What :func:`certificates.certificate.prove` needs, from the design."""
    cfg, dz = plan.cfg, plan.dz
    name = certified_controller(cfg)
    if name not in plan.ingredients:
        raise DesignFailure(f"the certified controller {name} is not designed (controllers: {', '.join(plan.ingredients)})")
    return CertificateInputs(
        name=cfg.name,
        config_sha256=config_sha256(cfg),
        controller=name,
        prior=dz.prior,
        Q=dz.Q, R=dz.R, N=dz.N, u_max=dz.u_max, x_min=dz.x_min, x_max=dz.x_max,
        theta=dz.theta, W_bar=dz.W_bar,
        ingredients=plan.ingredients,
        h_bound=plan.h_bound,
        state_names=dz.states, input_names=dz.inputs,
        network=initial_network(cfg, name),
        assumption3_evidence=assumption3_evidence(cfg),
        notes=list(plan.governor_notes.values()),
    )


def choices(plan: Plan) -> list[str]:
    """The values this design uses where the paper is silent (stated in every report)."""
    cfg, dz, n = plan.cfg, plan.dz, plan.cfg.network
    terminal, tightening = dz.prior.describe(cfg.mpc.terminal, cfg.mpc.tightening, cfg.mpc.disturbance_set)
    return [
        f"MPC horizon N = {dz.N}; governor horizon N_g = {dz.N_gov} (x^r_N = 0 needs it; the terminal cost is taken about x^r_(t+N) while the reference moves, and Proposition 1 and Theorem 1 are analysed from t = N_g on)",
        f"Q = {np.round(dz.Q, 6).tolist()}, R = {np.round(dz.R, 6).tolist()} for the MPC and the governor"
        + ("" if (np.array_equal(dz.Q, dz.Q_gov) and np.array_equal(dz.R, dz.R_gov)) else " (governor: its own Q, R)"),
        terminal,
        f"theta = {dz.theta:g}, W_bar_i = {dz.W_bar.tolist()}, K_0 = 0",
        f"buffer p_max = {n.buffer.p_max}, p0 = {n.buffer.p0}, selection {n.buffer.selection} on the {n.buffer.svd_on} vector",
        f"retraining every {n.retrain_every} steps, {n.trainer} trainer, weights applied {n.training_delay} steps later; {n.epochs} epochs of {('mini-batches of ' + str(n.batch_size)) if n.batch_size else ('the full batch of p0 = ' + str(n.buffer.p0))}, lr {n.lr:g}, momentum {n.momentum:g}; labels: {n.labels}",
        f"shallow network: layers {n.shallow_layers}, activations {n.shallow_activations}",
        f"noise: truncated normal on [-{dz.noise_bound:g}, {dz.noise_bound:g}] with deviation {dz.noise_std:g}",
        *([] if dz.scale == 1.0 else [
            (f"uncertainty.scale = {dz.scale:g}: h (its deterministic part and its noise, or a stated bound) and "
             "W_bar are multiplied by it")]),
        f"run length {cfg.simulation.steps} steps, {cfg.monte_carlo.runs} Monte Carlo runs (unless --runs), seed {cfg.seed}",
        tightening,
        "governor state constraints on x^r_1 .. x^r_(N-1) (x^r_0 = x_0 is given)",
    ]


def _dask_executor(address: str):
    from .montecarlo import DaskExecutor

    return DaskExecutor(address)
