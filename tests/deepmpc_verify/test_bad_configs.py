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


def test_nothing_from_a_config_runs_as_code(tmp_path):
    """The injection files would create /tmp/pwned if anything evaluated them."""
    marker = Path("/tmp/pwned")
    marker.unlink(missing_ok=True)
    for path in CORPUS:
        if "inject" in path.stem or "tag" in path.stem:
            proc = subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", "certify", str(path), "--out", str(tmp_path / path.stem)],
                                  capture_output=True, text=True, timeout=120)
            assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert not marker.exists()


def test_alias_bomb_is_refused_fast(capsys):
    import time

    bomb = next(p for p in CORPUS if "billion" in p.stem)
    t0 = time.perf_counter()
    assert main(["simulate", str(bomb)]) == 2
    assert time.perf_counter() - t0 < HANG_S
