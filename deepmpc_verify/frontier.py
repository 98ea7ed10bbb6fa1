"""The certification frontier: the largest disturbance scale at which each condition is certified.

A scale ``s`` multiplies the whole uncertainty of a design (``uncertainty.scale``,
:mod:`deepmpc_verify.config`): ``h`` with its noise, the stated or proven
bound on ``sup |h|`` and ``adaptive.W_bar``. For each condition (by default
``proposition1``, ``direct_invariance``, ``tightening``) :func:`frontier`
finds the largest ``s`` at which the design and proof stages alone
(:func:`~deepmpc_verify.pipeline.design`, :func:`~deepmpc_verify.pipeline.prove`;
no Monte Carlo) give the verdict ``certified``:

1. from ``s = 1`` and ``1/2``, each condition's margin is followed to its
   zero (:class:`_Search`: the secant or chord of the margins nearest it,
   corrected by a quadratic), and two points either side of the estimate,
   or one across a bracket end close to it, close its bracket to
   ``rel_tol`` (1e-3) in one round when the estimate is good; a probe at the
   estimate when it is not; bisection on ``log s`` when root steps stop
   halving a bracket;
2. the margins only place the points: a bracket is made of evaluations,
   by verdict (:func:`bracket`), so ``largest_certified`` is a scale where
   the condition was proven and the bracket's upper end one where it was
   evaluated and not certified.

What does not depend on ``s`` (the network's IBP and Lipschitz bounds, the
unscaled bound of ``sup |h|``) is proven once per study
(:mod:`certificates.memo`: keyed by the exact inputs, the numbers a new
proof would compute). The bracket is the frontier if the verdict is
monotone in ``s``; evaluations that contradict a bracket are flagged
(``non_monotone``), as are margins that grow with ``s``. An evaluation whose
design fails (an empty ``U'``, an infeasible governor:
:class:`~deepmpc_verify.build.DesignFailure`) is not certified for every
condition, with the reason recorded.

The sensitivity study perturbs one design knob at a time (``u_max`` x 1.1,
``W_bar`` x 0.9, ``R`` x 0.5, ``N`` + 25 %) and searches each frontier again,
from the base's root estimates with the base brackets' slopes, to a coarser
``sensitivity_tol`` (5 %), in the same rounds as the base's last ones.

docs/FRONTIER.md describes the algorithm and the output, ``frontier.json``
(DESIGN section 6) and ``frontier.png``.
"""

from __future__ import annotations

import itertools
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from certificates.design import DesignError
from certificates.memo import memoizing

