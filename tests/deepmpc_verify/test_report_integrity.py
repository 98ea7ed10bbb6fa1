"""A results folder is one generation, and the report believes the verdicts, not a stored summary (classes 5 and 3).

Two real jobs: ``certify A`` (wing-rock-small, safety-certified, exit 0) into a folder, then ``certify B``
(the paper's wing rock, not certified) into a copy of it, killed with SIGKILL in its report stage by a
wrapper that replaces ``reporting.render``. From those: mixed folders made by the kill and by swapping
files by hand, each given to the real ``deepmpc-verify report DIR`` (exit 2 and one stderr line naming
the files); certificates whose stored flags are set by hand (the report follows the verdicts and says
where the flags disagree); and every file the report reads replaced by a FIFO (exit 2 without waiting,
under a timeout that fails the test if a read hangs).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import deepmpc_verify as dv
from deepmpc_verify import reporting
from deepmpc_verify.cli import main
from deepmpc_verify.output import DATA_FILES, MANIFEST, manifest_problems, write_manifest
from deepmpc_verify.requirements import evaluate
from tests.conftest import EXAMPLES

BIN = Path(sys.executable).with_name("deepmpc-verify")
CLI = [str(BIN)] if BIN.exists() else [sys.executable, "-m", "deepmpc_verify.cli"]
#: A wrapper around the real CLI whose report stage kills the process (SIGKILL: no handler, no cleanup runs).
KILL_IN_REPORT = """
import os, signal, sys
from deepmpc_verify import reporting
from deepmpc_verify.cli import main
def render(*args, **kwargs):
    os.kill(os.getpid(), signal.SIGKILL)
reporting.render = render
from deepmpc_verify.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _config(tmp: Path, example: str, steps: int) -> Path:
    cfg = yaml.safe_load((EXAMPLES / f"{example}.yaml").read_text())
    cfg["simulation"].update(steps=steps, controllers=["deep"])
    path = tmp / f"{example}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def jobs(tmp_path_factory):
    """``(A, K, tmp)``: A the folder of certify A; K a copy of it into which certify B was killed in its report stage."""
    tmp = tmp_path_factory.mktemp("integrity")
    a = tmp / "A"
    cert = dv.certify(_config(tmp, "wing-rock-small", 100), runs=1, workers=1, out=a)
    assert cert.exit_code == 0 and (a / "report.md").read_text().splitlines()[2].startswith("**CERTIFIED (safety)**")
    k = tmp / "K"
    shutil.copytree(a, k)
    (tmp / "kill.py").write_text(KILL_IN_REPORT)
    proc = subprocess.run([sys.executable, str(tmp / "kill.py"), "certify", str(_config(tmp, "wing-rock", 40)),
                           "--out", str(k), "--runs", "1", "--workers", "1", "--quiet"],
                          capture_output=True, text=True, timeout=300, cwd=tmp)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    return a, k, tmp


def _copy(src: Path, tmp: Path, name: str) -> Path:
    d = tmp / name
    shutil.copytree(src, d)
    return d


