"""A small mutation-testing runner: do the tests fail when the code is wrong? (issue 16)

Usage (from the repository root)::

    .venv/bin/python -m tests.mutation [--module certificates/interval_arithmetic.py ...]
        [--tests "tests/certificates/test_interval_edges.py ..."] [--max N] [--timeout S]
        [--seed K] [--only LINE[:OPERATOR] ...] [--return-none] [--json PATH] [--list]

Each target module is parsed with :mod:`ast`; every operator below that
applies to a node gives one *mutant*, a plausible one-line bug.  Mutants are
applied one at a time to a copy of the repository in a temporary directory
(``.venv`` and ``.git`` excluded), never to the working tree, and the test
selection is run there with ``pytest -x -q -p no:cacheprovider -m "not slow"``.
A mutant is *killed* when pytest fails, *survives* when it passes, and *timed
out* past ``--timeout`` seconds (counted as killed in the score: a mutant
that makes the tests hang is detected).  See docs/MUTATION.md.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The tests that should kill the mutants of a module (missing files are skipped with a warning).
DEFAULT_TESTS = {
    "certificates/interval_arithmetic.py": [
        "tests/certificates/test_interval_edges.py",
        "tests/certificates/test_enclosures.py",
        "tests/certificates/test_interval.py",
    ],
    "certificates/terminal.py": ["tests/certificates/test_terminal.py", "tests/certificates/test_interval_edges.py"],
    "certificates/rounding.py": ["tests/certificates/test_rounding.py", "tests/certificates/test_rounding_edges.py"],
    "certificates/exact.py": ["tests/certificates/test_exact.py", "tests/certificates/test_exact_edges.py"],
    "certificates/conditions.py": ["tests/certificates/test_conditions.py", "tests/certificates/test_tripwire.py"],
    "certificates/tripwire.py": ["tests/certificates/test_tripwire.py"],
    "certificates/verified.py": [
        "tests/certificates/test_verified.py",
        "tests/certificates/test_verified_core.py",
        "tests/certificates/test_verified_mutants.py",
    ],
    "deepmpc_verify/claims.py": [
        "tests/deepmpc_verify/test_claims_unit.py",
        "tests/deepmpc_verify/test_statistics.py",
    ],
    "controller/adaptive.py": ["tests/controller/test_adaptive.py", "tests/controller/test_adaptive_projection.py"],
    "certificates/tightening.py": ["tests/certificates/test_tightening.py", "tests/certificates/test_tightening_edges.py"],
    "certificates/constants.py": [
        "tests/certificates/test_constants.py",
        "tests/certificates/test_theorem1_strengthened.py",
        "tests/certificates/test_constants_edges.py",
    ],
}

PYTEST_ARGS = ["-x", "-q", "-p", "no:cacheprovider", "-m", "not slow"]
IGNORE = shutil.ignore_patterns(".venv", ".git", "__pycache__", ".hypothesis", ".pytest_cache", "*.pyc")

# --------------------------------------------------------------------------- operators

COMPARE_SWAP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq, ast.NotEq: ast.Eq}
BINOP_SWAP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.BitAnd: ast.BitOr, ast.BitOr: ast.BitAnd}
_PAIRS = [("argmin", "argmax"), ("min", "max"), ("minimum", "maximum"), ("fmin", "fmax"), ("amin", "amax"),
          ("ceil", "floor"), ("float_up", "float_down"), ("_up", "_down"), ("sqrt_up", "sqrt_down")]
NAME_SWAP = {a: b for a, b in _PAIRS} | {b: a for a, b in _PAIRS}


@dataclass
class Mutant:
    file: str
    line: int
    operator: str
    original: str
    mutated: str
    status: str = "pending"  # killed | survived | timeout | error
    seconds: float = 0.0


def _constant_variants(v):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return []
    out = [v * 10] if v != 0 else [type(v)(1)]
    if v != 0:
        out.append(type(v)(0))
    if v in (1, 2):
        out.append(type(v)(3 - v))  # 1 <-> 2 (exponents, step counts)
    return out


def _variants(node):
    """``(operator name, replacement node)`` for each mutation of ``node`` itself."""
    if isinstance(node, ast.Compare):
        for i, op in enumerate(node.ops):
            if type(op) in COMPARE_SWAP:
                ops = list(node.ops)
                ops[i] = COMPARE_SWAP[type(op)]()
                yield f"compare {type(op).__name__}->{type(ops[i]).__name__}", ast.Compare(node.left, ops, node.comparators)
    elif isinstance(node, ast.BinOp) and type(node.op) in BINOP_SWAP:
        new = BINOP_SWAP[type(node.op)]()
        yield f"binop {type(node.op).__name__}->{type(new).__name__}", ast.BinOp(node.left, new, node.right)
    elif isinstance(node, ast.BoolOp):
        new = ast.Or() if isinstance(node.op, ast.And) else ast.And()
        yield f"boolop {type(node.op).__name__}->{type(new).__name__}", ast.BoolOp(new, node.values)
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.Not, ast.Invert, ast.USub)):
        yield f"drop {type(node.op).__name__}", node.operand
    elif isinstance(node, ast.Constant):
        for c in _constant_variants(node.value):
            yield f"constant {node.value!r}->{c!r}", ast.Constant(c)
    elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load) and node.id in NAME_SWAP:
        yield f"name {node.id}->{NAME_SWAP[node.id]}", ast.Name(NAME_SWAP[node.id], ast.Load())
    elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load) and node.attr in NAME_SWAP:
        yield f"name .{node.attr}->.{NAME_SWAP[node.attr]}", ast.Attribute(node.value, NAME_SWAP[node.attr], ast.Load())


def _skipped_subtrees(tree) -> set[int]:
    """Nodes whose mutants are meaningless: docstrings, annotations, f-strings, ``__all__``."""
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                skip.add(id(first))
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            skip.update(id(a.annotation) for a in node.args.args + node.args.kwonlyargs + node.args.posonlyargs if a.annotation)
            if node.returns:
                skip.add(id(node.returns))
        if isinstance(node, ast.AnnAssign):
            skip.add(id(node.annotation))
        if isinstance(node, ast.JoinedStr):
            skip.add(id(node))
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            skip.add(id(node))
    return skip


def generate(path: str, return_none: bool = False) -> list[tuple[Mutant, str]]:
    """Every mutant of the module at ``path`` (relative to the repo) with its full mutated source."""
    src = (ROOT / path).read_text()
    data = src.encode()
    lines = src.splitlines()
    starts = [0]
    for ln in data.splitlines(keepends=True):
        starts.append(starts[-1] + len(ln))
    tree = ast.parse(src)
    skip = _skipped_subtrees(tree)
    out = []

    def visit(node):
        if id(node) in skip:
            return
        variants = list(_variants(node))
        if return_none and isinstance(node, ast.Return) and node.value is not None and not (
            isinstance(node.value, ast.Constant) and node.value.value is None
        ):
            variants.append(("return None", None))
        for op, new in variants:
            target = node.value if op == "return None" else node
            a = starts[target.lineno - 1] + target.col_offset
            b = starts[target.end_lineno - 1] + target.end_col_offset
            text = "None" if new is None else f"({ast.unparse(new)})"
            mutated = (data[:a] + text.encode() + data[b:]).decode()
            try:
                compile(mutated, path, "exec")
            except SyntaxError:
                continue
            m_line = mutated.splitlines()[node.lineno - 1]
            out.append((Mutant(path, node.lineno, op, lines[node.lineno - 1].strip(), m_line.strip()), mutated))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


# --------------------------------------------------------------------------- running


def _pytest(work: Path, tests: list[str], timeout: float) -> tuple[str, float]:
    env = dict(os.environ, PYTHONPATH=str(work), PYTHONDONTWRITEBYTECODE="1")
    t0 = time.perf_counter()
    try:
        r = subprocess.run([sys.executable, "-m", "pytest", *PYTEST_ARGS, *tests], cwd=work, env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=timeout)
        status = {0: "survived", 1: "killed"}.get(r.returncode, "error")
    except subprocess.TimeoutExpired:
        status = "timeout"
    shutil.rmtree(work / ".hypothesis", ignore_errors=True)  # no failing example carried to the next mutant
    return status, time.perf_counter() - t0


def _check_isolation(work: Path) -> None:
    """The copy's packages, not the working tree's (the venv has an editable install), are imported."""
    env = dict(os.environ, PYTHONPATH=str(work), PYTHONDONTWRITEBYTECODE="1")
    code = "import certificates, controller, deepmpc_verify as d; print(certificates.__file__, controller.__file__, d.__file__)"
    files = subprocess.run([sys.executable, "-c", code], cwd=work, env=env, capture_output=True, text=True, check=True).stdout.split()
    if not all(Path(f).resolve().is_relative_to(work.resolve()) for f in files):
        raise SystemExit(f"the copy does not shadow the working tree: {files}")


def _selected(m: Mutant, sel: str) -> bool:
    line, _, op = sel.partition(":")
    return m.line == int(line) and (not op or m.operator == op.strip())


def chosen(module: str, args) -> tuple[list, int]:
    """The mutants of ``module`` that ``--only``, ``--max`` and ``--rest`` select (in line order), and how many
    there are before ``--max``."""
    mutants = generate(module, args.return_none)
    if args.only:  # re-run chosen mutants: "LINE" or "LINE:operator text"
        mutants = [m for m in mutants if any(_selected(m[0], sel) for sel in args.only)]
    n_all = len(mutants)
    if args.max and n_all > args.max:
        # The positions random.sample picks depend on the seed and the count only: the same sample as before.
        sample = random.Random(args.seed).sample(range(n_all), args.max)
        keep = set(range(n_all)).difference(sample) if args.rest else set(sample)
        mutants = [m for k, m in enumerate(mutants) if k in keep]
    return mutants, n_all


def run_module(work: Path, module: str, tests: list[str], args) -> dict:
    mutants, n_all = chosen(module, args)
    missing = [t for t in tests if not (ROOT / t).exists()]
    if missing:
        print(f"warning: not found, skipped: {' '.join(missing)}")
    tests = [t for t in tests if t not in missing]
    target = work / module
    original = target.read_text()
    status, base = _pytest(work, tests, max(600.0, args.timeout or 0.0))
    if status != "survived":
        raise SystemExit(f"the unmutated tests do not pass for {module} ({status}): {' '.join(tests)}")
    timeout = args.timeout or max(30.0, 3.0 * base + 10.0)
    print(f"{module}: {n_all} mutants, running {len(mutants)}; tests pass unmutated in {base:.1f} s; timeout {timeout:.0f} s")
    try:
        for k, (m, src) in enumerate(mutants, 1):
            target.write_text(src)
            m.status, m.seconds = _pytest(work, tests, timeout)
            target.write_text(original)
            print(f"[{k}/{len(mutants)}] {m.status:8s} {m.file}:{m.line} {m.operator}", flush=True)
    finally:
        target.write_text(original)
    count = {s: sum(m.status == s for m, _ in mutants) for s in ("killed", "survived", "timeout", "error")}
    detected = count["killed"] + count["timeout"]
    judged = detected + count["survived"]
    return {
        "module": module, "tests": tests, "generated": n_all, "run": len(mutants), **count,
        "score": detected / judged if judged else None, "baseline_seconds": round(base, 2),
        "mutants": [asdict(m) | {"seconds": round(m.seconds, 2)} for m, _ in mutants],
    }


def report(res: dict) -> None:
    score = "n/a" if res["score"] is None else f"{100 * res['score']:.1f}%"
    print(f"\n== {res['module']}: generated {res['generated']}, run {res['run']}: killed {res['killed']}, "
          f"survived {res['survived']}, timed out {res['timeout']}, error {res['error']}; score {score}")
    for m in res["mutants"]:
        if m["status"] in ("survived", "error"):
            print(f"  {m['status'].upper()} {m['file']}:{m['line']} [{m['operator']}]\n    - {m['original']}\n    + {m['mutated']}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.mutation", description=__doc__.split("\n")[0])
    p.add_argument("--module", nargs="+", default=["certificates/interval_arithmetic.py"], help="modules to mutate (repo-relative)")
    p.add_argument("--tests", default=None, help="test selection (space separated), for every module; default DEFAULT_TESTS")
    p.add_argument("--max", type=int, default=0, help="at most N mutants per module (a seeded random sample)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sample taken by --max")
    p.add_argument("--rest", action="store_true",
                   help="with --max N: run the mutants that sample leaves out (the two runs make a full pass)")
    p.add_argument("--timeout", type=float, default=0.0, help="seconds per mutant (default 3x the unmutated run + 10, at least 30)")
    p.add_argument("--only", nargs="+", default=None, metavar="LINE[:OPERATOR]",
                   help='run only these mutants, e.g. 68 "201:compare Lt->LtE"')
    p.add_argument("--return-none", action="store_true", help="also mutate `return x` into `return None`")
    p.add_argument("--json", default=None, help="write the results to this JSON file")
    p.add_argument("--list", action="store_true", help="only list the mutants selected, run nothing")
    args = p.parse_args(argv)
    if args.list:
        for module in args.module:
            for m, _ in chosen(module, args)[0]:
                print(f"{m.file}:{m.line} [{m.operator}] {m.mutated}")
        return 0
    results = []
    with tempfile.TemporaryDirectory(prefix="mutation-") as tmp:
        work = Path(tmp) / "repo"
        shutil.copytree(ROOT, work, ignore=IGNORE, symlinks=True)
        _check_isolation(work)
        for module in args.module:
            tests = args.tests.split() if args.tests else DEFAULT_TESTS.get(module)
            if not tests:
                raise SystemExit(f"no default tests for {module}: pass --tests")
            results.append(run_module(work, module, tests, args))
            report(results[-1])
            if args.json:  # after each module, so a long run keeps what it has
                Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