from .build import DesignFailure
from .config import (
    MAX_SCALE,
    Config,
    ConfigError,
    config_sha256,
    config_text,
    load_config_source,
    load_config_text,
    one_line,
)
from .frontier_figure import plot_frontier
from .output import write_json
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
#: The first scales evaluated.
SEEDS = (1.0, 0.5)
#: A base bracket is closed when ``hi / lo <= 1 + REL_TOL``; a sensitivity bracket at ``SENSITIVITY_TOL``.
REL_TOL = 1e-3
SENSITIVITY_TOL = 5e-2
#: A root step's two points are ``PAIR_WIDTH rel_tol`` apart on ``log s``: on both sides of the root they close
#: the bracket at once, with ``(1 - PAIR_WIDTH) rel_tol`` to spare.
PAIR_WIDTH = 0.9
#: Probes (lone root estimates) closer than this (relative) to another point of the round are not evaluated.
PROBE_MERGE = 1e-2
#: A secant followed beyond its points uses two margins at least this far apart (relative): margins are not
#: smooth below that scale everywhere (the paper's Proposition 1 margin jumps by 3e-6 near s = 0.0091).
BASELINE = 1e-2
#: A secant over a longer stretch than this factor gives way to a prior slope (the sensitivity's searches).
MAX_BASELINE = 4.0
#: The relative error assumed of a secant's slope (extrapolation) and of a prior slope (another config's).
EXTRAPOLATION_ERROR = 0.02
PRIOR_SLOPE_ERROR = 0.05
#: A root estimate whose error estimate is within this many half-widths of a pair is followed whatever the step
#: before it achieved; another only after a step that halved its bracket (else a bisection step).
TRUSTED = 2.0
#: Verdict of every condition at a scale whose design failed.
DESIGN_FAILED = "design failed"
#: How the frontiers were searched, in frontier.json.
METHOD = ("the range searched is [2^k0, 2^k1] (grid.exponents); from s = 1 and 1/2, each condition's margin is "
          "followed to its zero (secant of the usable margins nearest it, corrected by a quadratic), and two "
          "points either side of that root close the bracket; a bracket that a root step does not halve is "
          "bisected next. The margins only place the points: largest_certified is a scale where the condition "
          "was proven, bracket[1] one where it was evaluated and not certified")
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
    cpu_seconds : float
        CPU time of the design and proof (its process's).
    """

    scale: float
    conditions: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    failure: str | None = None
    seconds: float = 0.0
    cpu_seconds: float = 0.0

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
    t0, c0 = time.perf_counter(), time.process_time()
    cfg = scaled_config(config, scale)
    _forget_governor_problems()
    try:
        plan = design(cfg, [certified_controller(cfg)])
        cert = prove(plan)
    except (DesignFailure, DesignError) as exc:
        return Evaluation(scale, {}, failure=one_line(str(exc)) or type(exc).__name__,
                          seconds=time.perf_counter() - t0, cpu_seconds=time.process_time() - c0)
    found = {n: {"verdict": c.get("verdict"), "margin": c.get("margin")} for n, c in cert.data["conditions"].items()}
    return Evaluation(scale, found, seconds=time.perf_counter() - t0, cpu_seconds=time.process_time() - c0)


def _forget_governor_problems() -> None:
    """Drop the governor's compiled problems, so that an evaluation solves as a new process would.

    ``controller.governor`` keeps one compiled (DPP) problem per ``(A, B, Q,
    R, N, F)`` for the process, and cvxpy warm-starts Clarabel from that
    problem's last solve (``warm_start=True``, an updated solver): the
    reference of a scale then differs in its last bits with what the process
    solved before it (measured: 2.8e-17 in ``x^r`` on the paper's config,
    enough to move a transient margin in its 12th digit), so ``frontier.json``
    would depend on which worker evaluated what. Compiling anew costs about
    20 ms an evaluation.
    """
    from controller import governor

    governor._PROBLEMS.clear()


_CONFIGS: dict[str, Config] = {}
#: A worker's memo of the scale-independent proofs (certificates.memo), kept for the worker's life (one study).
_MEMO: dict = {}


def _evaluate_task(task: tuple) -> Evaluation:
    """What a worker process runs: ``(config text, scale, names, evaluator, memo)``; the config is parsed once per
    process.

    The evaluation runs with the worker's memo (:data:`_MEMO`), to which the
    entries of the caller's ``memo`` are added: the proofs that do not
    depend on the scale are computed once (in the caller's first round).
    """
    text, scale, names, evaluator, memo = task
    cfg = _CONFIGS.get(text)
    if cfg is None:
        cfg = _CONFIGS[text] = load_config_text(text)
    for key, value in memo.items():
        _MEMO.setdefault(key, value)
    with memoizing(_MEMO):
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

    Each round proposes, for every condition not yet resolved, points placed
    by a *root estimate* of its margin and its error (:meth:`_estimate`: the
    chord of the bracket's ends, or a secant beyond the evaluated range, or
    the prior slope ``slopes`` through a single point; corrected by the
    quadratic through one more margin), :meth:`_closing`:

    * one point across the estimate from ``lo`` (``hi``) when it closes the
      bracket with that end; else two points ``PAIR_WIDTH rel_tol`` apart (on
      ``log s``) around the estimate when its error is small enough for them
      to fall either side of the root (the bracket closes in one round);
      else a *probe* at the estimate, whose margin sharpens the next one;
    * inside a bracket, a bisection step (the geometric midpoint) instead,
      when the root steps stop halving it (:meth:`_inside`); beyond the
      evaluated range, steps that fall short are doubled (:meth:`_beyond`);
      without any usable margin, the next point ``factor`` times beyond the
      range, down to ``low`` or up to ``high``.

    Only the verdicts decide the frontiers (:func:`bracket`): the margins
    place the points and nothing else, so a bracket's ends are always
    proven (``lo`` certified by a proof at ``lo``, ``hi`` evaluated and not
    certified). A margin is used only where it is finite and its sign
    agrees with the verdict (positive where certified, 0 allowed; negative
    or 0 elsewhere). :meth:`proposals` is called once per round, before the
    round's evaluations are :meth:`add`-ed; it depends on the evaluations
    only, so the search is the same however they are computed.
    """

    names: tuple[str, ...]
    seeds: tuple[float, ...]
    factor: float
    low: float
    high: float
    rel_tol: float
    #: False: plain bisection (margins unused), for comparison.
    interpolate: bool = True
    #: Guesses of ``d margin / d s`` per condition (or a function of the name giving them), for an estimate from a
    #: single point.
    slopes: Mapping[str, float] | Callable[[str], float | None] = field(default_factory=dict)
    evaluations: dict[float, Evaluation] = field(default_factory=dict)
    rounds: int = 0
    #: Per condition, the log-width of its bracket at its last root step (inf: a step beyond the range) and the
    #: root steps in a row before it that did not halve the bracket.
    _stepped: dict[str, tuple[float, int]] = field(default_factory=dict)
    #: This round's probes (lone root estimates, :meth:`_closing`).
    _probes: set[float] = field(default_factory=set)

    def frontiers(self) -> dict[str, Frontier]:
        return {n: bracket(n, self.evaluations.values()) for n in self.names}

    def proposals(self) -> list[float]:
        """The scales to evaluate next (none when every frontier is resolved)."""
        if self.rounds >= MAX_ROUNDS:
            return []
        if not self.evaluations:
            return sorted({s for s in self.seeds if self.low <= s <= self.high} or {min(max(1.0, self.low), self.high)})
        points: set[float] = set()
        self._probes = set()
        for f in self.frontiers().values():
            if f.present:
                points.update(self._next(f))
        kept = _thin(sorted(p for p in points if p not in self._probes), 1.0 + self.rel_tol / 8.0)
        # A probe (a lone estimate of a root, not yet trusted) near another point gains nothing from its own
        # evaluation: the other's margins sharpen the estimate as well (two conditions with about one root).
        near = 1.0 + max(PROBE_MERGE, self.rel_tol / 8.0)
        for p in sorted(self._probes):
            if all(max(p, q) / min(p, q) > near for q in kept):
                kept.append(p)
        return sorted(kept)

    def add(self, evaluation: Evaluation) -> None:
        self.evaluations[evaluation.scale] = evaluation

    def resolved(self, f: Frontier) -> bool:
        """Bracketed within ``rel_tol``, or certified nowhere down to ``low``, or everywhere up to ``high``."""
        if f.lo is not None and f.hi is not None:
            return f.hi / f.lo <= 1.0 + self.rel_tol
        if f.lo is None:
            return f.hi is not None and f.hi <= self.low * (1 + 1e-12)
        return f.lo >= self.high * (1 - 1e-12)

    # ------------------------------------------------------------------ one condition's next points

    def _next(self, f: Frontier) -> list[float]:
        if not f.present or self.resolved(f):
            return []
        if f.lo is not None and f.hi is not None:
            return self._inside(f)
        return self._beyond(f)

    def _inside(self, f: Frontier) -> list[float]:
        """Points inside the bracket ``(lo, hi)``: a root step, or the geometric midpoint.

        A root step follows the estimate when the root step before it, if
        any, halved the bracket (on ``log s``), or when the estimate is
        trusted (:meth:`_trusted`) and the one before it did halve; else
        the midpoint. So at most two root steps in a row fail to halve.
        """
        width = math.log(f.hi / f.lo)
        last = self._stepped.pop(f.name, None)
        streak = 0 if last is None or width <= 0.5 * last[0] else last[1] + 1  # root steps in a row not halving
        est = self._estimate(f) if self.interpolate else None
        if est is not None and (streak == 0 or (streak == 1 and self._trusted(est[1]))):
            # A root at an end (a margin of 0 there) is closed by one point on the other side.
            r = min(max(est[0], f.lo), f.hi)
            pts = self._fresh(self._closing(r, est[1], f.lo, f.hi), f.lo, f.hi)
            if pts:
                self._stepped[f.name] = (width, streak)
                return pts
        return self._fresh(_split(f.lo, f.hi, 1), f.lo, f.hi) or _split(f.lo, f.hi, 1)

    def _beyond(self, f: Frontier) -> list[float]:
        """Points below the smallest scale evaluated (certified nowhere yet) or above the largest (failing nowhere).

        A root step follows the estimate; after one that did not give a
        bracket, an estimate not trusted is doubled (on ``log s``), after two
        any estimate, and it goes at least ``factor`` beyond the range: a
        flat margin's secant would creep towards its root.
        """
        down = f.lo is None
        end = f.hi if down else f.lo
        lo, hi = (self.low, end) if down else (end, self.high)
        step = min(max(end * self.factor ** (-1 if down else 1), self.low), self.high)
        est = self._estimate(f) if self.interpolate else None
        if est is not None and (est[0] <= end if down else est[0] >= end):
            r, err = min(max(est[0], self.low), self.high), est[1]
            streak = self._stepped[f.name][1] + 1 if f.name in self._stepped else 0  # steps that fell short
            if streak >= 2 or (streak == 1 and not self._trusted(err)):
                # The last step fell short of the root: twice as far (on log s) as the estimate says, and after
                # two, at least factor beyond the range; a probe there.
                r, err = end * (r / end) ** 2, math.inf
                if streak >= 2:
                    r = min(r, step) if down else max(r, step)
                r = min(max(r, self.low), self.high)
            pts = self._fresh(self._closing(r, err, None if down else end, end if down else None), lo, hi,
                              closed=(down, not down))
            if pts:
                self._stepped[f.name] = (math.inf, streak)
                return pts
        return self._fresh([step], lo, hi, closed=(True, True))

    def _trusted(self, err: float) -> bool:
        """An estimate whose error is within ``TRUSTED`` times a pair's half-width."""
        return err <= TRUSTED * (math.sqrt(1.0 + PAIR_WIDTH * self.rel_tol) - 1.0)

    def _closing(self, r: float, err: float, lo: float | None, hi: float | None) -> list[float]:
        """Points that close the bracket around the root estimate ``r`` (relative error ``err``) in one round.

        ``lo`` (``hi``) is the certified (not certified) end on that side, or
        None. A point above ``r`` that closes the bracket with ``lo``, or
        below ``r`` with ``hi``, when there is one at least half a pair
        away from ``r``; else the pair ``r / h, r h`` (``h^2 = 1 + PAIR_WIDTH
        rel_tol``) when ``err`` is within a quarter of the pair's width, else
        ``r`` alone (its margin sharpens the next estimate).
        """
        tol = self.rel_tol
        h = math.sqrt(1.0 + PAIR_WIDTH * tol)
        above = lo * (1.0 + tol) / (1.0 + 1e-9) if lo is not None else None
        below = hi / (1.0 + tol) * (1.0 + 1e-9) if hi is not None else None
        options = []
        if above is not None and above >= r * h:
            options.append((above / r, above))
        if below is not None and below <= r / h:
            options.append((r / below, below))
        if options:
            return [max(options)[1]]
        if err <= 0.5 * (h - 1.0):
            return [r / h, r * h]
        self._probes.add(r)
        return [r]

    def _fresh(self, pts: list[float], lo: float, hi: float, closed: tuple[bool, bool] = (False, False)) -> list[float]:
        """``pts`` inside ``(lo, hi)`` (an end included if ``closed``), not evaluated, each at most once."""
        out = []
        for p in pts:
            inside = (lo <= p if closed[0] else lo < p) and (p <= hi if closed[1] else p < hi)
            if inside and p not in self.evaluations and p not in out and math.isfinite(p):
                out.append(p)
        return out

    # ------------------------------------------------------------------ the root estimate

    def _estimate(self, f: Frontier) -> tuple[float, float] | None:
        """``(r, err)``: where the margin of ``f.name`` crosses 0, and an estimate of the relative error of ``r``.

        Bracketed with usable margins at both ends: the chord through them
        (the ends only: points beyond them may lie across a jump of the
        margin); otherwise the secant through the usable margin nearest the
        evaluated range's end and the nearest other one at least
        ``BASELINE`` away (relative), whose slope must be negative; from a
        single usable margin, the line of the prior slope ``slopes[name]``.
        The quadratic through the nearest third usable margin corrects ``r``;
        ``err`` is that correction (relative) plus, for a line followed beyond
        its points, ``EXTRAPOLATION_ERROR`` times the distance (inf when there
        is no third margin). None when no margin says where the root is.
        """
        use = {s: m for s in self.evaluations if (m := self.usable_margin(f.name, s)) is not None}
        if not use:
            return None
        prior = self.slopes(f.name) if callable(self.slopes) else self.slopes.get(f.name)
        prior = prior if prior is not None and prior < 0.0 and math.isfinite(prior) else None
        chord = f.lo in use and f.hi in use and use[f.lo] > use[f.hi]
        if chord and f.hi / f.lo > MAX_BASELINE and prior is not None:
            s1 = min((f.lo, f.hi), key=lambda s: abs(use[s]))  # the end nearer the root, on the prior slope
            r = s1 - use[s1] / prior
            return (min(max(r, f.lo), f.hi), PRIOR_SLOPE_ERROR * abs(math.log(r / s1))) if r > 0.0 else None
        if chord:
            (s1, m1), (s2, m2) = (f.lo, use[f.lo]), (f.hi, use[f.hi])
            beyond = 0.0
        else:
            end = f.hi if f.lo is None else f.lo if f.hi is None else None
            pts = sorted(use, key=lambda s: (abs(math.log(s / end)), s)) if end is not None else \
                sorted(use, key=lambda s: (abs(use[s]), s))
            s1, m1 = pts[0], use[pts[0]]
            far = [s for s in pts[1:] if max(s, s1) / min(s, s1) > 1.0 + max(BASELINE, self.rel_tol)]
            if far and max(far[0], s1) / min(far[0], s1) > MAX_BASELINE and prior is not None:
                far = []  # a secant over a factor > MAX_BASELINE: the prior slope, taken near a root, is better
            if not far:
                if prior is None:
                    return None
                r = s1 - m1 / prior
                return (r, PRIOR_SLOPE_ERROR * abs(math.log(r / s1))) if r > 0.0 else None
            s2, m2 = far[0], use[far[0]]
            beyond = None  # set once r is known
        slope = (m2 - m1) / (s2 - s1)
        if not (slope < 0.0 and math.isfinite(slope)):
            return None
        r = s1 - m1 / slope
        if not (r > 0.0 and math.isfinite(r)):
            return None
        if beyond is None:
            beyond = EXTRAPOLATION_ERROR * max(0.0, math.log(max(r, s1, s2) / max(s1, s2)),
                                               math.log(min(s1, s2) / min(r, s1, s2)))
        rest = sorted((s for s in use if s not in (s1, s2)), key=lambda s: (abs(math.log(s / r)), s))
        if not rest:
            return r, math.inf
        s3, m3 = rest[0], use[rest[0]]
        curv = ((m3 - m1) / (s3 - s1) - slope) / (s3 - s2)  # the second divided difference f[s1, s2, s3]
        local = slope + curv * (2.0 * r - s1 - s2)  # the quadratic's slope at r
        if not (local < 0.0 and math.isfinite(curv)):
            return r, math.inf
        delta = -curv * (r - s1) * (r - s2) / local
        if not abs(delta) <= 0.5 * min(abs(r - s1), abs(r - s2), abs(r - s3)) or not r + delta > 0.0:
            return r, math.inf  # the quadratic disagrees too much to be a correction
        return r + delta, abs(delta) / r + beyond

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


def _split(lo: float, hi: float, parts: int) -> list[float]:
    """``parts`` points dividing ``[lo, hi]`` evenly on ``log s`` (the geometric midpoint for one)."""
    a, b = math.log(lo), math.log(hi)
    pts = [math.exp(a + (b - a) * (i + 1) / (parts + 1)) for i in range(parts)]
    return [p for p in pts if lo < p < hi]


def _drive(searches: list[_Search], run: Callable[[list[float], list[int]], list[Evaluation]],
           later: Callable[[], list[_Search]] | None = None) -> int:
    """Run ``searches`` to the end, one round at a time: every search's proposals are evaluated together.

    ``later()``, asked before each round, may return searches to add (they
    join that round). Returns the number of rounds.
    """
    rounds = 0
    while True:
        if later is not None:
            searches.extend(later())
        todo = [(k, s) for k, search in enumerate(searches) for s in search.proposals()]
        if not todo:
            return rounds
        rounds += 1
        for search in searches:
            search.rounds += 1
        results = run([s for _, s in todo], [k for k, _ in todo])
        for (k, _), ev in zip(todo, results):
            searches[k].add(ev)


def find_frontiers(evaluate: Callable[[float], Evaluation], names: Sequence[str] = CONDITIONS, *,
                   seeds: Sequence[float] = SEEDS, factor: float = 2.0,
                   low: float = 2.0 ** GRID_EXPONENTS[0], high: float = 2.0 ** GRID_EXPONENTS[1],
                   rel_tol: float = REL_TOL, interpolate: bool = True,
                   slopes: Mapping[str, float] | None = None) -> tuple[dict[str, Frontier], list[Evaluation]]:
    """The frontier of each condition for one evaluation function (sequential; for tests and scripting).

    The search of :func:`frontier` (root steps on the margins, safeguarded
    by bisection), without the files or a pool.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(scale) -> Evaluation``.
    names : sequence of str
        The conditions.
    seeds : sequence of float
        The first scales evaluated (``s = 1`` and ``1/2``).
    factor : float
        The step (> 1) beyond the evaluated range when no margin says where to go.
    low, high : float
        The range searched.
    rel_tol : float
        A bracket is closed when ``hi / lo <= 1 + rel_tol``.
    interpolate : bool
        False: plain bisection and steps by ``factor`` (the margins unused).
    slopes : mapping, optional
        Prior ``d margin / d s`` per condition.

    Returns
    -------
    frontiers : dict
        ``{name: Frontier}``.
    evaluations : list of Evaluation
        In increasing scale.
    """
    search = _Search(tuple(names), tuple(seeds), factor, low, high, rel_tol, interpolate=interpolate,
                     slopes=dict(slopes or {}))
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
        # Plain data (no control.StateSpace to convert): read as YAML text, as load_config(data) would.
        return load_config_text(yaml.safe_dump(data, sort_keys=False), source="config"), knob.change
    except ConfigError as exc:
        return None, f"{knob.change}: not a valid config ({exc})"


# --------------------------------------------------------------------------- the whole study


def frontier(config: str | Path | dict | Config, out: str | Path | None = None, reporter: Reporter | None = None,
             conditions: Sequence[str] = CONDITIONS, sensitivity: bool = True, workers: int = 1, *,
             rel_tol: float = REL_TOL, sensitivity_tol: float = SENSITIVITY_TOL, evaluator: Evaluator | None = None,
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
        Relative width of the final brackets (``hi / lo <= 1 + rel_tol``), in (0, 1); default 1e-3.
    sensitivity_tol : float
        Relative width of the brackets of the sensitivity study, in (0, 1); default 5e-2.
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
    _start_workers(workers)
    # The memo of the scale-independent proofs lives as long as this call (and the pool's workers).
    with ExitStack() as stack:
        run = _Runner(stack, workers, evaluator, reporter, names, {})
        base = _Search(names, SEEDS, 2.0, low, high, rel_tol)
        reporter.note(f"frontier: searching {', '.join(names)} for s in [2^{GRID_EXPONENTS[0]}, {high:g}] from "
                      f"s = {', '.join(f'{x:g}' for x in SEEDS)}: root steps on the margins, brackets closed to "
                      f"{rel_tol:g} relative")
        study = _Study(cfg, names, base, knobs if sensitivity else (), low, high, sensitivity_tol, reporter)
        rounds = _drive(study.searches, study.run(run), later=study.start_knobs)
        fronts = base.frontiers()
        sens = study.table(fronts) if sensitivity else None
    result = _result(cfg, names, base, fronts, sens, rel_tol)
    evs = [e for search in study.searches for e in search.evaluations.values()]
    seconds, cpu = [e.seconds for e in evs], [e.cpu_seconds for e in evs]
    result["timings"] = {"total_s": time.perf_counter() - t0, "evaluations": len(evs),
                         "evaluations_base": len(base.evaluations),
                         "evaluation_s": {"mean": sum(seconds) / len(seconds), "max": max(seconds)},
                         "evaluation_cpu_s": {"mean": sum(cpu) / len(cpu), "max": max(cpu), "total": sum(cpu)},
                         "rounds": rounds, "workers": workers}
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


#: What a frontier worker imports before its first evaluation (its forkserver's preload; no torch: nothing trains).
WORKER_PRELOAD = ("deepmpc_verify.frontier", "cvxpy")


def _start_workers(workers: int) -> None:
    """Start the processes' forkserver now, in the background, preloading :data:`WORKER_PRELOAD` (workers > 1).

    It imports while this process evaluates the first round. A forkserver
    already running (an earlier pool of this process) is kept as it is; a
    later Monte Carlo pool of this process forks from this one (its workers
    then import torch themselves: the same runs, a slower start). Its
    workers get one BLAS/OpenMP thread each, as the Monte Carlo's.
    """
    import multiprocessing as mp

    from .montecarlo import WORKER_THREAD_VARS

    if workers <= 1 or "forkserver" not in mp.get_all_start_methods():
        return
    from multiprocessing import forkserver

    mp.get_context("forkserver").set_forkserver_preload(list(WORKER_PRELOAD))
    saved = {k: os.environ.get(k) for k in WORKER_THREAD_VARS}
    for k in WORKER_THREAD_VARS:
        os.environ.setdefault(k, "1")
    try:
        forkserver.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class _Runner:
    """``runner(scales, configs, labels) -> evaluations``: the first round in this process, the others on the pool.

    With ``workers > 1`` the pool (:class:`~deepmpc_verify.montecarlo.LocalProcesses`)
    is started after the first round, which this process evaluates while
    the forkserver imports (:func:`_start_workers`); every task carries this
    process's memo of the scale-independent proofs (:mod:`certificates.memo`,
    filled by the first round), so no worker proves them again. One note
    per evaluation. Where an evaluation runs changes nothing in it: its
    proofs are deterministic and the memo returns what they would compute.
    """

    def __init__(self, stack: ExitStack, workers: int, evaluator: Evaluator, reporter: Reporter,
                 names: tuple[str, ...], store: dict) -> None:
        self.stack, self.workers, self.evaluator, self.reporter, self.names = stack, workers, evaluator, reporter, names
        self.store = store
        self.pool = None
        self.rounds = 0
        self._texts: dict[int, str] = {}

    def __call__(self, scales: list[float], configs: list[Config], labels: list[str]) -> list[Evaluation]:
        self.rounds += 1
        if self.workers <= 1 or self.rounds == 1:
            out = []
            with memoizing(self.store):
                for s, c, label in zip(scales, configs, labels):
                    out.append(self.evaluator(c, s, self.names))
                    self.reporter.note(f"frontier [{label}] {_describe(out[-1], self.names)}")
            return out
        if self.pool is None:
            from .montecarlo import LocalProcesses

            self.pool = self.stack.enter_context(LocalProcesses(self.workers))
        for c in configs:  # the configs live as long as the study: their ids are stable keys
            if id(c) not in self._texts:
                self._texts[id(c)] = config_text(c)
        memo = {k: v for k, v in self.store.items() if not str(k[0]).startswith("__")}
        tasks = [(self._texts[id(c)], s, self.names, self.evaluator, memo) for s, c in zip(scales, configs)]
        return self.pool.run(_evaluate_task, tasks, on_done=lambda k, ev: self.reporter.note(
            f"frontier [{labels[k]}] {_describe(ev, self.names)}"))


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


class _Study:
    """The base search and, once every base frontier is bracketed, the knobs' searches, in the same rounds.

    Each knob's search starts at the base frontiers as they are then (their
    certified ends, or the failing end of a frontier certified nowhere) and
    estimates its roots from its margins there and the slopes of the base
    brackets, so a knob that moves a frontier a little costs two or three
    evaluations; it runs beside the base's last rounds.
    """

    def __init__(self, cfg: Config, names: tuple[str, ...], base: _Search, knobs: Sequence[Knob], low: float,
                 high: float, tol: float, reporter: Reporter) -> None:
        self.cfg, self.names, self.base, self.knobs = cfg, names, base, tuple(knobs)
        self.low, self.high, self.tol, self.reporter = low, high, tol, reporter
        self.searches: list[_Search] = [base]
        self.configs: list[Config] = [cfg]
        self.labels: list[str] = ["base"]
        self.changes: dict[str, dict] = {}
        self.started = not self.knobs

    def run(self, runner: _Runner) -> Callable[[list[float], list[int]], list[Evaluation]]:
        def run_all(scales: list[float], which: list[int]) -> list[Evaluation]:
            return runner(scales, [self.configs[k] for k in which], [self.labels[k] for k in which])
        return run_all

    def start_knobs(self) -> list[_Search]:
        """The knobs' searches, once every base frontier is resolved or bracketed (else none yet).

        Their seeds: each base frontier's root estimate within its bracket
        (its certified end when closed, or when there is no estimate), or the
        end a frontier open on one side has.
        """
        if self.started:
            return []
        fronts = self.base.frontiers()
        if not all(self.base.resolved(f) or (f.lo is not None and f.hi is not None)
                   for f in fronts.values() if f.present):
            return []
        self.started = True
        points = set()
        for f in fronts.values():
            if not f.present or (f.lo, f.hi) == (None, None):
                continue
            if f.lo is None or f.hi is None or self.base.resolved(f):
                points.add(f.lo if f.lo is not None else f.hi)
                continue
            est = self.base._estimate(f)
            points.add(min(max(est[0], f.lo), f.hi) if est is not None else f.lo)
        seeds = _thin(sorted(points), 1.0 + self.tol / 8.0) or [1.0]
        new = []
        for knob in self.knobs:
            perturbed, change = _perturbed(self.cfg, knob)
            self.changes[knob.name] = {"change": change}
            if perturbed is None:
                self.changes[knob.name]["skipped"] = change
                continue
            new.append(_Search(self.names, tuple(seeds), 1.25, self.low, self.high, self.tol, slopes=self.slope))
            self.configs.append(perturbed)
            self.labels.append(knob.name)
        self.reporter.note(f"frontier: sensitivity of {len(new)} knobs ({', '.join(self.labels[1:])}), to "
                           f"{self.tol:g} relative, from s = {', '.join(f'{x:.6g}' for x in seeds)}")
        return new

    def slope(self, name: str) -> float | None:
        """``d margin / d s`` across the base bracket of ``name`` as it is now (the base runs on beside the knobs)."""
        return _slope(self.base, bracket(name, self.base.evaluations.values()))

    def table(self, fronts: dict[str, Frontier]) -> dict:
        """``frontier.json``'s ``sensitivity``: per knob its change, each condition's bracket and ratio, evaluations."""
        table: dict[str, dict] = {}
        count = 0
        for knob in self.knobs:
            entry = table[knob.name] = dict(self.changes.get(knob.name, {"change": knob.change}))
            if "skipped" in entry or knob.name not in self.labels:
                continue
            search = self.searches[self.labels.index(knob.name)]
            count += len(search.evaluations)
            for n, f in search.frontiers().items():
                if not fronts[n].present:
                    continue
                entry[n] = {"largest_certified": f.lo, "bracket": [f.lo, f.hi], "ratio": _ratio(f, fronts[n])}
                if f.non_monotone:
                    entry[n]["non_monotone"] = f.non_monotone
            entry["evaluations"] = [search.evaluations[s].to_dict(self.names) for s in sorted(search.evaluations)]
        return {"rel_tol": self.tol, "knobs": table, "most_sensitive": _most_sensitive(table, self.names, fronts),
                "evaluation_count": count}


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
                  "method": METHOD,
                  "monotonicity": "assumed for the bracket to be the frontier (not for its ends, each proven); "
                                  "evaluations that contradict a bracket are listed in non_monotone, margins that "
                                  "grow with s in margin_non_monotone",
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
