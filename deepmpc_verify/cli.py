"""Command line: ``deepmpc-verify certify | simulate | report | example | schema``.

Exit codes (DESIGN section 6): 0 the conditions ``certify --require``
names (default ``safety``) certified and no defect (no certified claim
violated, no tripwire breach, no diverged run); 1 completed, but a required
condition is not certified, there is a defect, or a valid design fails; 2
bad input (one line on stderr, no traceback, nothing written); 3 internal
or numerical failure.

Streams (DESIGN section 6): results go to stdout (the verdict table, the
requirement line, the claims summary, defects, the paths written;
``simulate``'s table; ``frontier``'s table; ``report``'s files; the list of
``example``); progress bars and diagnostics go to stderr (errors, the
notice about an existing ``--out``, and a one-line summary of any defect, so
that ``certify ... > log`` still shows it). ``--quiet`` silences the
progress only. ``--json`` makes stdout the JSON document alone; the
human-readable results then go to stderr (none with ``--quiet``, but the
defect summary).

Every error line is one line: user text echoed in it (paths, names) has
its control characters escaped. Output folders are checked before any
work (``_check_out``); a folder created for the check is removed again
if the job fails. Reusing an existing folder prints a notice naming the
result files the command overwrites and the other files it keeps. Python
warnings (numpy's RuntimeWarnings) are not shown unless ``--debug``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import traceback
import warnings
from contextlib import contextmanager
from importlib import resources
from pathlib import Path

from .build import DesignFailure
from .config import MAX_RUNS as MAX_CONFIG_RUNS
from .config import MAX_WORKERS
from .config import CONTROLLERS, ConfigError
from .pipeline import RESULT_FILES, WRITES, check_out_folder, check_writable, figures_wanted, os_reason

EXAMPLES = ("wing-rock", "wing-rock-small", "wing-rock-direct", "wing-rock-episodes", "pendulum", "wing-rock-nonlinear-g")

#: Upper limits of ``--runs`` (the config's own limit of ``monte_carlo.runs``) and ``--workers`` (stated in ``--help``).
MAX_RUNS = MAX_CONFIG_RUNS


#: Folders this invocation created for its output, top first (removed again if it fails).
_CREATED: list[Path] = []


def one_line(text: object) -> str:
    """``text`` with every control or line-breaking character escaped (``\\n``, ``\\x1b``, ...)."""
    s = str(text)
    if s.isprintable():
        return s
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in s)


def _err(msg: str) -> None:
    sys.stderr.write(one_line(msg.rstrip()) + "\n")


class Failure(Exception):
    """A valid input whose job fails for a stated reason (exit 1)."""


def _parse_controllers(text: str | None, default: list[str]) -> list[str]:
    if text is None:
        return list(default)
    names = [c.strip() for c in text.split(",") if c.strip()]
    bad = [c for c in names if c not in CONTROLLERS]
    if bad or not names:
        raise ConfigError(f"--controllers: unknown controller(s) {bad or text!r}; choose from {', '.join(CONTROLLERS)}")
    return list(dict.fromkeys(names))


def _default_out(config: Path) -> Path:
    return Path("results") / config.stem


def _out_folder(text: str | None, config: Path, command: str) -> Path:
    """The output folder of ``--out`` (default ``results/<config name>``), checked and created.

    A folder that exists and holds files gets a notice on stderr (:func:`reuse_notice`).
    """
    out = _default_out(config) if text is None else _path_argument("--out", text)
    existed = out.is_dir()
    _check_out(out)
    if existed:
        notice = reuse_notice(out, command)
        if notice:
            _err(notice)
    return out


def _listing(names: list[str], limit: int = 12) -> str:
    shown = ", ".join(one_line(n) for n in names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def reuse_notice(out: Path, command: str) -> str | None:
    """One line for an existing ``--out``: the result files ``command`` overwrites and the other files it keeps.

    Hidden entries (``.runs``, where interrupted runs wait to be resumed) are not listed; None for an empty folder.
    """
    try:
        names = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    except OSError:
        return None
    if not names:
        return None
    own = set(WRITES[command])
    redrawn = command == "certify"
    overwritten = [n for n in names if n in own or (redrawn and n.startswith("fig_") and n.endswith(".png"))]
    kept = [n for n in names if n not in overwritten]
    parts = [f"note: {one_line(out)} exists"]
    if overwritten:
        parts.append(f"{command} overwrites {len(overwritten)} result file{'s' if len(overwritten) != 1 else ''} "
                     f"of an earlier run ({_listing(overwritten)})")
    if kept:
        parts.append(f"keeps {len(kept)} other entr{'ies' if len(kept) != 1 else 'y'} it does not write "
                     f"({_listing(kept)})")
    return "; ".join(parts)


def _path_argument(option: str, text: str) -> Path:
    if not text:
        raise ConfigError(f"{option}: empty path")
    if "\0" in text:
        raise ConfigError(f"{option}: {one_line(text)}: a path cannot hold a NUL character")
    return Path(text)


def _check_writable(folder: Path, path: Path, option: str) -> None:
    check_writable(folder, path, option)


def _check_out(out: Path, option: str = "--out") -> None:
    """Refuse an output folder that cannot be written, before any work, then create it (:func:`~deepmpc_verify.
    output.check_out_folder`); the folders created are recorded in ``_CREATED`` so that :func:`main` removes them
    if the job fails."""
    check_out_folder(out, option, RESULT_FILES, _CREATED)


def _remove_created(code: int) -> None:
    """After a failed job: remove the folders it created (exit 2: with whatever is in them, else only if empty)."""
    for folder in reversed(_CREATED):
        if code == 2:
            shutil.rmtree(folder, ignore_errors=True)
        else:
            try:
                folder.rmdir()
            except OSError:
                pass
    _CREATED.clear()


def _positive(name: str, value: int | None, limit: int | None = None) -> None:
    if value is not None and value < 1:
        raise ConfigError(f"{name}: must be at least 1, got {value}")
    if value is not None and limit is not None and value > limit:
        raise ConfigError(f"{name}: must be at most {limit}, got {value}")


def _reporter(quiet: bool):
    from .progress import Notes, ProgressBars

    return Notes() if quiet else ProgressBars()


def cmd_simulate(args) -> int:
    """Simulate the closed loop: simulation.json, trajectories.npz, run.json and figures."""
    from . import pipeline
    from .config import check_runs, load_config_source

    _positive("--runs", args.runs, MAX_RUNS)
    _positive("--workers", args.workers, MAX_WORKERS)
    cfg, text = load_config_source(args.config)
    check_runs(cfg, args.runs)
    names = _parse_controllers(args.controllers, cfg.simulation.controllers)
    out = _out_folder(args.out, args.config, "simulate")
    pipeline.run_cache(out, cfg, names)  # .runs readable and writable, before the design (exit 2)
    plan = pipeline.design(cfg, names, text=text)
    result = pipeline.simulate(plan, args.runs, controllers=names, workers=args.workers,
                               reporter=_reporter(args.quiet), resume=out, label="simulating")
    pipeline.write_simulation(plan, result, out)
    _print_simulation(result.summary, out)
    return 0


def _print_simulation(summary: dict, out: Path) -> None:
    """The closed-loop table on stdout; user text (the config's name, the path) is ``Text``, never rich markup."""
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    tracking = all("rms_tracking" in c for c in summary["controllers"].values())
    table = Table(title=Text(f"{one_line(summary['name'])}: closed loop over runs"))
    cols = ["controller", "runs", "RMS |x|"] + (["RMS |x - x^r|"] if tracking else []) + [
        "max dist. outside X", "max excess of |u|", "retrainings"]
    for col in cols:
        table.add_column(Text(col))
    for name, c in summary["controllers"].items():
        cells = [one_line(name), str(c["runs"]), f"{c['rms_state']:.4f} ± {c['rms_state_std']:.4f}"]
        if tracking:
            cells.append(f"{c['rms_tracking']:.4f} ± {c.get('rms_tracking_std', 0.0):.4f}")
        cells += [f"{c['max_state_violation']:.3g}", f"{c['max_input_violation']:.3g}", str(c["retrainings_applied"])]
        table.add_row(*(Text(v) for v in cells))
    console = Console()
    if not console.is_terminal and "COLUMNS" not in os.environ:
        console = Console(width=160)  # a file or a pipe: no wrapping inside the cells at 80 columns
    console.print(table)
    console.print(Text(f"results in {one_line(out)}/"), soft_wrap=True)  # a path is never wrapped


def cmd_certify(args) -> int:
    """Certify a design: certificate.json, Monte Carlo, claims along trajectories, report."""
    from . import pipeline
    from .config import check_runs, load_config_source

    _positive("--runs", args.runs, MAX_RUNS)
    _positive("--workers", args.workers, MAX_WORKERS)
    confidence = pipeline.check_confidence(args.confidence)
    require = pipeline.check_require(args.require)
    cfg, text = load_config_source(args.config)
    check_runs(cfg, args.runs)
    out = _out_folder(args.out, args.config, "certify")
    cert = pipeline.certify(cfg, runs=args.runs, out=out, workers=args.workers, scheduler=args.scheduler,
                            reporter=_reporter(args.quiet), text=text, confidence=confidence, require=require)
    _print_certificate(cert, out, quiet=args.quiet, as_json=args.json)
    return cert.exit_code


def _print_certificate(cert, out: Path, quiet: bool = False, as_json: bool = False) -> None:
    """The results: defects first, then the verdict table, the claims, the requirement and where the results are.

    On stdout, and a one-line summary of any defect on stderr. With ``as_json`` stdout holds the certificate
    alone and the results go to stderr (unless ``quiet``: then only the defect summary).
    """
    lines = certificate_lines(cert, out)
    summary = defect_summary(cert, out)
    if as_json:
        sys.stdout.write(cert.to_json())
        sys.stdout.flush()
        if not quiet:
            sys.stderr.write("\n".join(lines) + "\n")
        elif summary:
            _err(summary)
        return
    sys.stdout.write("\n".join(lines) + "\n")
    sys.stdout.flush()
    if summary:
        _err(summary)


def defect_summary(cert, out: Path) -> str | None:
    """One line naming every defect and diverged run (None without any), for stderr."""
    breached, diverged, bad = cert.breaches, cert.diverged, cert.defects
    parts = []
    if breached:
        parts.append("sound sides beaten by their own witnesses: " + ", ".join(breached))
    if bad:
        parts.append("certified claims violated in simulation: " + ", ".join(bad))
    text = ("DEFECT: " + "; ".join(parts)) if parts else ""
    if diverged:
        div = "DIVERGED: " + "; ".join(f"{n} runs {r}" for n, r in diverged.items())
        text = f"{text}; {div}" if text else div
    return f"{text} (details on stdout and in {one_line(out)}/report.html)" if text else None


def certificate_lines(cert, out: Path) -> list[str]:
    """The lines of ``certify``'s results: defects, the verdict table, tightening, claims, requirement, paths."""
    data, claims = cert.data, cert.claims
    breached, diverged, bad = cert.breaches, cert.diverged, cert.defects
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
    lines.append(verdict_table(data))
    if not data["sets"]["tightening"]["feasible"]:
        lines.append(f"tightening: infeasible: {data['sets']['tightening']['reason']}")
    unc = [n for n, c in claims.items() if c.violated > c.certified_violated]
    lines.append(f"claims: {sum(c.checked for c in claims.values())} checks of {len(claims)} claims; "
                 f"defects: {len(bad)}; uncertified claims violated: {', '.join(unc) or 'none'}")
    lines.append(requirement_line(cert.requirement))
    lines.append(f"results and report in {one_line(out)}/ (report.html)")
    return lines


def requirement_line(req: dict) -> str:
    """``--require`` and its outcome, one line: what exit 0 needs and what is missing."""
    if req["satisfied"]:
        return f"required for exit 0 ({req['spec']}): met ({', '.join(req['conditions']) or 'no condition'}; no defect)"
    return f"required for exit 0 ({req['spec']}): NOT met: " + "; ".join(req["unmet"])


#: What the terminal's verdict table says each condition checks (the certificate's ``condition`` text is the full
#: statement, too long for a column); conditions not listed show the start of their own text.
CHECKS = {
    "assumption1": "lambda_max(D) <= 0 (c_f decreases on X_f), K x in U'",
    "assumption2": "|W*^(i)| <= W_bar_i (witness W* = 0), |phi| <= sigma",
    "assumption3": "|eps_j(x)| <= beta |x|^2 for some beta > 0",
    "direct_invariance": "Z \u2282 S \u2282 O' \u2229 X, S invariant (MPC law linear)",
    "tightening": "X \u2296 Z and U' \u2296 K Z nonempty",
    "transient": "each run: x_t in X, QP inactive, enters S",
}
#: Conditions whose single number is a slack (``lhs`` 0, ``rhs`` = ``margin``), and what kind of slack it is.
SLACKS = {"direct_invariance": "relative slack", "tightening": "relative slack", "transient": "smallest slack"}
#: The widest "checks" cell (longer statements are cut, with "...").
CHECKS_WIDTH = 60
#: The legend printed under the verdict table (one line).
VERDICT_LEGEND = (
    "lhs < rhs: the two sides of 'checks' on the side named (sound: proven bounds, certified when it holds there; "
    "empirical: the witnesses' values, where a sound number is missing; refuted: it fails even on the empirical "
    "side; certificate.json has both); margin = rhs - lhs; relative slack: the smallest room left as a fraction of "
    "its constraint, smallest slack: the smallest room of the proof's checks (certified when > 0)")


def _finite(v) -> bool:
    import math

    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _decisive_side(c: dict) -> str | None:
    """The side whose numbers the table shows: ``sound`` when it has both, else ``empirical`` when that has both,
    else the sound side (a bound may be missing there: ``beta``), None for a condition without sides."""
    sides = [side for side in ("sound", "empirical") if isinstance(c.get(side), dict)]
    if not sides:
        return None
    both = [side for side in sides if _finite(c[side].get("lhs")) and _finite(c[side].get("rhs"))]
    return both[0] if both else sides[0]


def _shared_row(sub: str, part: dict, conds: dict, parent: str) -> str | None:
    """The condition of the table a part of a conjunction repeats (same statement and verdict), or None."""
    top = sub.removesuffix("_condition")
    c = conds.get(top)
    if top == parent or c is None:
        return None
    return top if (c.get("verdict"), c.get("condition")) == (part.get("verdict"), part.get("condition")) else None


def _checks(name: str, c: dict) -> str:
    text = CHECKS.get(name) or str(c.get("condition") or "")
    return text if len(text) <= CHECKS_WIDTH else text[: CHECKS_WIDTH - 3].rstrip() + "..."


def verdict_row(name: str, c: dict, conds: dict | None = None, parent: str | None = None) -> dict:
    """What the verdict table shows of one condition: ``{condition, verdict, checks, lhs, rhs, margin, side}``.

    ``side`` names where the numbers come from: ``sound`` or ``empirical`` (the judged conditions:
    :func:`_decisive_side`), ``exact check`` / ``float`` (Assumption 1, by whether the decrease is proven in
    rational arithmetic), ``witness`` (Assumption 2), ``relative slack`` / ``smallest slack`` (the routes, the tube
    and the transient: their one number, in ``margin``), ``parts`` (a conjunction), ``same row`` (a part that
    repeats a condition of the table), or ``as stored``.
    """
    row = {"condition": name, "verdict": c.get("verdict"), "checks": _checks(name, c), "lhs": None, "rhs": None,
           "margin": None, "side": "as stored"}
    top = _shared_row(name, c, conds or {}, parent) if parent is not None else None
    if top is not None:
        return {**row, "checks": f"as the row {top}", "side": "same row"}
    if c.get("sub_conditions"):
        return {**row, "checks": "all its parts (below)", "side": "parts"}
    side = _decisive_side(c)
    if side is not None:
        ev = c[side]
        return {**row, "lhs": ev.get("lhs"), "rhs": ev.get("rhs"), "margin": ev.get("margin"), "side": side}
    base = name
    if base in SLACKS:
        return {**row, "margin": c.get("margin"), "side": SLACKS[base]}
    if base == "assumption1":
        return {**row, "lhs": c.get("lhs"), "rhs": c.get("rhs"), "margin": c.get("margin"),
                "side": "exact check" if c.get("exact") else "float"}
    if base == "assumption2":
        return {**row, "lhs": c.get("lhs"), "rhs": c.get("rhs"), "margin": c.get("margin"), "side": "witness"}
    if base == "assumption3":
        return {**row, "lhs": c.get("lhs"), "side": "empirical" if _finite(c.get("lhs")) else "—"}
    return {**row, "lhs": c.get("lhs"), "rhs": c.get("rhs"), "margin": c.get("margin")}


def verdict_rows(cert: dict) -> list[dict]:
    """The rows of :func:`verdict_table`: each condition, then the parts of a conjunction (indented names)."""
    conds = cert["conditions"]
    rows = []
    for name, c in conds.items():
        rows.append(verdict_row(name, c, conds))
        for sub, part in c.get("sub_conditions", {}).items():
            rows.append({**verdict_row(sub, part, conds, parent=name), "condition": f"  {sub}"})
    return rows


def verdict_table(cert: dict) -> str:
    """A plain-text table of the verdicts (for the terminal), with its legend on the last line.

    Per condition: its verdict, what it checks, and the two sides of that inequality on the side named in the
    last column (:func:`verdict_row`); a number that does not exist is ``—``.
    """
    def fmt(v):
        return "—" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))

    rows = [("condition", "verdict", "checks", "lhs", "rhs", "margin", "side")]
    for r in verdict_rows(cert):
        rows.append((r["condition"], str(r["verdict"]), r["checks"], fmt(r["lhs"]), fmt(r["rhs"]), fmt(r["margin"]),
                     r["side"]))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(r[i].ljust(widths[i]) for i in range(len(r))).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines.append(VERDICT_LEGEND)
    return "\n".join(lines)


