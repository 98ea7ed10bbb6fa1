"""A corpus of bad configs: each gets exit 2, one line naming what is wrong, and writes nothing."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from deepmpc_verify.cli import main

#: A guard against hangs (huge arithmetic, reading a file whole), not a speed target: speed is measured in
#: benchmarks/, and a shared machine can be slow.
HANG_S = 30.0

CORPUS = sorted((Path(__file__).parent / "bad_configs").glob("*.yaml"))


def _expect(path: Path) -> str:
    first = path.read_text().splitlines()[0]
    assert first.startswith("# expect: ")
    return first[len("# expect: "):]


def test_the_corpus_is_large_enough():
    assert len(CORPUS) >= 30


def test_the_corpus_is_numbered_without_gaps():
    numbers = sorted(int(re.match(r"(\d+)-", p.name).group(1)) for p in CORPUS)
    assert numbers == list(range(1, len(CORPUS) + 1))


@pytest.mark.parametrize("path", CORPUS, ids=[p.stem for p in CORPUS])
def test_bad_config_exits_2_with_one_line(path, tmp_path, capsys):
    out = tmp_path / "out"
    t0 = time.perf_counter()
    code = main(["certify", str(path), "--out", str(out)])
    elapsed = time.perf_counter() - t0
    captured = capsys.readouterr()
    assert code == 2
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert _expect(path) in lines[0]
    assert "Traceback" not in captured.err
    assert not out.exists()
    assert elapsed < HANG_S  # refused at validation, before any work


#: Runs ``certify`` on each path given, in this one fresh interpreter (one import, not one per file), and
#: prints one JSON line per path: the exit code, stdout and stderr of that command.
_DRIVER = """
import contextlib, io, json, sys
from deepmpc_verify.cli import main
for path, out in zip(sys.argv[1::2], sys.argv[2::2]):
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        code = main(["certify", path, "--out", out])
    print(json.dumps({"path": path, "code": code, "out": o.getvalue(), "err": e.getvalue()}), flush=True)
"""


def test_nothing_from_a_config_runs_as_code(tmp_path):
    """The injection files would create /tmp/pwned if anything evaluated them: the CLI in a fresh process."""
    import json

    marker = Path("/tmp/pwned")
    marker.unlink(missing_ok=True)
    paths = [p for p in CORPUS if "inject" in p.stem or "tag" in p.stem]
    assert len(paths) >= 10
    args = [a for p in paths for a in (str(p), str(tmp_path / p.stem))]
    proc = subprocess.run([sys.executable, "-c", _DRIVER, *args], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    results = [json.loads(line) for line in proc.stdout.splitlines()]
    assert [r["path"] for r in results] == [str(p) for p in paths]
    for r, p in zip(results, paths):
        assert r["code"] == 2 and r["out"] == "" and len(r["err"].strip().splitlines()) == 1, r
        assert _expect(p) in r["err"] and not (tmp_path / p.stem).exists()
    assert not marker.exists()


def test_alias_bomb_is_refused_fast(capsys):
    import time

    bomb = next(p for p in CORPUS if "billion" in p.stem)
    t0 = time.perf_counter()
    assert main(["simulate", str(bomb)]) == 2
    assert time.perf_counter() - t0 < HANG_S
