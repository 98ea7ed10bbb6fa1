"""The command line from outside: exit codes, one-line errors, files written."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from deepmpc_verify.cli import main


def run_cli(*args, cwd=None):
    proc = subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=600)
    return proc.returncode, proc.stdout, proc.stderr


def test_example_prints_a_loadable_config(tmp_path, capsys):
    assert main(["example", "wing-rock"]) == 0
    text = capsys.readouterr().out
    assert yaml.safe_load(text)["uncertainty"]["model"]["kind"] == "wing_rock_paper"


def test_schema_is_json(capsys):
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert "mpc" in schema["properties"]


@pytest.mark.parametrize("args,fragment", [
    (["simulate", "missing.yaml"], "missing.yaml: no such file"),
    (["simulate"], "the following arguments are required: config"),
    (["frobnicate"], "invalid choice"),
    (["simulate", "CONFIG", "--runs", "0"], "--runs: must be at least 1"),
    (["simulate", "CONFIG", "--controllers", "tube,mpc"], "--controllers: unknown controller"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, wing_rock_path, args, fragment):
    args = [str(wing_rock_path) if a == "CONFIG" else a for a in args]
    out = tmp_path / "out"
    code, stdout, stderr = run_cli(*args, "--out", out) if args[0] == "simulate" and len(args) > 1 else run_cli(*args)
    assert code == 2
    assert fragment in stderr
    assert len(stderr.strip().splitlines()) == 1
    assert "Traceback" not in stderr and stdout == ""
    assert not out.exists()


def test_bad_config_exits_2_and_writes_nothing(tmp_path, wing_rock_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(wing_rock_path.read_text().replace("theta: 0.5", "theta: -1"))
    out = tmp_path / "out"
    code, stdout, stderr = run_cli("simulate", bad, "--out", out)
    assert code == 2 and stderr.strip() == "error: adaptive.theta: must satisfy 0 < theta < 1, got -1.0"
    assert not out.exists()


def test_simulate_writes_the_contract_files(tmp_path, wing_rock_path, figures_on):
    cfg = yaml.safe_load(wing_rock_path.read_text())
    cfg["simulation"]["steps"] = 70
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    code, stdout, stderr = run_cli("simulate", path, "--out", out, "--runs", "2", "--workers", "1", "--controllers", "tube,deep", "--quiet")
    assert code == 0, stderr
    # --quiet silences the progress only: the table and the folder are results, on stdout (issue 14).
    assert stderr == ""
    assert "closed loop over runs" in stdout and stdout.rstrip().endswith(f"results in {out}/")
    sim = json.loads((out / "simulation.json").read_text())
    for name in ("tube", "deep"):
        c = sim["controllers"][name]
        assert c["runs"] == 2 and c["steps"] == 70
        for key in ("rms_state", "max_state_violation", "max_input_violation"):
            assert isinstance(c[key], float)
    run = json.loads((out / "run.json").read_text())
    assert run["timings"]["total_s"] > 0
    assert run["timings"]["controllers"]["deep"]["step_us"]["p99"] >= run["timings"]["controllers"]["deep"]["step_us"]["median"] > 0
    with np.load(out / "trajectories.npz") as npz:
        assert npz["deep/x"].shape == (2, 71, 2) and npz["tube/u_a"].shape == (2, 70, 1)
        assert np.all(npz["tube/u_a"] == 0)
        # RMS in simulation.json is recomputed from the saved states.
        rms = np.sqrt(np.mean(np.sum(npz["deep/x"] ** 2, axis=2), axis=1)).mean()
        assert rms == pytest.approx(sim["controllers"]["deep"]["rms_state"], rel=1e-12)
    for fig in ("fig_states.png", "fig_inputs.png", "fig_learned.png"):
        assert (out / fig).stat().st_size > 10_000