def cmd_frontier(args) -> int:
    """The largest certified disturbance scale per condition (design and proof only): frontier.json, frontier.png."""
    from .config import load_config_source
    from .frontier import frontier

    _positive("--workers", args.workers, MAX_WORKERS)
    cfg, _ = load_config_source(args.config)
    out = _out_folder(args.out, args.config, "frontier")
    result = frontier(cfg, out=out, reporter=_reporter(args.quiet), sensitivity=not args.no_sensitivity,
                      workers=args.workers or 1)
    if args.json:
        sys.stdout.write(json.dumps({k: v for k, v in result.items() if k != "timings"}, indent=2) + "\n")
    else:
        sys.stdout.write(frontier_table(result) + "\n")
        sys.stdout.write(f"results in {one_line(out)}/ (frontier.json, frontier.png)\n")
    return 0


def frontier_table(result: dict) -> str:
    """The headline, per condition the largest certified scale and its bracket, then the sensitivity ratios."""
    def fmt(v):
        return "—" if v is None else f"{v:.4g}"

    conds = result["scale"]["conditions"]
    rows = [("condition", "largest certified s", "bracket", "verdict at s = 1", "margin at s = 1")]
    for name, c in conds.items():
        lo, hi = c["bracket"]
        rows.append((name, fmt(c["largest_certified"]), f"[{fmt(lo)}, {fmt(hi)}]", str(c.get("verdict_at_1", "—")),
                     fmt(c.get("margin_at_1"))))
    parts = [result["headline"], "", _columns(rows)]
    knobs = (result.get("sensitivity") or {}).get("knobs") or {}
    if knobs:
        sens = [("knob", "change", *(f"{n}: frontier x" for n in conds))]
        for knob, entry in knobs.items():
            sens.append((knob, entry.get("change", ""),
                         *(fmt((entry.get(n) or {}).get("ratio")) for n in conds)))
        parts += ["", _columns(sens)]
    return "\n".join(parts)


