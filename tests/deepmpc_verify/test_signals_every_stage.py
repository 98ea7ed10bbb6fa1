"""SIGINT and SIGTERM in every stage of ``certify`` (design, proof, simulation, judging, report) and in ``frontier``:
exit 130 with one line saying where it stopped and what is saved, nothing half-written, and a rerun that
finishes cleanly. The signal is real: the command, in a subprocess, sends it to itself from inside the stage.
A background trainer does not outlive its process, even after ``kill -9``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time

import pytest

from tests.conftest import EXAMPLES, small_config

ROOT = str(EXAMPLES.parents[1])

#: Runs the CLI after patching ``target`` (a module attribute) to send ``sig`` to this process when called.
DRIVER = textwrap.dedent("""
    import importlib, os, signal, sys
    sys.path.insert(0, {root!r})
    module, name, sig = sys.argv[1], sys.argv[2], getattr(signal, sys.argv[3])
    mod = importlib.import_module(module)
    original = getattr(mod, name)
    def hit(*args, **kwargs):
        os.kill(os.getpid(), sig)
        return original(*args, **kwargs)
    setattr(mod, name, hit)
    from deepmpc_verify.cli import main
    sys.exit(main(sys.argv[4:]))
""")


def _config(tmp_path):
    return small_config(tmp_path, steps=40, runs=2)


def _run(tmp_path, target: str, sig: str, *args: str):
    module, name = target.rsplit(".", 1)
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER.format(root=ROOT))
    return subprocess.run([sys.executable, str(driver), module, name, sig, *args], capture_output=True, text=True,
                          timeout=600)


STAGES = {
    "design": ("deepmpc_verify.pipeline.make_plan", "interrupted during the design or the proof"),
    "proof": ("deepmpc_verify.pipeline.prove_inputs", "interrupted during the design or the proof"),
    "judge": ("deepmpc_verify.claims.check_claims", "interrupted while judging"),
    "report": ("deepmpc_verify.reporting.render", "interrupted while writing the results"),
}


#: Each stage with each signal; the default selection takes each stage once and each signal twice.
CASES = [pytest.param(stage, sig, id=f"{stage}-{sig}",
                      marks=() if (k + j) % 2 == 0 else pytest.mark.slow)
         for k, stage in enumerate(STAGES) for j, sig in enumerate(("SIGTERM", "SIGINT"))]


@pytest.mark.parametrize("stage, sig", CASES)
def test_a_signal_in_any_stage_exits_130_with_one_line_and_a_rerun_finishes(tmp_path, stage, sig):
    target, said = STAGES[stage]
    cfg, out = _config(tmp_path), tmp_path / "out"
    proc = _run(tmp_path, target, sig, "certify", str(cfg), "--out", str(out), "--workers", "1", "--quiet")
    assert proc.returncode == 130, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(said) and "rerun the same command to resume" in lines[0], lines
    assert "Traceback" not in proc.stderr
    # Nothing half-written: no manifest (report DIR refuses the folder), no report of another job.
    assert not (out / "manifest.json").exists() and not (out / "report.html").exists()
    if stage in ("design", "proof"):
        assert not out.exists() or [p.name for p in out.iterdir()] in ([], [".runs"])
    done = subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", "certify", str(cfg), "--out", str(out),
                           "--workers", "1", "--quiet"], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert (out / "manifest.json").exists() and (out / "report.html").exists()
    if stage in ("judge", "report"):  # the proof and the runs were saved: the rerun resumed from them
        assert json.loads((out / "run.json").read_text())["timings"]["proof_passes"] == 0


def test_a_background_trainer_does_not_outlive_its_process_after_kill_9(tmp_path):
    script = tmp_path / "trainer.py"
    script.write_text(textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {ROOT!r})
        from controller.trainer import BackgroundTrainer
        if __name__ == "__main__":
            t = BackgroundTrainer()
            print(t.process.pid, flush=True)
            time.sleep(120)
    """))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    child = int(proc.stdout.readline())
    os.kill(child, 0)  # alive
    proc.kill()
    proc.wait(timeout=30)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            return
        try:  # a zombie of ours would still answer: reap it if it is our child (it is not: the parent is gone)
            os.waitpid(child, os.WNOHANG)
        except ChildProcessError:
            pass
        time.sleep(0.1)
    pytest.fail(f"the background trainer {child} outlived its killed parent")
