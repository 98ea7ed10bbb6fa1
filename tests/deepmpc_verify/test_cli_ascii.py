"""A terminal that takes only ASCII (``LC_ALL=C PYTHONUTF8=0``): every line is printed, with ASCII stand-ins for
the tool's other characters, and the exit code is the result's (not 3 from an encoding error at the end)."""

from __future__ import annotations

import os
import subprocess
import sys

from deepmpc_verify.cli import ASCII, _ascii_replace
from tests.conftest import small_config


def test_the_stand_ins_are_ascii_and_unknown_characters_become_a_question_mark():
    assert all(v.isascii() and v for v in ASCII.values())
    err = UnicodeEncodeError("ascii", "a \u2014 b \u2264 \u2603", 2, 3, "ordinal not in range")
    assert _ascii_replace(err) == ("-", 3)
    err = UnicodeEncodeError("ascii", "\u2264\u2603", 0, 2, "ordinal not in range")
    assert _ascii_replace(err) == ("<=?", 2)


def test_certify_under_an_ascii_locale_prints_everything_and_exits_as_the_result_says(tmp_path):
    path = small_config(tmp_path, steps=90, runs=1)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("LC_", "LANG", "PYTHONIOENCODING", "PYTHONUTF8"))}
    env.update(LC_ALL="C", PYTHONUTF8="0")
    proc = subprocess.run([sys.executable, "-c", "import sys; from deepmpc_verify.cli import main; sys.exit(main())", "certify", str(path), "--out", str(tmp_path / "out"),
                           "--runs", "1", "--workers", "1", "--quiet"], capture_output=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")
    out = proc.stdout.decode("ascii")  # nothing but ASCII reached the terminal
    assert "required for exit 0 (safety): met" in out and "results and report in" in out
    assert "Traceback" not in proc.stderr.decode("ascii")
    assert (tmp_path / "out" / "report.html").read_text(encoding="utf-8")  # the files stay UTF-8