def _columns(rows: list[tuple[str, ...]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def cmd_report(args) -> int:
    """Re-render report.html and report.md from the saved results."""
    from .reporting import rerender

    directory = _path_argument("report", args.directory)
    shown = one_line(directory)
    try:
        if directory.is_symlink() and not directory.exists():
            raise ConfigError(f"{shown}: a symbolic link to nothing (dangling), not a results folder")
        if not directory.exists():
            raise ConfigError(f"{shown}: no such results folder")
        if not directory.is_dir():
            raise ConfigError(f"{shown}: not a folder")
    except OSError as exc:
        raise ConfigError(f"{shown}: cannot access ({os_reason(exc)})") from None
    _check_writable(directory, directory, "report")
    for name in ("report.md", "report.html"):
        if (directory / name).is_dir():
            raise ConfigError(f"report: {one_line(directory / name)} is a folder; the report needs that name for a file")
    rerender(directory)
    for name in ("report.html", "report.md"):
        sys.stdout.write(f"{one_line(directory / name)}\n")
    return 0


def _example_text(name: str) -> str:
    return resources.files("deepmpc_verify").joinpath("examples", f"{name}.yaml").read_text()


def example_list() -> str:
    """The shipped examples, one a line: the name to give ``example`` and the config's own ``name``."""
    import yaml

    width = max(map(len, EXAMPLES))
    lines = []
    for name in EXAMPLES:
        title = yaml.safe_load(_example_text(name)).get("name", "")
        lines.append(f"{name:<{width}}  {one_line(title)}")
    return "\n".join(lines) + "\n"


def cmd_example(args) -> int:
    """Print a shipped example config; without a name, the list of them."""
    if args.name is None:
        sys.stdout.write(example_list())
        return 0
    if args.name not in EXAMPLES:
        import difflib

        near = difflib.get_close_matches(args.name, EXAMPLES, n=1, cutoff=0.6)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise ConfigError(f"example: unknown example {args.name!r}{hint}; shipped: {', '.join(EXAMPLES)}")
    sys.stdout.write(_example_text(args.name))
    return 0


def cmd_schema(args) -> int:
    """Print the JSON Schema of the config."""
    from .config import json_schema

    sys.stdout.write(json.dumps(json_schema(), indent=2) + "\n")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line (exit 2) instead of usage text."""

    def error(self, message: str):  # type: ignore[override]
        raise ConfigError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="deepmpc-verify",
                description="Deep MPC with certificates: what a learning MPC is proven to do, what it is only seen to do, "
                            "and how far apart the two are.",
                epilog="exit codes: 0 the required conditions (certify --require, default safety) certified and no "
                       "defect; 1 completed but a required condition not certified, a defect, or a design that fails; "
                       "2 bad input; 3 internal or numerical failure")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    def common(sp, certify: bool):
        sp.add_argument("config", type=Path, help="design config (YAML)")
        sp.add_argument("--out", default=None,
                        help="output folder (default results/<config name>); checked to be writable before any work")
        sp.add_argument("--runs", type=int, default=None,
                        help=f"Monte Carlo runs per controller, 1 to {MAX_RUNS} (default monte_carlo.runs)")
        sp.add_argument("--workers", type=int, default=None,
                        help=f"local worker processes, 1 to {MAX_WORKERS} (default: the cores)")
        sp.add_argument("--quiet", action="store_true", help="no progress bars (the results still go to stdout)")
        sp.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)

    c = sub.add_parser("certify", help="certificate, Monte Carlo, claims along trajectories, report")
    common(c, True)
    c.add_argument("--scheduler", default=None, help="Dask scheduler address for the Monte Carlo runs")
    c.add_argument("--json", action="store_true",
                   help="print the certificate JSON to stdout, and nothing else there (the verdict table goes to "
                        "stderr, unless --quiet)")
    c.add_argument("--require", default="safety", metavar="safety|eventual|all|NAME,...",
                   help="what must be certified for exit 0: safety (default: assumption1, assumption2, the tightening "
                        "when a tube is derived, proposition1 or direct_invariance, and the transient of every run: "
                        "x_t in X from t = 0), eventual (safety without the transient: x_t in X once it has entered "
                        "the route's set), all (the paper's assumption1-3, proposition1, theorem1), or condition "
                        "names, comma separated; always: no defect")
    c.add_argument("--confidence", type=float, default=0.99, metavar="P",
                   help="confidence of the Clopper-Pearson bounds on what is not proven, 0 < P < 1 (default 0.99)")
    c.set_defaults(func=cmd_certify)

    f = sub.add_parser("frontier", help="largest certified disturbance scale per condition (no Monte Carlo)")
    f.add_argument("config", type=Path, help="design config (YAML)")
    f.add_argument("--out", default=None, help="output folder (default results/<config name>)")
    f.add_argument("--workers", type=int, default=None, help=f"processes evaluating scales, 1 to {MAX_WORKERS} (default 1)")
    f.add_argument("--no-sensitivity", action="store_true", help="skip the one-knob sensitivity study (u_max, W_bar, R, N)")
    f.add_argument("--json", action="store_true", help="print frontier.json to stdout instead of the table")
    f.add_argument("--quiet", action="store_true", help="no progress output (the results still go to stdout)")
    f.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    f.set_defaults(func=cmd_frontier)

    s = sub.add_parser("simulate", help="closed-loop simulation and figures")
    common(s, False)
    s.add_argument("--controllers", default=None, help="comma-separated subset of tube,shallow,deep,deep_frozen")
    s.set_defaults(func=cmd_simulate)

    r = sub.add_parser("report", help="re-render the report of a results folder (prints the files written)")
    r.add_argument("directory", help="a results folder (of certify or simulate)")
    r.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    r.set_defaults(func=cmd_report)

    e = sub.add_parser("example", help="print a shipped example config (without NAME: list them)")
    e.add_argument("name", nargs="?", default=None, metavar="NAME",
                   help=f"one of: {', '.join(EXAMPLES)}; without it, the list of examples")
    e.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    e.set_defaults(func=cmd_example)

    sc = sub.add_parser("schema", help="print the JSON Schema of the config")
    sc.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    sc.set_defaults(func=cmd_schema)
    return p


def main(argv: list[str] | None = None) -> int:
    args_list = sys.argv[1:] if argv is None else list(argv)
    debug = "--debug" in args_list
    _CREATED.clear()
    _ascii_fallback()
    from .pipeline import sigterm_as_interrupt

    # SIGTERM is handled like Ctrl-C in every stage: one line, exit 130, nothing half-written, a rerun resumes.
    with _warnings_hidden(not debug), sigterm_as_interrupt():
        code = _run(args_list, debug)
    if code != 0:
        _remove_created(code)
    return code


#: What a terminal that cannot take the tool's non-ASCII characters (``LC_ALL=C``) gets instead.
ASCII = {"\u2014": "-", "\u2013": "-", "\u2212": "-", "\u2264": "<=", "\u2265": ">=", "\u2282": "in", "\u2286": "in",
         "\u2229": "cap", "\u222a": "cup", "\u2295": "(+)", "\u2296": "(-)", "\u00b1": "+-", "\u00d7": "x",
         "\u2192": "->", "\u2026": "...", "\u2208": "in", "\u221e": "inf", "\u00b7": ".", "\u2248": "~",
         "\u2018": "'", "\u2019": "'", "\u201c": '"', "\u201d": '"', "\u00b5": "u", "\u03b8": "theta",
         "\u03b1": "alpha", "\u03b2": "beta", "\u03b3": "gamma", "\u03b5": "eps", "\u03c3": "sigma", "\u2500": "-",
         "\u2502": "|", "\u2501": "-", "\u2588": "#", "\u2591": ".", "\u2592": ":", "\u2593": "%"}


def _ascii_replace(err: UnicodeEncodeError):
    text = err.object[err.start:err.end]
    return "".join(ASCII.get(c, "?") for c in text), err.end


def _ascii_fallback() -> None:
    """Make stdout and stderr take every character the tool prints: where the stream's encoding cannot encode
    one (``LC_ALL=C PYTHONUTF8=0`` gives ASCII), it is written as its ASCII stand-in (:data:`ASCII`, else ``?``)
    instead of failing after the work is done."""
    import codecs

    try:
        codecs.lookup_error("deepmpc_ascii")
    except LookupError:
        codecs.register_error("deepmpc_ascii", _ascii_replace)
    for stream in (sys.stdout, sys.stderr):
        enc = getattr(stream, "encoding", None)
        if not enc or not hasattr(stream, "reconfigure"):
            continue
        try:
            "\u2014\u2264\u2282".encode(enc)
        except (UnicodeEncodeError, LookupError):
            try:
                stream.reconfigure(errors="deepmpc_ascii")
            except (ValueError, OSError, TypeError):
                pass


@contextmanager
def _warnings_hidden(hide: bool):
    """Python warnings off (here and, through ``PYTHONWARNINGS``, in worker processes started meanwhile)."""
    with warnings.catch_warnings():
        if not hide:
            yield
            return
        warnings.simplefilter("ignore")
        saved = os.environ.get("PYTHONWARNINGS")
        os.environ["PYTHONWARNINGS"] = "ignore"
        try:
            yield
        finally:
            if saved is None:
                os.environ.pop("PYTHONWARNINGS", None)
            else:
                os.environ["PYTHONWARNINGS"] = saved


def _run(args_list: list[str], debug: bool) -> int:
    if not [a for a in args_list if a != "--debug"]:
        # No command: the usage and the commands (on stderr, exit 2, as argparse does for a usage error).
        sys.stderr.write(build_parser().format_help())
        return 2
    try:
        args = build_parser().parse_args(args_list)
        if args.command in ("certify", "simulate", "report"):
            figures_wanted()  # a bad DEEPMPC_FIGURES is exit 2 before any work, not after it
        return int(args.func(args))
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except ConfigError as exc:
        _err(f"error: {exc}")
        return 2
    except (Failure, DesignFailure) as exc:
        _err(f"failed: {exc}")
        return 1
    except KeyboardInterrupt as exc:
        _err(str(exc) if str(exc) else "interrupted")
        return 130
    except Exception as exc:  # noqa: BLE001 - the one place that turns bugs into exit 3
        if debug:
            traceback.print_exc()
        else:
            first = str(exc).splitlines()[0] if str(exc) else ""
            _err(f"internal error: {type(exc).__name__}: {first} (run with --debug for the traceback)")
        return 3


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
