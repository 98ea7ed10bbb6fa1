"""deepmpc-verify: Deep MPC with certificates, as one pass of named stages.

The Python API is the pass ``certify`` runs (docs/ARCHITECTURE.md)::

    import deepmpc_verify as dv

    cert = dv.certify("config.yaml", runs=20, out="results/x")   # the whole pass, files in out/
    cert.verdicts["proposition1"]                                # "certified" | "inconclusive" | "refuted"
    cert.constants["c2"].sound                                   # a proven upper bound (or None)

    cfg = dv.load_config({...})            # a YAML path, a mapping (a control.StateSpace may be the plant), a Config
    plan = dv.design(cfg)                  # ingredients, sets, governor plans
    proved = dv.prove(plan)                # every sound side: a certificate without simulation
    sim = dv.simulate(plan, runs=4)        # Monte Carlo runs
    cert = dv.judge(plan, proved, sim)     # evidence on the empirical sides, verdicts, claims (no new proofs)
    dv.report(cert, "results/x")           # the results folder and report.html

Errors: :class:`ConfigError` (bad input, one line), :class:`DesignFailure`
(a valid config without a design), :class:`Interrupted` (Ctrl-C during the
Monte Carlo runs, finished runs saved when ``out`` is given).
"""

from .build import DesignFailure, Plan
from .config import Config, ConfigError, load_config
from .pipeline import Certificate, Interrupted, Reporter, certify, design, judge, prove, report, simulate

__all__ = [
    "Certificate",
    "Config",
    "ConfigError",
    "DesignFailure",
    "Interrupted",
    "Plan",
    "Reporter",
    "certify",
    "design",
    "judge",
    "load_config",
    "prove",
    "report",
    "simulate",
]