def _cli_report(d: Path, timeout: float = 120) -> tuple[int, str, str]:
    """The real CLI in a subprocess: exit code, stdout, stderr."""
    p = subprocess.run([*CLI, "report", str(d)], capture_output=True, text=True, timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def _main_report(d: Path, capsys) -> tuple[int, str, str]:
    """The CLI's ``main`` in this process (the same code path, without the interpreter's start-up)."""
    capsys.readouterr()
    code = main(["report", str(d)])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _snapshot(d: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


def _refused(d: Path, *fragments: str, capsys=None) -> str:
    """``report d`` exits 2 with one stderr line holding every fragment, and changes nothing in ``d``
    (the real CLI in a subprocess, or its ``main`` in this process with ``capsys``)."""
    before = _snapshot(d)
    code, out, err = _cli_report(d) if capsys is None else _main_report(d, capsys)
    lines = err.splitlines()
    assert code == 2 and out == "" and len(lines) == 1, (code, out, err)
    assert lines[0].startswith("error: ") and all(f in lines[0] for f in fragments), lines[0]
    assert _snapshot(d) == before
    return lines[0]


def _sha(d: Path) -> str:
    return json.loads((d / "certificate.json").read_text())["config_sha256"]


def _headline(md: str) -> str:
    return md.splitlines()[2]


# --------------------------------------------------------------------------- 5. one generation per folder


def test_a_certify_killed_in_its_report_stage_leaves_no_report_and_no_manifest_of_the_job_before(jobs):
    a, k, _ = jobs
    assert not (k / MANIFEST).exists() and not (k / "report.md").exists() and not (k / "report.html").exists()
    assert _sha(k) != _sha(a)  # B's certificate beside nothing that speaks for A


def test_the_killed_folder_is_rendered_only_as_the_second_job_and_says_no_manifest_verified_it(jobs):
    """B's five data files were all written before the kill: they are tied together (config_sha256, the
    runs' statistics, the choices), so the folder is B's, reported as B's and as not verified by a manifest."""
    _, k, tmp = jobs
    d = _copy(k, tmp, "killed-render")
    code, out, err = _cli_report(d)
    assert code == 0 and err == "", err
    md = (d / "report.md").read_text()
    assert _headline(md).startswith("**NOT CERTIFIED (safety)**") and "(exit 1)" in _headline(md)
    assert "**Not verified by a manifest**" in md and f"Config sha256 `{_sha(k)[:16]}" in md
    assert manifest_problems(d) == [f"no {MANIFEST}: the job that wrote this folder did not finish (or predates it)"]


@pytest.mark.parametrize("from_a", [("trajectories.npz", "run.json"), ("simulation.json", "trajectories.npz", "run.json"),
                                    ("run.json",), ("config.yaml",)])
def test_a_kill_between_the_data_files_leaves_a_folder_that_is_refused(jobs, from_a, capsys):
    """What a kill while B writes its files leaves (B's first files, A's last): no manifest and files of two configs."""
    a, k, tmp = jobs
    d = _copy(k, tmp, "killed-" + "-".join(from_a))
    for name in from_a:
        shutil.copy2(a / name, d / name)
    line = _refused(d, "not one job's", "no manifest.json", capsys=None if len(from_a) == 2 else capsys)
    first = from_a[0]
    assert first in line


@pytest.mark.parametrize("name", DATA_FILES)
def test_a_data_file_of_another_job_swapped_into_a_finished_folder_is_refused(jobs, name, capsys):
    a, k, tmp = jobs
    d = _copy(a, tmp, f"swapped-{name}")
    shutil.copy2(k / name, d / name)
    _refused(d, f"{name} differs from what the job that wrote manifest.json saved", "run certify again",
             capsys=None if name == "simulation.json" else capsys)


def test_a_recorded_file_missing_and_a_file_the_manifest_does_not_record_are_refused(jobs, capsys):
    a, _, tmp = jobs
    d = _copy(a, tmp, "missing")
    (d / "run.json").unlink()
    _refused(d, "run.json is missing", capsys=capsys)
    d = _copy(a, tmp, "unrecorded")
    man = json.loads((d / MANIFEST).read_text())
    del man["files"]["simulation.json"]
    (d / MANIFEST).write_text(json.dumps(man))
    _refused(d, "simulation.json is not part of the job that wrote manifest.json", capsys=capsys)


def test_a_folder_without_a_manifest_is_refused_when_its_config_is_another(jobs, capsys):
    a, k, tmp = jobs
    d = _copy(a, tmp, "legacy-other-config")
    (d / MANIFEST).unlink()
    shutil.copy2(k / "config.yaml", d / "config.yaml")
    _refused(d, "config.yaml is another config than certificate.json's", capsys=capsys)
    d = _copy(a, tmp, "legacy-intact")
    (d / MANIFEST).unlink()
    reporting.rerender(d)
    md = (d / "report.md").read_text()
    assert _headline(md).startswith("**CERTIFIED (safety)**") and "**Not verified by a manifest**" in md


def test_after_a_re_render_the_manifest_still_holds_and_the_report_is_the_same(jobs, capsys):
    a, _, tmp = jobs
    d = _copy(a, tmp, "rerender")
    before = (d / "report.md").read_text()
    (d / "report.md").unlink()
    code, out, err = _main_report(d, capsys)
    assert code == 0 and err == "" and out.splitlines() == [str(d / "report.html"), str(d / "report.md")]
    assert manifest_problems(d) == [] and (d / "report.md").read_text() == before
    assert "Not verified by a manifest" not in before


def test_a_file_swapped_while_the_report_reads_it_is_refused(jobs, monkeypatch):
    """The manifest is compared with the bytes the report read, not with the file read again later."""
    a, k, tmp = jobs
    d = _copy(a, tmp, "toctou")
    real = reporting.load_results

    def load_then_swap(directory):
        res = real(directory)
        shutil.copy2(k / "simulation.json", d / "simulation.json")
        write_manifest(d, command="certify")  # the manifest now holds B's simulation.json: the bytes read are A's
        return res

    monkeypatch.setattr(reporting, "load_results", load_then_swap)
    with pytest.raises(dv.ConfigError, match="simulation.json changed while the report read it"):
        reporting.rerender(d)


# --------------------------------------------------------------------------- 5. the verdicts, not the flags


def _forge(d: Path, change) -> None:
    """Change certificate.json by ``change(cert)`` and write a manifest for it (a forger who rewrites both)."""
    cert = json.loads((d / "certificate.json").read_text())
    change(cert)
    (d / "certificate.json").write_text(json.dumps(cert))
    write_manifest(d, command="certify")


def _claims_certified(cert: dict) -> None:
    cert["require"].update(satisfied=True, unmet=[])
    cert["all_certified"] = True
    cert["verdicts"] = {n: "certified" for n in cert["verdicts"]}
    cert["guarantee"].update(holds=True, text="From every start, for every disturbance, the state stays in X at "
                                              "every t >= 0 (forged).")


@pytest.mark.parametrize("flags", ["require", "every summary"])
def test_a_stored_satisfied_flag_does_not_make_the_headline_certified(jobs, flags, capsys):
    _, k, tmp = jobs
    d = _copy(k, tmp, f"forged-{flags.replace(' ', '-')}")
    write_manifest(d, command="certify")  # B's folder as a finished job
    _forge(d, (lambda c: c["require"].update(satisfied=True, unmet=[])) if flags == "require" else _claims_certified)
    code, _, err = _cli_report(d) if flags == "require" else _main_report(d, capsys)
    assert code == 0 and err == ""
    md = (d / "report.md").read_text()
    head = _headline(md)
    assert head.startswith("**NOT CERTIFIED (safety)**") and "(exit 1)" in head and "CERTIFIED (safety)**: every" not in md
    assert head.split(": not met: ", 1)[1].startswith("tightening; proposition1 or direct_invariance; transient; "
                                                        "consistent certificate")
    assert "<div class='banner banner-refuted'" in (d / "report.html").read_text()  # red: the certificate lies
    defects = md.split("## DEFECTS", 1)[1].split("\n## ", 1)[0]
    assert "require.satisfied says true, but the verdicts give false" in defects
    required = md.split(f"## {reporting.REQUIRE_TITLE}", 1)[1].split("\n## ", 1)[0]
    assert "**not met** (exit 1)" in required and "**met**" not in required
    guarantee = next(ln for ln in md.splitlines() if ln.startswith("**Guarantee**"))
    assert guarantee.startswith("**Guarantee**: No guarantee that the state stays in X") and "(forged)" not in md
    if flags == "every summary":
        for key in ("all_certified says true", "verdicts.theorem1 says \"certified\"", "guarantee.holds says true"):
            assert key in defects, key


def test_a_conjunction_certified_against_its_parts_and_a_transient_with_unproven_runs_are_not_believed(jobs):
    _, k, tmp = jobs
    d = _copy(k, tmp, "forged-verdicts")

    def lie(cert):
        for name in cert["conditions"]:
            cert["conditions"][name]["verdict"] = "certified"
        cert["verdicts"] = {n: "certified" for n in cert["verdicts"]}
        cert["all_certified"] = True
        cert["require"] = evaluate(cert, "safety")
        cert["guarantee"]["holds"] = True

    _forge(d, lie)
    res = reporting.load_results(d)
    assert reporting.check_generation(d, res) is None  # the forger's manifest holds: only the verdicts can tell
    md = reporting.markdown(res, {})
    assert _headline(md).startswith("**NOT CERTIFIED (safety)**")
    defects = md.split("## DEFECTS", 1)[1].split("\n## ", 1)[0]
    assert "conditions.theorem1 says certified, but its parts give refuted" in defects
    assert "conditions.transient says certified, but transient.runs has unproven runs" in defects


def test_a_consistent_certificate_whose_verdicts_meet_the_requirement_is_certified(jobs):
    """The other side: verdicts that meet it, with every summary recomputed as the tool would, give CERTIFIED
    and the certificate's own sentence of guarantee."""
    a, _, tmp = jobs
    md = (a / "report.md").read_text()  # certify's own report
    cert = json.loads((a / "certificate.json").read_text())
    assert _headline(md).startswith("**CERTIFIED (safety)**") and "(exit 0)" in _headline(md)
    assert f"**Guarantee**: {cert['guarantee']['text']}" in md and "## DEFECTS" not in md
    assert reporting.assess(cert)["exit_code"] == 0 and reporting.assess(cert)["inconsistent"] == []


def test_a_met_requirement_under_a_guarantee_that_does_not_hold_prints_no_stored_claim(jobs):
    """The requirement met (--require eventual) while the transient is not certified: no sentence claiming
    the guarantee, whatever certificate.json's guarantee says."""
    _, k, tmp = jobs
    cert = json.loads((k / "certificate.json").read_text())
    for name in ("assumption1", "assumption2", "tightening", "direct_invariance"):
        cert["conditions"][name] = {**cert["conditions"][name], "verdict": "certified", "sub_conditions": {}}
        cert["conditions"][name].pop("sound", None)
    cert["verdicts"] = {n: c["verdict"] for n, c in cert["conditions"].items()}
    cert["all_certified"] = False
    cert["require"] = evaluate(cert, "eventual")
    cert["guarantee"]["text"] = "From every start the state stays in X at every t >= 0 (a stored claim)."
    a = reporting.assess(cert)
    assert a["require"]["satisfied"] and a["exit_code"] == 0 and not a["holds"]
    assert a["guarantee"].startswith("No guarantee that the state stays in X for all t >= 0")
    md = reporting.markdown({**reporting.load_results(k), "cert": cert}, {})
    assert _headline(md).startswith("**CERTIFIED (eventual)**") and "(a stored claim)" not in md


# --------------------------------------------------------------------------- 3. no read can hang


FIFO_FILES = DATA_FILES + ("frontier.json", MANIFEST)


def test_a_fifo_in_place_of_any_file_the_report_reads_is_refused_without_waiting(jobs):
    """Every file, a FIFO with no writer: ``report`` exits 2 naming it, at once (all cases in parallel under one
    timeout: a read that waits fails the test). config.yaml also in a folder without a manifest (the legacy check)."""
    a, _, tmp = jobs
    cases = {}
    for name in FIFO_FILES + ("legacy config.yaml",):
        d = _copy(a, tmp, "fifo-" + name.replace(" ", "-"))
        target = name.split()[-1]
        if name.startswith("legacy"):
            (d / MANIFEST).unlink()
        (d / target).unlink(missing_ok=True)
        os.mkfifo(d / target)
        cases[name] = (d, target)
    # certificate.json through the real CLI; every other case through main() in one more process (each case's
    # exit code and stderr line as JSON), both at once under one timeout.
    loop = ("import contextlib, io, json, sys\n"
            "from deepmpc_verify.cli import main\n"
            "for d in sys.argv[1:]:\n"
            "    err = io.StringIO()\n"
            "    with contextlib.redirect_stderr(err):\n"
            "        code = main(['report', d])\n"
            "    print(json.dumps([d, code, err.getvalue()]), flush=True)\n")
    others = [str(d) for name, (d, _) in cases.items() if name != "certificate.json"]
    procs = [subprocess.Popen([*CLI, "report", str(cases["certificate.json"][0])], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True),
             subprocess.Popen([sys.executable, "-c", loop, *others], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)]
    try:
        out, err = procs[0].communicate(timeout=90)
        results = {str(cases["certificate.json"][0]): (procs[0].returncode, err)}
        assert out == ""
        out, err = procs[1].communicate(timeout=90)
        assert procs[1].returncode == 0, err
        results.update({d: (code, e) for d, code, e in map(json.loads, out.splitlines())})
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    for name, (d, target) in cases.items():
        code, err = results[str(d)]
        lines = err.splitlines()
        assert code == 2 and len(lines) == 1, (name, code, err)
        assert lines[0].startswith("error: ") and f"{d / target}: not a file" in lines[0], (name, lines[0])


def test_the_report_reads_trajectories_through_the_guard(jobs, tmp_path):
    """The arrays are read as bytes through read_guarded (a size limit, regular files only), then parsed."""
    a, _, _ = jobs
    arrays = reporting.read_arrays(a / "trajectories.npz")
    assert set(arrays) == {"deep"} and arrays["deep"]["x"].ndim == 3
    big = tmp_path / "trajectories.npz"
    big.write_bytes(b"PK\x03\x04" + b"\0" * 64)
    with pytest.raises(dv.ConfigError, match="trajectories.npz: damaged or not an npz archive"):
        reporting.read_arrays(big)
    os.unlink(big)
    os.mkfifo(big)
    with pytest.raises(dv.ConfigError, match="trajectories.npz: not a file"):
        reporting.read_arrays(big)  # returns at once: opened without blocking


def test_the_legacy_rule_ties_the_arrays_to_the_recorded_runs(jobs):
    """Without a manifest, a trajectories.npz whose states differ from what simulation.json summarised is not
    accepted, even of the same shape."""
    import numpy as np

    a, _, tmp = jobs
    d = _copy(a, tmp, "legacy-arrays")
    (d / MANIFEST).unlink()
    with np.load(d / "trajectories.npz") as z:
        arrays = {n: z[n] for n in z.files}
    arrays["deep/x"] = arrays["deep/x"] * 1.001
    with open(d / "trajectories.npz", "wb") as fh:
        np.savez(fh, **arrays)
    res = reporting.load_results(d)
    assert "trajectories.npz's runs of deep are not those simulation.json summarised" in reporting._legacy_problems(d, res)
    with pytest.raises(dv.ConfigError, match="trajectories.npz's runs of deep"):
        reporting.check_generation(d, res)
