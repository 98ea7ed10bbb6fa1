"""The certification frontier: the largest disturbance scale at which each condition is certified.

A scale ``s`` multiplies the whole uncertainty of a design (``uncertainty.scale``,
:mod:`deepmpc_verify.config`): ``h`` with its noise, the stated or proven
bound on ``sup |h|`` and ``adaptive.W_bar``. For each condition (by default
``proposition1``, ``direct_invariance``, ``tightening``) :func:`frontier`
finds the largest ``s`` at which the design and proof stages alone
(:func:`~deepmpc_verify.pipeline.design`, :func:`~deepmpc_verify.pipeline.prove`;
no Monte Carlo) give the verdict ``certified``:

1. a coarse geometric grid ``s = 2^k`` (``k`` from -14 to 4), walked from
   ``s = 1`` down until every condition is certified somewhere and up until
   every condition fails somewhere, stopping early once each condition's
   status is known both ways;
2. a bisection of each condition's bracket on ``log s`` to a relative
   width ``rel_tol`` (1e-2), every evaluation serving every condition;
   where the margins allow it, two points straddling the zero of their
   secant replace the midpoint (safeguarded: a bracket this does not halve
   is bisected next).

Bisection assumes the verdict is monotone in ``s`` (certified below a
threshold, not above); every evaluation is kept, and one that contradicts
its condition's bracket is flagged (``non_monotone``), as are margins that
grow with ``s``. An evaluation whose design fails (an empty ``U'``, an
infeasible governor: :class:`~deepmpc_verify.build.DesignFailure`) is not
certified for every condition, with the reason recorded.

The sensitivity study perturbs one design knob at a time (``u_max`` x 1.1,
``W_bar`` x 0.9, ``R`` x 0.5, ``N`` + 25 %) and searches each frontier again,
from the base bracket, to a coarser ``sensitivity_tol`` (5 %).

docs/FRONTIER.md describes the algorithm and the output, ``frontier.json``
(DESIGN section 6) and ``frontier.png``.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from certificates.design import DesignError

from .build import DesignFailure
from .config import (
    MAX_SCALE,
    Config,
    ConfigError,
    config_sha256,
    config_text,
    load_config,
    load_config_source,
    load_config_text,
    one_line,
)
from .output import write_bytes, write_json
from .pipeline import Reporter, certified_controller, design, prove

__all__ = ["CONDITIONS", "KNOBS", "SCHEMA", "Evaluation", "Frontier", "evaluate_scale", "find_frontiers", "frontier",
           "scaled_config"]

SCHEMA = "deepmpc-verify/frontier/v1"
#: The conditions whose frontier is searched by default (DESIGN section 6).
CONDITIONS = ("proposition1", "direct_invariance", "tightening")
#: The coarse grid ``s = 2^k``, ``k`` in this range.
GRID_EXPONENTS = (-14, 4)
#: Rounds of evaluations of one search at most (a guard: a search ends long before).
MAX_ROUNDS = 200
#: Verdict of every condition at a scale whose design failed.
DESIGN_FAILED = "design failed"
#: What ``s`` means, in frontier.json.
MEANING = ("s multiplies the whole uncertainty of the config, as uncertainty.scale does: the simulated h (its "
           "deterministic part and its noise, hence the noise bound and deviation), the stated uncertainty.bound "
           "or, for bound: auto, the proven sound bound of sup|h| (multiplied by s and rounded up), and "
           "adaptive.W_bar (hence sigma W_bar_i, u^a_max, U' and the projection of the adaptive law), together; "
           "the design and proof at s are those of the config with uncertainty.scale = s")


# --------------------------------------------------------------------------- one evaluation


@dataclass(frozen=True)
class Evaluation:
    """The verdicts of the conditions at one scale.

    Attributes
    ----------
    scale : float
        ``s`` (relative to the config's own ``uncertainty.scale``).
    conditions : mapping
        ``{name: {"verdict": str, "margin": float or None}}`` for every
        condition of the certificate (empty when the design failed).
    failure : str or None
        Why the design failed (then no condition is certified), else None.
    seconds : float
        Wall time of the design and proof.
    """

    scale: float
    conditions: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    failure: str | None = None
    seconds: float = 0.0

    def certified(self, name: str) -> bool | None:
        """Whether ``name`` is certified here; None when the certificate has no such condition."""
        if self.failure is not None:
            return False
        entry = self.conditions.get(name)
        return None if entry is None else entry.get("verdict") == "certified"

    def margin(self, name: str) -> float | None:
        entry = self.conditions.get(name) or {}
        m = entry.get("margin")
        return float(m) if isinstance(m, (int, float)) and math.isfinite(m) else None

    def to_dict(self, names: Sequence[str]) -> dict:
        """``{"scale", "conditions": {name: {"verdict", "margin"}}}`` (with ``failure``: ``names`` "design failed").

        No timing: ``frontier.json`` is a function of the config.
        """
        if self.failure is not None:
            conds = {n: {"verdict": DESIGN_FAILED, "margin": None} for n in names}
            return {"scale": self.scale, "conditions": conds, "failure": self.failure}
        conds = {n: {"verdict": c.get("verdict"), "margin": self.margin(n)} for n, c in self.conditions.items()}
        return {"scale": self.scale, "conditions": conds}


#: ``evaluator(config, scale, names) -> Evaluation``: what :func:`frontier` calls at each scale.
Evaluator = Callable[[Config, float, Sequence[str]], Evaluation]


def scaled_config(config: Config, scale: float) -> Config:
    """The config with ``uncertainty.scale`` = ``scale`` times its own (written, so it is in the text and hash).

    Raises
    ------
    ConfigError
        When the product leaves ``(0, MAX_SCALE]``.
    """
    total = float(scale) * float(config.uncertainty.scale)
    if not (math.isfinite(total) and 0.0 < total <= MAX_SCALE):
        raise ConfigError(f"uncertainty.scale: the frontier's scale {scale:g} times the config's "
                          f"{config.uncertainty.scale:g} leaves (0, {MAX_SCALE:g}]")
    unc = config.uncertainty.model_copy(update={"scale": total})
    return config.model_copy(update={"uncertainty": unc})


def evaluate_scale(config: Config, scale: float, names: Sequence[str] = CONDITIONS) -> Evaluation:
    """Design and prove the config at ``scale``: the verdict and margin of every condition of the certificate.

    ``names`` (the searched conditions) is part of the :data:`Evaluator`
    signature; every condition is recorded. Only the certified controller
    is designed: the verdicts are about it alone (``certify`` designs the
    others too, and fails when one of them has no design).
    A :class:`DesignFailure` or :class:`~certificates.design.DesignError` is
    returned as an :class:`Evaluation` with its ``failure``; anything else
    propagates.
    """
    t0 = time.perf_counter()
    cfg = scaled_config(config, scale)
    try:
        plan = design(cfg, [certified_controller(cfg)])
        cert = prove(plan)
    except (DesignFailure, DesignError) as exc:
        return Evaluation(scale, {}, failure=one_line(str(exc)) or type(exc).__name__,
                          seconds=time.perf_counter() - t0)
    found = {n: {"verdict": c.get("verdict"), "margin": c.get("margin")} for n, c in cert.data["conditions"].items()}
    return Evaluation(scale, found, seconds=time.perf_counter() - t0)


_CONFIGS: dict[str, Config] = {}


def _evaluate_task(task: tuple) -> Evaluation:
    """What a worker process runs: ``(config text, scale, names, evaluator)``; the config is parsed once per process."""
    text, scale, names, evaluator = task
    cfg = _CONFIGS.get(text)
    if cfg is None:
        cfg = _CONFIGS[text] = load_config_text(text)
    return evaluator(cfg, scale, names)


# --------------------------------------------------------------------------- the search


@dataclass
class Frontier:
    """The frontier of one condition, from the evaluations so far.

    ``lo`` is the largest certified scale below ``hi``, the smallest scale
    above the first certified one where the condition is not certified;
    either is None when no evaluation is on that side. ``non_monotone``
    lists the scales whose verdict contradicts the bracket (not certified
    below ``lo``, certified above ``hi``).
    """

    name: str
    present: bool
    lo: float | None
    hi: float | None
    non_monotone: list[float]

    @property
    def largest_certified(self) -> float | None:
        return self.lo


def bracket(name: str, evaluations: Iterable[Evaluation]) -> Frontier:
    """The :class:`Frontier` of ``name`` from ``evaluations`` (a failed design counts as not certified)."""
    evaluations = list(evaluations)
    known = [(e.scale, e.certified(name)) for e in evaluations]
    known = [(s, c) for s, c in known if c is not None]
    succeeded = [e for e in evaluations if e.failure is None]
    present = any(name in e.conditions for e in succeeded) or not succeeded
    good = sorted(s for s, c in known if c)
    bad = sorted(s for s, c in known if not c)
    if not good:
        return Frontier(name, present, None, bad[0] if bad else None, [])
    above = [s for s in bad if s > good[0]]
    hi = above[0] if above else None
    lo = max(s for s in good if hi is None or s < hi)
    odd = sorted([s for s in bad if s < lo] + [s for s in good if hi is not None and s > hi])
    return Frontier(name, present, lo, hi, odd)


@dataclass
class _Search:
    """The search of every condition's frontier for one config (the base design, or one perturbed knob).

    Each round proposes, for every condition not yet resolved:

    * while it is certified nowhere: the next grid point below the smallest
      scale evaluated (``1/factor`` times it), while it fails nowhere: above
      the largest (``factor`` times it), within ``[low, high]``; with
      ``extrapolate``, the root of the margin's secant line there instead
      (two points straddling it, at most ``max_jump`` away);
    * once bracketed, wider than ``rel_tol``: the geometric midpoint (``batch``
      points splitting the bracket evenly on ``log s``); with ``interpolate``,
      two points straddling the root of the line through the margins at the
      bracket's ends, by ``rel_tol / 4`` either side: a bracket that this
      did not halve is bisected in the next round.

    A margin is used only where it is finite and its sign agrees with the
    verdict (positive where certified, 0 allowed; negative or 0 elsewhere). :meth:`proposals` is called
    once per round, before the round's evaluations are :meth:`add`-ed.
    """

    names: tuple[str, ...]
    seeds: tuple[float, ...]
    factor: float
    low: float
    high: float
    rel_tol: float
    interpolate: bool = True
    extrapolate: bool = False
    #: Guesses of ``d margin / d s`` per condition, for extrapolating from a single point.
    slopes: Mapping[str, float] = field(default_factory=dict)
    max_jump: float = 4.0
    evaluations: dict[float, Evaluation] = field(default_factory=dict)
    rounds: int = 0
    #: Per condition, the log-width of its bracket when an interpolation was last proposed.
    _interpolated: dict[str, float] = field(default_factory=dict)

    def frontiers(self) -> dict[str, Frontier]:
        return {n: bracket(n, self.evaluations.values()) for n in self.names}

    def proposals(self, batch: int = 1) -> list[float]:
        """The scales to evaluate next (none when every frontier is resolved)."""
        if self.rounds >= MAX_ROUNDS:
            return []
        if not self.evaluations:
            return sorted({s for s in self.seeds if self.low <= s <= self.high} or {min(max(1.0, self.low), self.high)})
        points: set[float] = set()
        scales = sorted(self.evaluations)
        for f in self.frontiers().values():
            if f.present:
                points.update(self._next(f, scales, batch))
        return _thin(sorted(p for p in points if p not in self.evaluations), 1.0 + self.rel_tol / 8.0)

    def add(self, evaluation: Evaluation) -> None:
        self.evaluations[evaluation.scale] = evaluation

    def _next(self, f: Frontier, scales: list[float], batch: int) -> list[float]:
        if f.lo is None:
            return self._beyond(f.name, scales[0], -1, batch)
        if f.hi is None:
            return self._beyond(f.name, scales[-1], +1, batch)
        if f.hi / f.lo <= 1.0 + self.rel_tol:
            return []
        width = math.log(f.hi / f.lo)
        before = self._interpolated.pop(f.name, None)
        if self.interpolate and (before is None or width <= 0.5 * before):
            root = self._interpolated_root(f)
            pts = self._straddle(root, f.lo, f.hi) if root is not None else []
            if pts:
                self._interpolated[f.name] = width
                return pts
        return _split(f.lo, f.hi, batch)

    def _interpolated_root(self, f: Frontier) -> float | None:
        """The zero of the margin's secant through the two evaluations nearest it, else of the bracket's chord."""
        pts = sorted((abs(m), sc, m) for sc in self.evaluations
                     if (m := self.usable_margin(f.name, sc)) is not None)
        if len(pts) >= 2 and pts[0][2] != pts[1][2]:
            (_, s1, m1), (_, s2, m2) = pts[0], pts[1]
            root = s1 - m1 * (s2 - s1) / (m2 - m1)
            if f.lo < root < f.hi:
                return root
        return _root(f.lo, self.usable_margin(f.name, f.lo), f.hi, self.usable_margin(f.name, f.hi))

    def _beyond(self, name: str, end: float, direction: int, batch: int) -> list[float]:
        """Points below (``direction`` -1) or above (+1) the evaluated range, for a condition not bracketed."""
        if self.extrapolate:
            root = self._extrapolated(name, end, direction)
            if root is not None:
                lo, hi = (max(self.low, end / self.max_jump), end) if direction < 0 else (end, min(self.high, end * self.max_jump))
                pts = self._straddle(min(max(root, lo), hi), lo, hi, closed=(direction < 0, direction > 0))
                if pts:
                    return pts
        out, s = [], end
        for _ in range(batch):
            s = s * self.factor ** direction
            if s < self.low * (1 - 1e-12) or s > self.high * (1 + 1e-12):
                break
            out.append(s)
        return out

    def _extrapolated(self, name: str, end: float, direction: int) -> float | None:
        """The root of the margin's line from the end of the range (secant of the two outermost, or the prior slope)."""
        m_end = self.usable_margin(name, end)
        if m_end is None:
            return None
        scales = sorted(self.evaluations)
        inner = (scales[1] if direction < 0 else scales[-2]) if len(scales) > 1 else None
        m_in = self.usable_margin(name, inner) if inner is not None and inner != end else None
        slope = (m_in - m_end) / (inner - end) if m_in is not None else self.slopes.get(name)
        if slope is None or not slope < 0.0 or not math.isfinite(slope):
            return None
        root = end - m_end / slope
        return root if (root - end) * direction > 0 else None

    def _straddle(self, root: float, lo: float, hi: float, closed: tuple[bool, bool] = (False, False)) -> list[float]:
        """Two points ``rel_tol / 4`` either side of ``root``, those inside ``(lo, hi)`` (an end included if closed)."""
        d = 1.0 + self.rel_tol / 4.0
        pts = [root / d, root * d]
        return [p for p in pts if (lo <= p if closed[0] else lo < p) and (p <= hi if closed[1] else p < hi)
                and p not in self.evaluations]

    def usable_margin(self, name: str, scale: float) -> float | None:
        """The margin of ``name`` at ``scale`` when finite and of the verdict's sign, else None."""
        ev = self.evaluations.get(scale)
        if ev is None or ev.failure is not None:
            return None
        m, ok = ev.margin(name), ev.certified(name)
        if m is None or ok is None or (m > 0) != ok and not (m == 0 and ok):
            return None
        return m


def _thin(points: list[float], ratio: float) -> list[float]:
    """``points`` (sorted) without those within ``ratio`` of the previous one kept (two conditions, one bracket)."""
    kept: list[float] = []
    for p in points:
        if not kept or p > kept[-1] * ratio:
            kept.append(p)
    return kept


def _root(lo: float, m_lo: float | None, hi: float, m_hi: float | None) -> float | None:
    """Where the line through ``(lo, m_lo)`` and ``(hi, m_hi)`` crosses 0 (``m_lo >= 0 >= m_hi``, not both 0)."""
    if m_lo is None or m_hi is None or not m_lo >= 0.0 >= m_hi or m_lo == m_hi:
        return None
    return lo + (hi - lo) * m_lo / (m_lo - m_hi)


def _split(lo: float, hi: float, parts: int) -> list[float]:
    """``parts`` points dividing ``[lo, hi]`` evenly on ``log s`` (the geometric midpoint for one)."""
    a, b = math.log(lo), math.log(hi)
    pts = [math.exp(a + (b - a) * (i + 1) / (parts + 1)) for i in range(parts)]
    return [p for p in pts if lo < p < hi]


def _drive(searches: Sequence[_Search], run: Callable[[list[float], list[int]], list[Evaluation]],
           batch: int = 1) -> None:
    """Run ``searches`` to the end, one round at a time: every search's proposals are evaluated together."""
    while True:
        todo = [(k, s) for k, search in enumerate(searches) for s in search.proposals(batch)]
        if not todo:
            return
        for search in searches:
            search.rounds += 1
        results = run([s for _, s in todo], [k for k, _ in todo])
        for (k, _), ev in zip(todo, results):
            searches[k].add(ev)


def find_frontiers(evaluate: Callable[[float], Evaluation], names: Sequence[str] = CONDITIONS, *,
                   seeds: Sequence[float] = (1.0,), factor: float = 2.0,
                   low: float = 2.0 ** GRID_EXPONENTS[0], high: float = 2.0 ** GRID_EXPONENTS[1],
                   rel_tol: float = 1e-2) -> tuple[dict[str, Frontier], list[Evaluation]]:
    """The frontier of each condition for one evaluation function (sequential; for tests and scripting).

    The search of :func:`frontier` (grid, then brackets narrowed by
    bisection or the margins' secant), without the files or a pool.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(scale) -> Evaluation``.
    names : sequence of str
        The conditions.
    seeds : sequence of float
        The first scales evaluated (``s = 1``).
    factor : float
        The grid step (> 1): scales below the smallest and above the largest
        evaluated one are ``1/factor`` and ``factor`` times it.
    low, high : float
        The grid's ends.
    rel_tol : float
        Bisection stops when ``hi / lo <= 1 + rel_tol``.

    Returns
    -------
    frontiers : dict
        ``{name: Frontier}``.
    evaluations : list of Evaluation
        In increasing scale.
    """
    search = _Search(tuple(names), tuple(seeds), factor, low, high, rel_tol)
    _drive([search], lambda scales, _: [evaluate(s) for s in scales])
    return search.frontiers(), [search.evaluations[s] for s in sorted(search.evaluations)]


# --------------------------------------------------------------------------- sensitivity knobs


@dataclass(frozen=True)
class Knob:
    """One design knob of the sensitivity study: ``apply(data) -> data`` on the config's mapping."""

    name: str
    change: str
    apply: Callable[[dict], dict]


def _times(value: Any, factor: float) -> Any:
    return [float(v) * factor for v in value] if isinstance(value, list) else float(value) * factor


def _scaled_key(section: str, key: str, factor: float) -> Callable[[dict], dict]:
    def apply(data: dict) -> dict:
        data[section][key] = _times(data[section][key], factor)
        return data
    return apply


def _weight_times(factor: float) -> Callable[[dict], dict]:
    """``mpc.R`` times ``factor`` (a scalar, a diagonal or a matrix), as a user would edit it."""
    def apply(data: dict) -> dict:
        R = data["mpc"]["R"]
        data["mpc"]["R"] = [_times(r, factor) for r in R] if isinstance(R, list) else float(R) * factor
        return data
    return apply


def _horizon_plus(fraction: float) -> Callable[[dict], dict]:
    """``mpc.horizon`` N + ``fraction`` N (rounded, at least + 1), as a user would edit it."""
    def apply(data: dict) -> dict:
        N = int(data["mpc"]["horizon"])
        data["mpc"]["horizon"] = max(N + 1, round(N * (1 + fraction)))
        return data
    return apply


#: The knobs of the sensitivity study, each changed as a user would edit it (a governor without its own Q, R,
#: horizon follows the MPC's). R is halved, not doubled: on the paper's wing-rock config doubling it is worse
#: for every condition (docs/FRONTIER.md).
KNOBS = (
    Knob("constraints.u_max", "u_max x 1.1", _scaled_key("constraints", "u_max", 1.1)),
    Knob("adaptive.W_bar", "W_bar x 0.9", _scaled_key("adaptive", "W_bar", 0.9)),
    Knob("mpc.R", "R x 0.5", _weight_times(0.5)),
    Knob("mpc.horizon", "N + 25 % (rounded)", _horizon_plus(0.25)),
)


def _perturbed(config: Config, knob: Knob) -> tuple[Config | None, str]:
    """The config with ``knob`` applied (validated like any config), or None and why it is not valid."""
    data = config.model_dump(mode="json")
    try:
        data = knob.apply(data)
        return load_config(data), knob.change
    except ConfigError as exc:
        return None, f"{knob.change}: not a valid config ({exc})"


# --------------------------------------------------------------------------- the whole study


def frontier(config: str | Path | dict | Config, out: str | Path | None = None, reporter: Reporter | None = None,
             conditions: Sequence[str] = CONDITIONS, sensitivity: bool = True, workers: int = 1, *,
             rel_tol: float = 1e-2, sensitivity_tol: float = 5e-2, evaluator: Evaluator | None = None,
             knobs: Sequence[Knob] = KNOBS) -> dict:
    """The largest certified disturbance scale of each condition, and how each design knob moves it.

    Parameters
    ----------
    config : path, dict or Config
        The design (anything :func:`deepmpc_verify.pipeline.load` accepts).
    out : path, optional
        A folder for ``frontier.json`` and ``frontier.png`` (created); nothing
        is written without it.
    reporter : Reporter, optional
        Receives one :meth:`~deepmpc_verify.pipeline.Reporter.note` per
        evaluation (the scale, each verdict and margin, the time) and per
        phase.
    conditions : sequence of str
        The conditions of ``certificate.json`` to search; one the
        certificate does not have is reported ``"not in this certificate"``.
    sensitivity : bool
        Also perturb each knob of ``knobs`` and search again.
    workers : int
        Processes evaluating scales in parallel (1: in this process).
    rel_tol : float
        Relative width of the final brackets, in (0, 1).
    sensitivity_tol : float
        Relative width of the brackets of the sensitivity study, in (0, 1).
    evaluator : callable, optional
        ``evaluator(config, scale, names) -> Evaluation`` (default
        :func:`evaluate_scale`); with ``workers > 1`` it must be picklable.
    knobs : sequence of Knob
        The perturbations of the sensitivity study (default :data:`KNOBS`).

    Returns
    -------
    dict
        ``frontier.json``: ``schema``, ``config_sha256``, ``scale``
        (``meaning``, ``conditions.<name>.{largest_certified, bracket,
        verdict_at_1, margin_at_1, non_monotone, ...}``), ``evaluations``,
        ``sensitivity``, ``headline``; and ``timings`` (not written: the file
        is a function of the config and the arguments, whatever ``workers``).

    Raises
    ------
    ConfigError
        A bad config or argument (one line naming it): nothing is written.
    KeyboardInterrupt
        Ctrl-C; the worker processes are stopped, nothing is written.
    OSError
        ``out`` cannot be written.

    A design that fails at some scale is not an error: that scale is not
    certified for any condition and ``evaluations[].failure`` says why.
    Anything else raised by the design or the proof is a bug and propagates.
    """
    t0 = time.perf_counter()
    cfg, _ = load_config_source(config)
    names = _check_arguments(conditions, workers, rel_tol, sensitivity_tol)
    reporter = reporter or Reporter()
    evaluator = evaluator or evaluate_scale
    low, high = _grid_limits(cfg)
    with _executor(workers) as executor:
        run = _runner(executor, evaluator, reporter, names)
        base = _Search(names, (1.0,), 2.0, low, high, rel_tol)
        reporter.note(f"frontier: searching {', '.join(names)} on s = 2^k, k in [{GRID_EXPONENTS[0]}, "
                      f"{GRID_EXPONENTS[1]}], then bisecting to {rel_tol:g} relative")
        _drive([base], lambda scales, _: run(scales, [cfg] * len(scales), ["base"] * len(scales)))
        t_base = time.perf_counter()
        fronts = base.frontiers()
        sens = _sensitivity(cfg, names, base, run, knobs, low, high, sensitivity_tol, reporter) if sensitivity else None
    result = _result(cfg, names, base, fronts, sens, rel_tol)
    seconds = [e.seconds for e in base.evaluations.values()] + (sens.pop("_seconds") if sens else [])
    result["timings"] = {"total_s": time.perf_counter() - t0, "base_s": t_base - t0, "evaluations": len(seconds),
                         "evaluation_s": {"mean": sum(seconds) / len(seconds), "max": max(seconds)},
                         "workers": workers}
    if out is not None:
        write_frontier(result, out)
    return result


def _check_arguments(conditions: Sequence[str], workers: int, rel_tol: float, sensitivity_tol: float) -> tuple:
    if isinstance(conditions, str) or not conditions or not all(isinstance(c, str) and c for c in conditions):
        raise ConfigError(f"conditions: expected a non-empty list of condition names, got {conditions!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers: must be a positive integer, got {workers!r}")
    for key, v in (("rel_tol", rel_tol), ("sensitivity_tol", sensitivity_tol)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 < v < 1.0:
            raise ConfigError(f"{key}: must lie in (0, 1), got {v!r}")
    return tuple(dict.fromkeys(conditions))


def _grid_limits(cfg: Config) -> tuple[float, float]:
    """The grid's ends, within what ``uncertainty.scale`` admits for this config."""
    own = float(cfg.uncertainty.scale)
    low, high = 2.0 ** GRID_EXPONENTS[0], 2.0 ** GRID_EXPONENTS[1]
    return low, min(high, MAX_SCALE / own)


def _executor(workers: int):
    if workers <= 1:
        return nullcontext(None)
    from .montecarlo import LocalProcesses

    return LocalProcesses(workers)


def _runner(executor, evaluator: Evaluator, reporter: Reporter, names: tuple[str, ...]):
    """``run(scales, configs, labels) -> evaluations``, in this process or on the pool; one note per evaluation."""
    texts: dict[int, str] = {}

    def run(scales: list[float], configs: list[Config], labels: list[str]) -> list[Evaluation]:
        if executor is None:
            out = []
            for s, c, label in zip(scales, configs, labels):
                out.append(evaluator(c, s, names))
                reporter.note(f"frontier [{label}] {_describe(out[-1], names)}")
            return out
        for c in configs:  # the configs live as long as the study: their ids are stable keys
            if id(c) not in texts:
                texts[id(c)] = config_text(c)
        tasks = [(texts[id(c)], s, names, evaluator) for s, c in zip(scales, configs)]
        return executor.run(_evaluate_task, tasks,
                            on_done=lambda k, ev: reporter.note(f"frontier [{labels[k]}] {_describe(ev, names)}"))

    return run


def _describe(ev: Evaluation, names: Sequence[str]) -> str:
    head = f"s = {ev.scale:.6g} ({ev.seconds:.1f} s):"
    if ev.failure is not None:
        return f"{head} no design ({ev.failure})"
    parts = []
    for n in names:
        if n in ev.conditions:
            m = ev.margin(n)
            parts.append(f"{n} {ev.conditions[n].get('verdict')}" + ("" if m is None else f" ({m:+.3g})"))
    return f"{head} " + ", ".join(parts)


def _sensitivity(cfg: Config, names: tuple[str, ...], base: _Search, run, knobs: Sequence[Knob],
                 low: float, high: float, tol: float, reporter: Reporter) -> dict:
    """Each knob's perturbed config searched again from the base frontiers; all knobs' rounds evaluated together.

    Each search starts at the base frontiers (their certified ends) and
    extrapolates the margins with the base brackets' slopes, so a knob that
    moves a frontier a little costs a few evaluations.
    """
    fronts = base.frontiers()
    seeds = sorted({f.lo if f.lo is not None else f.hi for f in fronts.values()
                    if f.present and (f.lo, f.hi) != (None, None)}) or [1.0]
    slopes = {n: _slope(base, f) for n, f in fronts.items() if f.present and _slope(base, f) is not None}
    table: dict[str, dict] = {}
    searches, configs, labels = [], [], []
    for knob in knobs:
        perturbed, change = _perturbed(cfg, knob)
        table[knob.name] = {"change": change}
        if perturbed is None:
            table[knob.name]["skipped"] = change
            continue
        searches.append(_Search(names, tuple(seeds), 1.25, low, high, tol, extrapolate=True, slopes=slopes))
        configs.append(perturbed)
        labels.append(knob.name)
    reporter.note(f"frontier: sensitivity of {len(searches)} knobs ({', '.join(labels)}), to {tol:g} relative")

    def run_all(scales: list[float], which: list[int]) -> list[Evaluation]:
        return run(scales, [configs[k] for k in which], [labels[k] for k in which])

    _drive(searches, run_all)
    seconds: list[float] = []
    for label, search in zip(labels, searches):
        seconds += [e.seconds for e in search.evaluations.values()]
        entry = table[label]
        for n, f in search.frontiers().items():
            if not fronts[n].present:
                continue
            entry[n] = {"largest_certified": f.lo, "bracket": [f.lo, f.hi], "ratio": _ratio(f, fronts[n])}
            if f.non_monotone:
                entry[n]["non_monotone"] = f.non_monotone
        entry["evaluations"] = [search.evaluations[s].to_dict(names) for s in sorted(search.evaluations)]
    return {"rel_tol": tol, "knobs": table, "most_sensitive": _most_sensitive(table, names, fronts),
            "evaluation_count": len(seconds), "_seconds": seconds}


def _slope(search: _Search, f: Frontier) -> float | None:
    """``d margin / d s`` across a bracket whose two ends have usable margins, else None."""
    if f.lo is None or f.hi is None:
        return None
    m_lo, m_hi = search.usable_margin(f.name, f.lo), search.usable_margin(f.name, f.hi)
    if m_lo is None or m_hi is None:
        return None
    return (m_hi - m_lo) / (f.hi - f.lo)


def _ratio(f: Frontier, base: Frontier) -> float | None:
    """``s / s_base`` when both frontiers are brackets (both ends found), else None."""
    if None in (f.lo, f.hi, base.lo, base.hi):
        return None
    return f.lo / base.lo


def _most_sensitive(table: dict, names: Sequence[str], fronts: dict[str, Frontier]) -> dict:
    """Per condition, the knob whose change moves its frontier most (largest ``|log ratio|``)."""
    out = {}
    for n in names:
        if not fronts[n].present:
            continue
        moves = [(abs(math.log(e[n]["ratio"])), k, e[n]["ratio"]) for k, e in table.items()
                 if n in e and e[n].get("ratio")]
        if moves:
            _, k, r = max(moves)
            out[n] = {"knob": k, "change": table[k]["change"], "ratio": r}
    return out


def _result(cfg: Config, names: tuple[str, ...], base: _Search, fronts: dict[str, Frontier], sens: dict | None,
            rel_tol: float) -> dict:
    at_1 = base.evaluations.get(1.0)
    conds = {}
    for n in names:
        f = fronts[n]
        if not f.present:
            conds[n] = {"largest_certified": None, "bracket": [None, None], "skipped": "not in this certificate"}
            continue
        entry = {"largest_certified": f.lo, "bracket": [f.lo, f.hi], "non_monotone": f.non_monotone,
                 "margin_non_monotone": _margin_rises(n, base.evaluations.values()),
                 "verdict_at_1": (DESIGN_FAILED if at_1.failure else at_1.conditions.get(n, {}).get("verdict"))
                 if at_1 is not None else None,
                 "margin_at_1": at_1.margin(n) if at_1 is not None else None}
        entry["status"] = _status(f, base.low, base.high)
        conds[n] = entry
    own = float(cfg.uncertainty.scale)
    meaning = MEANING + ("" if own == 1.0 else f" x {own:.17g} (the config's own uncertainty.scale)")
    return {
        "schema": SCHEMA,
        "config_sha256": config_sha256(cfg),
        "name": cfg.name,
        "scale": {"meaning": meaning, "rel_tol": rel_tol, "grid": {"exponents": list(GRID_EXPONENTS), "base": 2},
                  "monotonicity": "assumed for bisection; evaluations that contradict a bracket are listed in "
                                  "non_monotone, margins that grow with s in margin_non_monotone",
                  "conditions": conds},
        "evaluations": [base.evaluations[s].to_dict(names) for s in sorted(base.evaluations)],
        "sensitivity": sens,
        "headline": headline(conds, base.low),
    }


def _status(f: Frontier, low: float, high: float) -> str:
    if f.lo is None:
        return f"not certified at any scale evaluated (down to {f.hi:.6g})" if f.hi is not None else "never evaluated"
    if f.hi is None:
        return f"certified at every scale evaluated, up to the grid's top {f.lo:.6g}"
    return "bracketed"


def _margin_rises(name: str, evaluations: Iterable[Evaluation]) -> list[list[float]]:
    """Pairs of consecutive scales ``[s1, s2]`` where the margin grows with ``s`` (beyond rounding)."""
    pts = sorted((e.scale, e.margin(name)) for e in evaluations if e.failure is None and e.margin(name) is not None)
    return [[a, b] for (a, ma), (b, mb) in itertools.pairwise(pts) if mb > ma + 1e-9 * max(1.0, abs(ma))]


def _percent(s: float) -> str:
    """``100 s`` in percent, rounded down to 3 significant digits (never more than is certified)."""
    v = 100.0 * s
    e = math.floor(math.log10(v)) - 2
    return f"{math.floor(v / 10.0 ** e + 1e-9) * 10.0 ** e:.{max(0, -e)}f} %"


def headline(conditions: Mapping[str, Mapping], low: float = 2.0 ** GRID_EXPONENTS[0]) -> str:
    """One sentence: up to which share of its disturbance the design is certified, by each route."""
    routes = {"direct_invariance": "by the direct route", "proposition1": "by the paper's chain (Proposition 1)",
              "tightening": "for its tube (tightening)"}
    names = [n for n in routes if n in conditions] + [n for n in conditions if n not in routes]
    parts: list[str] = []
    for n in names:
        c, how = conditions[n], routes.get(n, f"for {n}")
        share = " of its disturbance" if not parts else ""
        if c.get("skipped"):
            parts.append(f"not {how} ({n} is not in this certificate)")
        elif c["largest_certified"] is None and c.get("margin_at_1") is None and c.get("verdict_at_1") == "inconclusive":
            parts.append(f"at no scale {how} (it does not apply to this design: no margin at any scale)")
        elif c["largest_certified"] is None:
            parts.append(f"at no scale tried {how} (down to {_percent(low)}{share})")
        elif c["bracket"][1] is None:
            parts.append(f"at least up to {_percent(c['largest_certified'])}{share} {how}")
        else:
            parts.append(f"up to {_percent(c['largest_certified'])}{share} {how}")
    return "this design is certified " + ", ".join(parts)


# --------------------------------------------------------------------------- files


def write_frontier(result: dict, out: str | Path) -> Path:
    """``frontier.json`` (the result without its ``timings``) and ``frontier.png`` in ``out`` (created)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "frontier.json", {k: v for k, v in result.items() if k != "timings"})
    plot_frontier(result, out / "frontier.png")
    return out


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

