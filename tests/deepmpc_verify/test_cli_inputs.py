"""Issue 12, the CLI's inputs and outputs, each as a class: absurd counts, output paths that cannot be
written (refused before any work), user text that is not rich markup and stays on one line, damaged
results folders given to ``report``, and warnings that do not leak to stderr."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

import deepmpc_verify
from deepmpc_verify import cli, output
from deepmpc_verify.cli import MAX_RUNS, MAX_WORKERS, main
from deepmpc_verify.config import ConfigError

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deepmpc_verify" / "examples" / "wing-rock-small.yaml"


def _one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err and captured.out == ""
    return lines[0]


@pytest.fixture
def no_work(monkeypatch):
    """Any design, proof or simulation fails the test: the checks must come before the work."""
    from deepmpc_verify import pipeline

    def work(*a, **k):
        raise AssertionError("work started before the inputs were checked")

    for name in ("design", "certify", "simulate", "prove"):
        monkeypatch.setattr(pipeline, name, work)


# --------------------------------------------------------------------------- 1. counts


@pytest.mark.parametrize("command", ["certify", "simulate"])
@pytest.mark.parametrize("option,value,fragment", [
    ("--runs", "100000000000", f"--runs: must be at most {MAX_RUNS}, got 100000000000"),
    ("--runs", str(MAX_RUNS + 1), f"--runs: must be at most {MAX_RUNS}"),
    ("--workers", "100000000000", f"--workers: must be at most {MAX_WORKERS}, got 100000000000"),
    ("--workers", str(MAX_WORKERS + 1), f"--workers: must be at most {MAX_WORKERS}"),
    ("--runs", "0", "--runs: must be at least 1"),
    ("--workers", "-3", "--workers: must be at least 1"),
    ("--runs", "1e11", "argument --runs: invalid int value"),
    ("--workers", "9" * 5000, "argument --workers: invalid int value"),
])
def test_absurd_counts_are_refused_with_the_limit(tmp_path, capsys, no_work, command, option, value, fragment):
    out = tmp_path / "out"
    assert main([command, str(SMALL), "--out", str(out), option, value]) == 2
    assert fragment in _one_error_line(capsys)
    assert not out.exists()


def test_the_limits_are_in_the_help(capsys):
    for command in ("certify", "simulate"):
        assert main([command, "--help"]) == 0
        text = " ".join(capsys.readouterr().out.split())
        assert f"1 to {MAX_RUNS}" in text and f"1 to {MAX_WORKERS}" in text


# --------------------------------------------------------------------------- 2. output paths


def _case(tmp_path: Path, case: str) -> tuple[str, str]:
    """(--out argument, the fragment of the error line)."""
    (tmp_path / "file").write_text("x")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    return {
        "empty": ("", "--out: empty path"),
        "a file": (str(tmp_path / "file"), "exists and is not a folder"),
        "under a file": (str(tmp_path / "file" / "a" / "b"), "file is a file, not a folder"),
        "dangling symlink": (str(tmp_path / "dangling"), "dangling is a symbolic link to nothing"),
        "under a dangling symlink": (str(tmp_path / "dangling" / "sub"), "dangling is a symbolic link to nothing"),
        "symlink loop": (str(tmp_path / "loop"), "loop is a symbolic link to nothing"),
    }[case]


@pytest.mark.parametrize("command", ["certify", "simulate"])
@pytest.mark.parametrize("case", ["empty", "a file", "under a file", "dangling symlink", "under a dangling symlink",
                                  "symlink loop"])
def test_an_output_path_that_cannot_be_a_folder_is_refused_before_any_work(tmp_path, monkeypatch, capsys, no_work,
                                                                           command, case):
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    out, fragment = _case(tmp_path, case)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main([command, str(SMALL), "--out", out, "--quiet"]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("error: --out: ") and fragment in line
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    assert list(work.iterdir()) == []  # --out "" used to write into the working directory


@pytest.mark.parametrize("command", ["certify", "simulate"])
@pytest.mark.parametrize("err,reason", [(errno.EACCES, "Permission denied"), (errno.EROFS, "Read-only file system")])
@pytest.mark.parametrize("exists", [True, False])
def test_an_output_folder_that_cannot_be_written_is_refused_before_any_work(tmp_path, monkeypatch, capsys, no_work,
                                                                            command, err, reason, exists):
    probed = []

    def probe(folder):
        probed.append(Path(folder))
        raise OSError(err, reason)

    monkeypatch.setattr(output, "_probe", probe)
    out = tmp_path / "ro" / "out"
    if exists:
        out.mkdir(parents=True)
    else:
        (tmp_path / "ro").mkdir()
    assert main([command, str(SMALL), "--out", str(out)]) == 2
    line = _one_error_line(capsys)
    assert line.startswith(f"error: --out: {out}: not writable") and line.endswith(reason)
    assert probed == [out if exists else tmp_path / "ro"]
    assert out.exists() == exists


def test_a_real_read_only_file_system_is_refused(tmp_path):
    """A read-only tmpfs in a private mount namespace (skipped where that cannot be made)."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if shutil.which("unshare") is None:
        pytest.skip("no unshare")
    probe = subprocess.run(["unshare", "-m", "sh", "-c", f"mount -t tmpfs -o ro,size=1m tmpfs '{mnt}'"],
                           check=False, capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot mount a read-only file system here: {probe.stderr.strip()}")
    for command, out in (("certify", mnt / "out"), ("simulate", mnt), ("report", mnt)):
        args = [command, str(out)] if command == "report" else [command, str(SMALL), "--out", str(out), "--quiet"]
        script = (f"mount -t tmpfs -o ro,size=1m tmpfs '{mnt}' && "
                  f"exec {sys.executable} -m deepmpc_verify.cli " + " ".join(f"'{a}'" for a in args))
        proc = subprocess.run(["unshare", "-m", "sh", "-c", script], check=False, capture_output=True, text=True, timeout=120, cwd=ROOT)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, proc.stderr
        assert "not writable" in lines[0] and "Read-only file system" in lines[0]


def test_a_read_only_folder_is_refused_where_permissions_apply(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        try:
            (ro / "x").write_text("x")
        except PermissionError:
            pass
        else:
            pytest.skip("running as root: permissions do not stop writes (see the monkeypatched and tmpfs tests)")
        assert main(["certify", str(SMALL), "--out", str(ro / "out")]) == 2
        assert "Permission denied" in _one_error_line(capsys)
    finally:
        ro.chmod(0o755)


def test_a_result_name_taken_by_a_folder_is_refused(tmp_path, capsys, no_work):
    out = tmp_path / "out"
    (out / "certificate.json").mkdir(parents=True)
    assert main(["certify", str(SMALL), "--out", str(out)]) == 2
    assert "certificate.json is a folder" in _one_error_line(capsys)
    (out / "certificate.json").rmdir()
    (out / ".runs").write_text("x")
    assert main(["certify", str(SMALL), "--out", str(out)]) == 2
    assert ".runs is not a folder" in _one_error_line(capsys)


@pytest.mark.parametrize("error,code", [(ConfigError("late: refused"), 2), (deepmpc_verify.DesignFailure("no design"), 1),
                                        (RuntimeError("bug"), 3)])
def test_folders_created_for_the_check_are_removed_when_the_job_fails(tmp_path, monkeypatch, capsys, error, code):
    from deepmpc_verify import pipeline

    def fail(*a, **k):
        assert (tmp_path / "a" / "b" / "out").is_dir()  # created before the work
        raise error

    monkeypatch.setattr(pipeline, "certify", fail)
    assert main(["certify", str(SMALL), "--out", str(tmp_path / "a" / "b" / "out")]) == code
    capsys.readouterr()
    assert list(tmp_path.iterdir()) == []


def test_a_folder_that_existed_is_kept_when_the_job_fails(tmp_path, monkeypatch, capsys):
    from deepmpc_verify import pipeline

    monkeypatch.setattr(pipeline, "certify", lambda *a, **k: (_ for _ in ()).throw(ConfigError("late")))
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    assert main(["certify", str(SMALL), "--out", str(out)]) == 2
    capsys.readouterr()
    assert (out / "mine.txt").read_text() == "keep"


@pytest.mark.parametrize("case", ["empty", "missing", "a file", "dangling symlink", "not writable", "report.md a folder"])
def test_report_refuses_a_folder_it_cannot_use(tmp_path, monkeypatch, capsys, case):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file").write_text("x")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    (tmp_path / "res" / "report.md").mkdir(parents=True)
    (tmp_path / "ok").mkdir()
    monkeypatch.setattr(output, "_probe", lambda folder: (_ for _ in ()).throw(OSError(errno.EROFS, "Read-only file system")))
    arg, fragment = {"empty": ("", "report: empty path"), "missing": ("nope", "nope: no such results folder"),
                     "a file": ("file", "file: not a folder"), "dangling symlink": ("dangling", "dangling: a symbolic link to nothing"),
                     "not writable": ("ok", "report: ok: not writable: Read-only file system"),
                     "report.md a folder": ("res", "")}[case]
    if case == "report.md a folder":
        monkeypatch.setattr(output, "_probe", lambda folder: None)
        fragment = "report.md is a folder"
    assert main(["report", arg]) == 2
    assert fragment in _one_error_line(capsys)


# --------------------------------------------------------------------------- 3. user text: not markup, one line


@pytest.mark.parametrize("name", ["[/x]", "[bold red]loud[/bold red]", "[link=file:///etc/passwd]x[/link]", "a]b[c", "\\[/x]"])
def test_the_config_name_is_printed_as_text_not_rich_markup(capsys, monkeypatch, name):
    monkeypatch.setenv("COLUMNS", "200")
    summary = {"name": name, "controllers": {"tube": {"runs": 1, "rms_state": 0.1, "rms_state_std": 0.0,
                                                      "max_state_violation": 0.0, "max_input_violation": 0.0,
                                                      "retrainings_applied": 0}}}
    cli._print_simulation(summary, Path("out[/x]"))
    out = capsys.readouterr().out  # results go to stdout (issue 14)
    assert f"{name}: closed loop over runs" in out and "results in out[/x]/" in out


def test_simulate_with_a_markup_name_completes(tmp_path):
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["name"] = "[/x] wing [bold]rock"
    cfg["simulation"].update(steps=20, controllers=["tube"])
    path = tmp_path / "markup.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", "simulate", str(path), "--out", str(out),
                           "--runs", "1", "--workers", "1"], check=False, capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env={**os.environ, "COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr
    assert "[/x] wing [bold]rock: closed loop over runs" in proc.stdout
    assert (out / "simulation.json").exists()


@pytest.mark.parametrize("text", ["new\nline", "carriage\rreturn", "esc\x1b[31mred", "sep\u2028line", "tab\there",
                                  "fs\x1cline", "nel\x85line"])
def test_an_error_line_that_echoes_user_text_stays_one_line(tmp_path, capsys, no_work, text):
    """A config path that does not exist, an --out under a file and a report folder, all named with the text."""
    escaped = cli.one_line(text)
    assert escaped != text and escaped.isprintable()
    assert main(["certify", str(tmp_path / f"{text}.yaml")]) == 2
    line = _one_error_line(capsys)
    assert "no such file" in line and escaped in line
    f = tmp_path / f"f{text}"
    f.write_text("x")
    for command in ("certify", "simulate"):
        assert main([command, str(SMALL), "--out", str(f / "sub")]) == 2
        line = _one_error_line(capsys)
        assert "is a file, not a folder" in line and f"f{escaped}" in line
    assert main(["report", str(f)]) == 2
    assert f"f{escaped}: not a folder" in _one_error_line(capsys)


def test_any_error_message_with_a_newline_is_one_line(monkeypatch, capsys):
    from deepmpc_verify import config

    def bad(*a, **k):
        raise ConfigError("states[0]: 'roll_angle\n' is not a name\nsecond line")

    monkeypatch.setattr(config, "load_config_source", bad)
    assert main(["certify", str(SMALL)]) == 2
    assert _one_error_line(capsys) == "error: states[0]: 'roll_angle\\n' is not a name\\nsecond line"


def test_a_path_with_a_newline_is_a_valid_output_folder(tmp_path, monkeypatch, capsys):
    """A newline is a legal character of a file name: accepted, and shown escaped."""
    from deepmpc_verify import pipeline

    seen = []
    monkeypatch.setattr(pipeline, "certify", lambda cfg, **k: seen.append(k["out"]) or (_ for _ in ()).throw(ConfigError("stop")))
    out = tmp_path / "two\nlines"
    assert main(["certify", str(SMALL), "--out", str(out)]) == 2
    assert seen == [out]
    capsys.readouterr()


# --------------------------------------------------------------------------- 4. damaged results folders


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("results") / "wing-rock-small"
    deepmpc_verify.certify(str(SMALL), runs=1, workers=1, out=out)
    return out


def _snapshot(d: Path) -> dict:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(d.rglob("*"))}


def _json_edit(name, fn):
    """Change the JSON of ``name`` in place with ``fn(data)`` (its return value is ignored)."""
    def edit(d: Path):
        p = d / name
        data = json.loads(p.read_text())
        fn(data)
        p.write_text(json.dumps(data))
    return edit


def _save_one_array(d: Path):
    with open(d / "trajectories.npz", "wb") as fh:
        np.save(fh, np.zeros(3))


def _write(name, data: bytes):
    return lambda d: (d / name).write_bytes(data)


def _npz(fn):
    def edit(d: Path):
        with np.load(d / "trajectories.npz") as z:
            arrays = {k: z[k] for k in z.files}
        fn(arrays)
        with open(d / "trajectories.npz", "wb") as fh:
            np.savez(fh, **arrays)
    return edit


class _Evil:
    def __reduce__(self):
        return (os.system, ("touch /tmp/deepmpc-verify-pwned-by-npz",))


def _truncate(d: Path):
    p = d / "trajectories.npz"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _trim_member(d: Path):
    """A zip whose central directory is intact but whose first member is cut short."""
    import zipfile

    p = d / "trajectories.npz"
    with zipfile.ZipFile(p) as z:
        members = {n: z.read(n) for n in z.namelist()}
    with zipfile.ZipFile(p, "w") as z:
        for k, (n, data) in enumerate(members.items()):
            z.writestr(n, data[: len(data) // 3] if k == 0 else data)


DAMAGE = {
    # certificate.json
    "cert not json": (_write("certificate.json", b'{"name": "x",'), "certificate.json: not valid JSON"),
    "cert not utf-8": (_write("certificate.json", b"\xff\xfe{}"), "certificate.json: not UTF-8 text"),
    "cert a list": (_write("certificate.json", b"[1, 2]"), "certificate.json: wrong structure: expected an object, got a JSON array"),
    "cert a number": (_write("certificate.json", b"3"), "certificate.json: wrong structure: expected an object, got a JSON number"),
    "cert empty": (_write("certificate.json", b""), "certificate.json: not valid JSON"),
    "cert nested too deeply": (_write("certificate.json", b"[" * 200_000), "certificate.json: not valid JSON"),
    "cert missing sets": (_json_edit("certificate.json", lambda c: c.pop("sets")),
                          "certificate.json: wrong structure: the top level: missing key 'sets'"),
    "cert conditions a list": (_json_edit("certificate.json", lambda c: c.update(conditions=[1])),
                               "certificate.json: wrong structure: conditions: expected an object, got an array"),
    "cert verdict a number": (_json_edit("certificate.json", lambda c: c["conditions"]["assumption1"].update(verdict=1)),
                              "certificate.json: wrong structure: conditions.assumption1.verdict: expected a string"),
    "cert feasible a string": (_json_edit("certificate.json", lambda c: c["sets"]["tightening"].update(feasible="yes")),
                               "certificate.json: wrong structure: sets.tightening.feasible: expected a boolean"),
    "cert name null": (_json_edit("certificate.json", lambda c: c.update(name=None)),
                       "certificate.json: wrong structure: name: expected a string, got null"),
    "cert claim without statement": (_json_edit("certificate.json", lambda c: next(iter(c["simulation"]["claims"].values())).pop("statement")),
                                     "missing key 'statement'"),
    "cert X_f without Q_f": (_json_edit("certificate.json", lambda c: c["sets"]["X_f"].pop("Q_f")),
                             "wrong structure: sets.X_f: missing key 'Q_f'"),
    "cert missing": (lambda d: (d / "certificate.json").unlink(), "no certificate.json (run certify first)"),
    # simulation.json, run.json
    "sim not json": (_write("simulation.json", b"nan nan"), "simulation.json: not valid JSON"),
    "sim a list": (_write("simulation.json", b"[]"), "simulation.json: wrong structure: expected an object"),
    "sim without meta": (_json_edit("simulation.json", lambda s: s.pop("meta")),
                         "simulation.json: wrong structure: the top level: missing key 'meta'"),
    "sim runs a string": (_json_edit("simulation.json", lambda s: s["controllers"]["tube"].update(runs="1")),
                          "simulation.json: wrong structure: controllers.tube.runs: expected a number, got a string"),
    "sim x_max too short": (_json_edit("simulation.json", lambda s: s["meta"].update(x_max=[1.0])),
                            "simulation.json: wrong structure: meta.x_max: 1 values for 2 states"),
    "sim states empty": (_json_edit("simulation.json", lambda s: s["meta"].update(states=[])), "simulation.json: wrong structure"),
    "sim without a controller of the npz": (_json_edit("simulation.json", lambda s: s["controllers"].pop("deep")),
                                            "trajectories.npz: controller 'deep' is not in simulation.json"),
    "run not json": (_write("run.json", b"{'single': 'quotes'}"), "run.json: not valid JSON"),
    "run a string": (_write("run.json", b'"run"'), "run.json: wrong structure: expected an object, got a JSON string"),
    "run choices a number": (_json_edit("run.json", lambda r: r.update(choices=5)),
                             "run.json: wrong structure: choices: expected an array, got a number"),
    # trajectories.npz
    "npz object array": (_npz(lambda a: a.update({"tube/x": np.array([_Evil()], dtype=object)})),
                         "trajectories.npz: array 'tube/x' holds objects (pickled data, which is not loaded)"),
    "npz truncated": (_truncate, "trajectories.npz: damaged or not an npz archive"),
    "npz member cut short": (_trim_member, "trajectories.npz: damaged or not an npz archive"),
    "npz text": (_write("trajectories.npz", b"not an archive"), "trajectories.npz: not an npz archive"),
    "npz pickle": (_write("trajectories.npz", b"\x80\x04K\x01."), "trajectories.npz: not an npz archive"),
    "npz empty": (_write("trajectories.npz", b""), "trajectories.npz: not an npz archive (empty)"),
    "npz single array": (_save_one_array,
                         "trajectories.npz: not an npz archive (a single array)"),
    "npz strings": (_npz(lambda a: a.update({"tube/x": np.array(["a", "b"])})), "array 'tube/x' holds <U1 values, not numbers"),
    "npz bad key": (_npz(lambda a: a.update({"x": np.zeros(2)})), "array 'x' is not named controller/field"),
    "npz no arrays": (_npz(lambda a: a.clear()), "trajectories.npz: holds no arrays"),
    "npz wrong shape": (_npz(lambda a: a.update({"tube/x": a["tube/x"][:, :, :1]})),
                        "trajectories.npz: tube/x has shape (1, 401, 1), expected (runs, steps + 1, 2)"),
    "npz u_a too short": (_npz(lambda a: a.update({"deep/u_a": a["deep/u_a"][:, :5]})),
                          "trajectories.npz: deep/u_a has shape (1, 5, 1), expected (1, 400, 1)"),
    "npz without V": (_npz(lambda a: a.pop("deep/V")), "trajectories.npz: no array deep/V"),
}


@pytest.mark.parametrize("case", list(DAMAGE))
def test_report_on_a_damaged_folder_exits_2_naming_the_file_and_changes_nothing(results, tmp_path, capsys, case):
    damage, fragment = DAMAGE[case]
    d = tmp_path / "res"
    shutil.copytree(results, d)
    marker = Path("/tmp/deepmpc-verify-pwned-by-npz")
    marker.unlink(missing_ok=True)
    damage(d)
    before = _snapshot(d)
    assert main(["report", str(d)]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("error: ") and fragment in line, line
    assert _snapshot(d) == before
    assert not marker.exists()


def test_report_on_an_intact_folder_rewrites_the_same_report(results, tmp_path, capsys):
    d = tmp_path / "res"
    shutil.copytree(results, d)
    before = _snapshot(d)
    assert main(["report", str(d)]) == 0
    assert _snapshot(d)["report.md"] == before["report.md"]
    assert sorted(_snapshot(d)) == sorted(before)  # no temporary folder left behind


def test_what_the_tool_itself_writes_for_diverged_runs_is_reported(results, tmp_path, capsys):
    """A diverged run makes the rms comparison null in simulation.json: the report must take it (it refused it)."""
    d = tmp_path / "res"
    shutil.copytree(results, d)
    sim = json.loads((d / "simulation.json").read_text())
    sim["comparison"] = {k: None for k in sim["comparison"]} or {"deep_vs_tube_rms_reduction": None}
    (d / "simulation.json").write_text(json.dumps(sim))
    # The edit makes the folder another job's (report DIR refuses a folder its manifest does not vouch for): the
    # tool's own output for a diverged run is what a job that wrote it would have recorded.
    from deepmpc_verify.output import write_manifest

    assert main(["report", str(d)]) == 2
    assert "simulation.json differs" in capsys.readouterr().err
    write_manifest(d, command="certify")
    assert main(["report", str(d)]) == 0, capsys.readouterr().err
    assert "not finite" in (d / "report.md").read_text()


def test_saved_simulation_reads_the_same_checks(results, tmp_path):
    from deepmpc_verify.simulation import SimulationResult, load_arrays

    d = tmp_path / "res"
    shutil.copytree(results, d)
    assert SimulationResult.load(d).runs == 1
    (d / "simulation.json").write_text("[]")
    with pytest.raises(ConfigError, match="simulation.json: wrong structure"):
        SimulationResult.load(d)
    DAMAGE["npz object array"][0](d)
    with pytest.raises(ConfigError, match="trajectories.npz: array 'tube/x' holds objects"):
        load_arrays(d / "trajectories.npz")


# --------------------------------------------------------------------------- 5. warnings


def test_warnings_before_an_error_do_not_reach_stderr(monkeypatch, capsys):
    from deepmpc_verify import config

    def noisy(*a, **k):
        warnings.warn("overflow encountered in square", RuntimeWarning)
        np.float64(1e308) * 10  # a real numpy RuntimeWarning
        raise ConfigError("constraints.u_max: refused")

    monkeypatch.setattr(config, "load_config_source", noisy)
    env_before = os.environ.get("PYTHONWARNINGS")
    filters_before = list(warnings.filters)
    assert main(["certify", str(SMALL)]) == 2
    assert _one_error_line(capsys) == "error: constraints.u_max: refused"
    assert os.environ.get("PYTHONWARNINGS") == env_before and warnings.filters == filters_before
    # with --debug they are left to Python's filters
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        assert main(["--debug", "certify", str(SMALL)]) == 2
    assert any(issubclass(w.category, RuntimeWarning) for w in seen)
    capsys.readouterr()


def test_a_design_whose_numbers_overflow_prints_no_warning(tmp_path):
    """u_max = 1e157 overflows in the certificate (numpy RuntimeWarnings); at most the tool's own line remains."""
    text = SMALL.read_text().replace("  u_max: pi/4", "  u_max: 1e157")
    assert "1e157" in text
    path = tmp_path / "huge-u.yaml"
    path.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", "certify", str(path), "--out", str(tmp_path / "out"),
                           "--runs", "1", "--workers", "1", "--quiet"], check=False, capture_output=True, text=True, timeout=300,
                          cwd=ROOT, env={**os.environ, "PYTHONWARNINGS": "default"})
    assert proc.returncode in (1, 2), proc.stderr
    assert "Warning" not in proc.stderr and len(proc.stderr.strip().splitlines()) <= 1, proc.stderr


# --------------------------------------------------------------------------- a config path named like a shipped example

CONFIG_COMMANDS = ["certify", "simulate", "frontier"]


def test_the_examples_the_cli_lists_are_the_shipped_files():
    from deepmpc_verify.config import example_names

    assert sorted(cli.EXAMPLES) == example_names() == sorted(
        p.stem for p in (ROOT / "deepmpc_verify" / "examples").glob("*.yaml"))


@pytest.mark.parametrize("command", CONFIG_COMMANDS)
@pytest.mark.parametrize("given,written", [
    ("wing-rock-direct", "wing-rock-direct.yaml"),
    ("wing-rock-direct.yaml", "wing-rock-direct.yaml"),
    ("pendulum.yml", "pendulum.yml"),
    ("configs/wing-rock-small.yaml", "configs/wing-rock-small.yaml"),
])
def test_a_missing_config_named_like_a_shipped_example_gets_the_command_that_writes_it(
        tmp_path, monkeypatch, capsys, no_work, command, given, written):
    from deepmpc_verify.config import example_path

    monkeypatch.chdir(tmp_path)
    name = Path(given).name.rsplit(".", 1)[0] if given.endswith((".yaml", ".yml")) else Path(given).name
    assert main([command, given]) == 2
    line = _one_error_line(capsys)
    assert line == (f"error: {given}: no such file; {name!r} is a shipped example: write it with deepmpc-verify "
                    f"example {name} > {written} (installed at {example_path(name)})")
    assert Path(example_path(name)).is_file()
    assert not (tmp_path / "results").exists()
    # the command it names writes the installed example to the path the command was given
    (tmp_path / written).parent.mkdir(parents=True, exist_ok=True)
    assert main(["example", name]) == 0
    (tmp_path / written).write_text(capsys.readouterr().out)
    assert (tmp_path / written).read_text() == Path(example_path(name)).read_text()
    if written == given:
        from deepmpc_verify.config import read_config_file

        assert read_config_file(given) == Path(example_path(name)).read_text()


@pytest.mark.parametrize("command", CONFIG_COMMANDS)
def test_a_missing_config_close_to_an_example_or_a_file_beside_it_gets_the_nearest(
        tmp_path, monkeypatch, capsys, no_work, command):
    from deepmpc_verify.config import example_path

    monkeypatch.chdir(tmp_path)
    assert main([command, "wing-rock-drect.yaml"]) == 2
    assert _one_error_line(capsys) == (
        "error: wing-rock-drect.yaml: no such file; did you mean the shipped example 'wing-rock-direct'? write it with "
        f"deepmpc-verify example wing-rock-direct > wing-rock-direct.yaml (installed at {example_path('wing-rock-direct')})")
    (tmp_path / "my-design.yaml").write_text("x: 1\n")
    assert main([command, "my-desgn.yaml"]) == 2
    assert _one_error_line(capsys) == "error: my-desgn.yaml: no such file; did you mean 'my-design.yaml'?"
    assert main([command, str(tmp_path / "my-desgn.yaml")]) == 2
    assert _one_error_line(capsys) == (f"error: {tmp_path / 'my-desgn.yaml'}: no such file; "
                                       f"did you mean {str(tmp_path / 'my-design.yaml')!r}?")
    assert main([command, "nothing-like-any.yaml"]) == 2
    assert _one_error_line(capsys) == "error: nothing-like-any.yaml: no such file"


def test_the_hint_is_not_given_for_a_path_that_exists(tmp_path, monkeypatch, capsys, no_work):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "wing-rock").mkdir()
    assert main(["certify", "wing-rock"]) == 2
    assert _one_error_line(capsys) == "error: wing-rock: not a file"
    (tmp_path / "pendulum.yaml").symlink_to(tmp_path / "gone.yaml")
    assert main(["certify", "pendulum.yaml"]) == 2
    assert _one_error_line(capsys) == "error: pendulum.yaml: no such file"  # a dangling link: the user's own file


def test_an_unknown_example_name_gets_the_nearest(capsys):
    assert main(["example", "wing-rok"]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("error: example: unknown example 'wing-rok' (did you mean 'wing-rock'?); shipped: ")


def test_a_folder_of_many_files_is_not_searched(tmp_path, monkeypatch):
    from deepmpc_verify import config

    monkeypatch.setattr(config, "_MAX_SIBLINGS", 5)
    for i in range(6):
        (tmp_path / f"design{i}.yaml").write_text("x: 1\n")
    assert config.missing_config_hint(tmp_path / "design.yaml") == ""
    monkeypatch.setattr(config, "_MAX_SIBLINGS", 50)
    assert config.missing_config_hint(tmp_path / "design.yaml").startswith("; did you mean")
