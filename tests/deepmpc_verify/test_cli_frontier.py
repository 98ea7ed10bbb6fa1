"""`deepmpc-verify frontier` from outside: the table and files of a real study, one-line errors."""

from __future__ import annotations

import json

import pytest
import yaml

from deepmpc_verify.cli import frontier_table
from tests.deepmpc_verify.test_cli import run_cli
from tests.deepmpc_verify.test_frontier import TINY


@pytest.mark.parametrize("args,fragment", [
    (["frontier", "missing.yaml"], "missing.yaml: no such file"),
    (["frontier", "CONFIG", "--workers", "0"], "--workers: must be at least 1"),
    (["frontier", "BAD"], "uncertainty.scale"),
])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, args, fragment):
    good = tmp_path / "tiny.yaml"
    good.write_text(yaml.safe_dump(TINY))
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**TINY, "uncertainty": {**TINY["uncertainty"], "scale": -1}}))
    args = [str(good) if a == "CONFIG" else str(bad) if a == "BAD" else a for a in args]
    out = tmp_path / "out"
    code, stdout, stderr = run_cli(*args, "--out", out, cwd=tmp_path)
    assert code == 2 and fragment in stderr and len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr
    assert not out.exists() and stdout == ""


def test_a_study_prints_the_headline_and_writes_its_files(tmp_path, monkeypatch, capsys):
    """The CLI's wiring with a fast evaluator (the real design and proof are tested in test_frontier.py)."""
    import deepmpc_verify.frontier as fr
    from deepmpc_verify.cli import main
    from tests.deepmpc_verify.test_frontier import fake_evaluator

    monkeypatch.setattr(fr, "evaluate_scale", fake_evaluator)
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(TINY))
    out = tmp_path / "out"
    assert main(["frontier", str(cfg), "--out", str(out), "--quiet"]) == 0
    stdout = capsys.readouterr().out
    data = json.loads((out / "frontier.json").read_text())
    assert (out / "frontier.png").stat().st_size > 0
    assert stdout.splitlines()[0] == data["headline"] and data["headline"].startswith("this design is certified")
    for name in ("proposition1", "direct_invariance"):
        lo, hi = data["scale"]["conditions"][name]["bracket"]
        assert name in stdout and lo < hi <= lo * 1.001  # the default relative tolerance 1e-3
    assert "constraints.u_max" in stdout and data["sensitivity"]["knobs"] and "timings" not in data
    assert main(["frontier", str(cfg), "--out", str(out), "--quiet", "--no-sensitivity", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["sensitivity"] is None and printed["scale"]["conditions"].keys() == data["scale"]["conditions"].keys()


def test_the_table_has_one_row_per_condition_and_the_knob_ratios():
    result = {
        "headline": "this design is certified up to 40.0 % of its disturbance by the direct route",
        "scale": {"conditions": {
            "direct_invariance": {"largest_certified": 0.4, "bracket": [0.4, 0.404], "verdict_at_1": "refuted",
                                  "margin_at_1": -1.5},
            "proposition1": {"largest_certified": None, "bracket": [None, 2 ** -14], "verdict_at_1": "refuted",
                             "margin_at_1": -0.2}}},
        "sensitivity": {"knobs": {"constraints.u_max": {"change": "u_max x 1.1", "direct_invariance": {"ratio": 1.09},
                                                        "proposition1": {"ratio": None}}}},
    }
    lines = frontier_table(result).splitlines()
    assert lines[0] == result["headline"]
    row = next(ln for ln in lines if ln.startswith("direct_invariance"))
    assert "0.4" in row and "[0.4, 0.404]" in row and "refuted" in row and "-1.5" in row
    assert "[—, 6.104e-05]" in next(ln for ln in lines if ln.startswith("proposition1"))
    knob = next(ln for ln in lines if ln.startswith("constraints.u_max"))
    assert "u_max x 1.1" in knob and "1.09" in knob and "—" in knob
