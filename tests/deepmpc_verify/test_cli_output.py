"""What the CLI prints where (issue 14): results on stdout, progress and diagnostics on stderr.

Also: a rerun into an existing ``--out`` says what it overwrites and keeps; result files respect the umask;
``report`` prints its files; bare ``deepmpc-verify`` prints the usage; ``example`` alone lists the examples;
the empirical beta of a noise-free plant is computed, and a failure of its LP says what failed.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import deepmpc_verify
from deepmpc_verify import cli, pipeline
from deepmpc_verify.cli import EXAMPLES, main
from tests.conftest import figures_drawn

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deepmpc_verify" / "examples" / "wing-rock-small.yaml"


def noise_free_config(folder: Path, steps: int = 120) -> Path:
    """wing-rock-small with a noise-free expression h: the plant the empirical beta LP used to fail on."""
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["uncertainty"] = {"bound": "auto", "model": {"kind": "expression", "h": ["0.02*sin(roll_angle)"],
                                                     "noise_bound": 0}}
    cfg["simulation"].update(steps=steps, controllers=["tube", "deep"])
    cfg["monte_carlo"] = {"runs": 1}
    path = folder / "noise-free.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One real certify of the noise-free plant (API), reused by the tests of what the CLI prints."""
    tmp = tmp_path_factory.mktemp("cli-output")
    path = noise_free_config(tmp)
    out = tmp / "api"
    with figures_drawn():  # the figures are among the files whose permissions are checked
        cert = deepmpc_verify.certify(path, runs=1, out=out, workers=1)
    return path, cert, out


@pytest.fixture
def fake_certify(run, monkeypatch):
    """``pipeline.certify`` returning the fixture's certificate (the CLI's printing only; nothing is written)."""
    path, cert, _ = run
    box = {"cert": cert}
    monkeypatch.setattr(pipeline, "certify", lambda *a, **k: box["cert"])
    return path, box


# --------------------------------------------------------------------------- 1. stdout and stderr


def test_certify_redirected_to_a_file_captures_the_results(run, tmp_path):
    """``certify ... > log``: the verdict table, the claims, the requirement and the path are in the log."""
    path, _, _ = run
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", "certify", str(path), "--out", str(out),
                           "--runs", "1", "--workers", "1"], capture_output=True, text=True, timeout=600, cwd=ROOT,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].split() == ["condition", "verdict", "checks", "lhs", "rhs", "margin", "side"]
    assert cli.VERDICT_LEGEND in lines
    assert any(line.startswith("claims: ") for line in lines)
    assert any(line.startswith("required for exit 0 (safety): met") for line in lines)
    assert lines[-1] == f"results and report in {out}/ (report.html)"
    # stderr holds the progress bars only: no result line.
    assert "Monte Carlo runs" in proc.stderr
    assert "required for exit 0" not in proc.stderr and "condition" not in proc.stderr


def test_quiet_silences_the_progress_only(fake_certify, tmp_path, capsys):
    path, box = fake_certify
    assert main(["certify", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    assert captured.out == "\n".join(cli.certificate_lines(box["cert"], tmp_path / "out")) + "\n"
    assert "required for exit 0 (safety): met" in captured.out


@pytest.mark.parametrize("quiet", [False, True])
def test_json_puts_the_certificate_alone_on_stdout(fake_certify, tmp_path, capsys, quiet):
    path, box = fake_certify
    assert main(["certify", str(path), "--out", str(tmp_path / "out"), "--json", *(["--quiet"] if quiet else [])]) == 0
    captured = capsys.readouterr()
    assert captured.out == box["cert"].to_json()
    assert json.loads(captured.out)["schema"] == "deepmpc-verify/certificate/v1"
    # The human-readable results go to stderr, unless --quiet.
    assert ("required for exit 0" in captured.err) is not quiet
    assert captured.err == ("" if quiet else "\n".join(cli.certificate_lines(box["cert"], tmp_path / "out")) + "\n")


def _with_defect(cert):
    data = copy.deepcopy(cert.data)
    data["simulation"]["defects"] = ["ua_bound"]
    data["simulation"]["diverged_runs"] = {"deep": [0]}
    data["require"] = {**data["require"], "satisfied": False, "unmet": ["no defect: ua_bound violated"]}
    return dataclasses.replace(cert, data=data)


@pytest.mark.parametrize("flags", [[], ["--quiet"], ["--json", "--quiet"]])
def test_a_defect_is_a_result_on_stdout_and_one_line_on_stderr(fake_certify, tmp_path, capsys, flags):
    path, box = fake_certify
    box["cert"] = _with_defect(box["cert"])
    assert main(["certify", str(path), "--out", str(tmp_path / "out"), *flags]) == 1
    captured = capsys.readouterr()
    err = captured.err.splitlines()
    assert len(err) == 1
    assert err[0].startswith("DEFECT: certified claims violated in simulation: ua_bound; DIVERGED: deep runs [0]")
    assert err[0].endswith(f"(details on stdout and in {tmp_path / 'out'}/report.html)")
    if "--json" in flags:
        assert json.loads(captured.out)["simulation"]["defects"] == ["ua_bound"]
    else:
        assert captured.out.startswith("DIVERGED: the closed loop left every bound in deep runs [0]")
        assert "DEFECT: certified claims violated in simulation: ua_bound (" in captured.out


def test_simulate_table_goes_to_stdout(capsys, monkeypatch):
    monkeypatch.delenv("COLUMNS", raising=False)  # a pipe without a width: 160 columns, nothing wraps
    summary = {"name": "plant", "controllers": {"deep": {
        "runs": 2, "rms_state": 0.1, "rms_state_std": 0.01, "rms_tracking": 0.05, "rms_tracking_std": 0.002,
        "max_state_violation": 0.0, "max_input_violation": 0.0, "retrainings_applied": 3}}}
    cli._print_simulation(summary, Path("res"))
    captured = capsys.readouterr()
    assert captured.err == ""
    assert "plant: closed loop over runs" in captured.out and "results in res/" in captured.out
    assert "0.0500 ± 0.0020" in captured.out  # the tracking error beside |x|


def test_the_results_path_is_one_line_on_a_narrow_terminal(capsys, monkeypatch):
    """A long --out on a 40-column terminal: the table may wrap, the path line does not (users copy it)."""
    monkeypatch.setenv("COLUMNS", "40")
    summary = {"name": "plant", "controllers": {"tube": {
        "runs": 1, "rms_state": 0.1, "rms_state_std": 0.0, "max_state_violation": 0.0, "max_input_violation": 0.0,
        "retrainings_applied": 0}}}
    out = Path("a") / ("long-folder-name-" * 4) / "out"
    cli._print_simulation(summary, out)
    assert capsys.readouterr().out.splitlines()[-1] == f"results in {out}/"


# --------------------------------------------------------------------------- 1b. the verdict table says what it shows


def _fmt(v) -> str:
    return "—" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))


def _table_cells(table: str) -> tuple[list[str], dict[str, list[list[str]]], str]:
    """The header, the rows by condition name (a part of a conjunction as ``"  name"``; a part's name may repeat:
    the parts of two conjunctions), the legend."""
    import re

    lines = table.splitlines()
    header = re.split(r"\s{2,}", lines[0].strip())
    assert set(lines[1].replace(" ", "")) == {"-"}
    rows: dict[str, list[list[str]]] = {}
    for line in lines[2:-1]:
        cells = re.split(r"\s{2,}", line.strip())
        assert len(cells) == len(header), line
        rows.setdefault(("  " if line.startswith("  ") else "") + cells[0], []).append(cells)
    return header, rows, lines[-1]


def test_the_verdict_table_shows_each_conditions_decisive_side_with_the_certificates_numbers(run):
    """Every number of the table is the certificate's, of the side the row names: the sound side when it has both
    numbers (as the report quotes it), else the empirical side; the routes, the tube and the transient show only
    their slack, and say which kind."""
    _, cert, _ = run
    data = cert.data
    header, rows, legend = _table_cells(cli.verdict_table(data))
    assert header == ["condition", "verdict", "checks", "lhs", "rhs", "margin", "side"]
    assert legend == cli.VERDICT_LEGEND
    col = {name: i for i, name in enumerate(header)}
    for name, c in data["conditions"].items():
        (cells,) = rows[name]
        assert cells[col["verdict"]] == c["verdict"]
        shown = [cells[col[k]] for k in ("lhs", "rhs", "margin")]
        if isinstance(c.get("sound"), dict):
            sound, emp = c["sound"], c["empirical"]
            side = "sound" if all(isinstance(sound[k], float) and np.isfinite(sound[k]) for k in ("lhs", "rhs")) else (
                "empirical" if all(isinstance(emp[k], float) and np.isfinite(emp[k]) for k in ("lhs", "rhs")) else "sound")
            assert cells[col["side"]] == side, name
            assert shown == [_fmt(c[side][k]) for k in ("lhs", "rhs", "margin")], name
        elif name in ("direct_invariance", "tightening", "transient"):
            assert shown == ["—", "—", _fmt(c.get("margin"))], name  # no constant lhs of 0: only the slack
            assert cells[col["side"]] == ("smallest slack" if name == "transient" else "relative slack")
        elif c.get("sub_conditions"):
            assert shown == ["—"] * 3 and cells[col["side"]] == "parts"
    # Proposition 1 on its sound side: the numbers the report quotes, not the empirical ones.
    p1 = data["conditions"]["proposition1"]
    (cells,) = rows["proposition1"]
    assert cells[col["lhs"]] == _fmt(p1["sound"]["lhs"]) and cells[col["checks"]] == p1["condition"]
    # The parts of a conjunction that repeat a row of the table point to it; the others show their own sides.
    for name, c in data["conditions"].items():
        for sub, part in c.get("sub_conditions", {}).items():
            top = sub.removesuffix("_condition")
            if top != name and top in data["conditions"] and data["conditions"][top]["condition"] == part.get("condition"):
                assert any(r[col["checks"]] == f"as the row {top}" for r in rows["  " + sub]), sub
            elif isinstance(part.get("sound"), dict):
                side = cli.verdict_row(sub, part)["side"]
                assert side in ("sound", "empirical")
                assert any([r[col[k]] for k in ("lhs", "rhs", "margin", "side")] ==
                           [_fmt(part[side][k]) for k in ("lhs", "rhs", "margin")] + [side] for r in rows["  " + sub]), sub


def _judged(verdict, sound, empirical, text="w'_max < c1 c / (c2 c3)"):
    def side(lhs, rhs):
        return {"lhs": lhs, "rhs": rhs, "margin": None if lhs is None or rhs is None else rhs - lhs,
                "holds": None if lhs is None or rhs is None else lhs < rhs}

    chosen = side(*empirical) if verdict == "refuted" else side(*sound)
    return {"verdict": verdict, "condition": text, "lhs": chosen["lhs"], "rhs": chosen["rhs"],
            "margin": chosen["margin"], "sound": side(*sound), "empirical": side(*empirical)}


def test_the_verdict_table_takes_the_sound_side_even_where_the_certificate_headline_is_empirical():
    """A refuted condition stores its empirical numbers as lhs/rhs: the table shows the sound side (0.04306, the
    report's), and names it; without a sound number, the empirical side, named."""
    cert = {"conditions": {
        "proposition1": _judged("refuted", (0.0430647599008024, 0.000127812630179795),
                                (0.04266633754489243, 0.00012782696053793477)),
        "other": _judged("inconclusive", (None, 0.5), (0.25, 0.5), text="x < y"),
        "tightening": {"verdict": "certified", "condition": "X (-) Z ...", "lhs": 0.0, "rhs": 0.209, "margin": 0.209},
    }}
    _, rows, _ = _table_cells(cli.verdict_table(cert))
    assert rows["proposition1"][0][3:] == ["0.04306", "0.0001278", "-0.04294", "sound"]
    assert rows["other"][0][2:] == ["x < y", "0.25", "0.5", "0.25", "empirical"]
    assert rows["tightening"][0][3:] == ["—", "—", "0.209", "relative slack"]


def _printed_strings_of_cli() -> list[str]:
    """Every string literal of cli.py but its docstrings: what the command line can print."""
    import ast

    tree = ast.parse((ROOT / "deepmpc_verify" / "cli.py").read_text())
    docs = {id(node.body[0].value) for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body
            and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant)}
    return [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)
            and id(n) not in docs]


def test_nothing_the_cli_prints_speaks_of_a_target_or_of_issues(run, capsys):
    """The output speaks of the design, its conditions and files: never of "the target" or of issues (of a
    tracker)."""
    import re

    words = re.compile(r"\btargets?\b|\bissues?\b", re.IGNORECASE)
    assert not [t for t in _printed_strings_of_cli() if words.search(t)]
    _, cert, out = run
    printed = ["\n".join(cli.certificate_lines(cert, out)), str(cli.defect_summary(cert, out))]
    for command in ([], ["certify"], ["simulate"], ["frontier"], ["report"], ["example"], ["schema"]):
        assert main([*command, "--help"]) == 0
        printed.append(capsys.readouterr().out)
    assert main(["example"]) == 0
    printed.append(capsys.readouterr().out)
    for text in printed:
        assert not words.search(text), words.search(text)


# --------------------------------------------------------------------------- 2. an existing --out


def test_a_rerun_into_an_existing_folder_says_what_it_overwrites_and_keeps(fake_certify, tmp_path, capsys):
    path, _ = fake_certify
    out = tmp_path / "out"
    assert main(["certify", str(path), "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().err == ""  # a new folder: no notice
    for name in ("certificate.json", "report.html", "fig_phase.png", "fig_projection_1_3.png"):
        (out / name).write_text("old")
    (out / "notes.txt").write_text("mine")
    (out / "frontier.json").write_text("{}")
    (out / ".runs").mkdir()
    assert main(["certify", str(path), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [(f"note: {out} exists; certify overwrites 4 result files of an earlier run (certificate.json, "
                    "fig_phase.png, fig_projection_1_3.png, report.html); keeps 2 other entries it does not write "
                    "(frontier.json, notes.txt)")]
    # Only the notice: the files stay until the job writes its own.
    assert (out / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("command,overwritten,kept", [
    ("simulate", ["fig_states.png", "simulation.json"], ["certificate.json", "frontier.json", "notes.txt"]),
    ("frontier", ["frontier.json"], ["certificate.json", "fig_states.png", "notes.txt", "simulation.json"]),
    ("certify", ["certificate.json", "fig_states.png", "simulation.json"], ["frontier.json", "notes.txt"]),
])
def test_the_notice_names_each_commands_own_files(tmp_path, command, overwritten, kept):
    for name in ("certificate.json", "simulation.json", "fig_states.png", "frontier.json", "notes.txt"):
        (tmp_path / name).write_text("x")
    note = cli.reuse_notice(tmp_path, command)
    files = "result file" if len(overwritten) == 1 else "result files"
    assert note.startswith(f"note: {tmp_path} exists; {command} overwrites ")
    assert f"overwrites {len(overwritten)} {files} of an earlier run ({', '.join(overwritten)})" in note
    assert f"keeps {len(kept)} other entries it does not write ({', '.join(kept)})" in note
    assert cli.reuse_notice(tmp_path / "nothing", command) is None
    (tmp_path / "empty").mkdir()
    assert cli.reuse_notice(tmp_path / "empty", command) is None


def test_a_bad_input_into_an_existing_folder_is_still_one_line(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "certificate.json").write_text("old")
    bad = tmp_path / "bad.yaml"
    bad.write_text(SMALL.read_text().replace("theta: 0.5", "theta: 2"))
    assert main(["certify", str(bad), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.err == "error: adaptive.theta: must satisfy 0 < theta < 1, got 2.0\n" and captured.out == ""
    assert (out / "certificate.json").read_text() == "old"


# --------------------------------------------------------------------------- 3. the umask


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002, 0o027])
def test_result_files_get_the_mode_the_umask_gives(tmp_path, mask):
    from deepmpc_verify.output import current_umask, write_json

    old = os.umask(mask)
    try:
        assert current_umask() == mask
        path = write_json(tmp_path / "x" / "a.json", {"a": 1})
        again = write_json(path, {"a": 2})  # replacing a file: the new one gets the same mode
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
    assert stat.S_IMODE(again.stat().st_mode) == 0o666 & ~mask
    assert json.loads(path.read_text()) == {"a": 2}
    assert [p.name for p in path.parent.iterdir()] == ["a.json"]  # no temporary file left


def test_certify_writes_its_folder_with_the_umask(run):
    from deepmpc_verify.output import current_umask

    _, _, out = run
    mode = 0o666 & ~current_umask()
    files = [p for p in out.iterdir() if p.is_file()]
    assert {p.name for p in files} >= {"certificate.json", "report.html", "trajectories.npz", "fig_states.png"}
    for p in files:
        assert stat.S_IMODE(p.stat().st_mode) == mode, p.name


# --------------------------------------------------------------------------- 4. report, bare command, example


def test_report_prints_the_files_it_wrote(run, tmp_path, capsys):
    _, _, out = run
    d = tmp_path / "res"
    shutil.copytree(out, d)
    assert main(["report", str(d)]) == 0
    captured = capsys.readouterr()
    assert captured.out.splitlines() == [str(d / "report.html"), str(d / "report.md")]
    assert captured.err == ""


@pytest.mark.parametrize("argv", [[], ["--debug"]])
def test_bare_command_prints_the_usage_on_stderr_and_exits_2(argv):
    proc = subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", *argv], capture_output=True, text=True,
                          timeout=120, cwd=ROOT, check=False)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.startswith("usage: deepmpc-verify")
    for command in ("certify", "simulate", "frontier", "report", "example", "schema"):
        assert command in proc.stderr
    assert "Traceback" not in proc.stderr


def test_example_without_a_name_lists_the_examples(capsys):
    assert main(["example"]) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert [line.split()[0] for line in lines] == list(EXAMPLES) and captured.err == ""
    # each line: the name to give, then the config's own name
    for line, name in zip(lines, EXAMPLES):
        assert main(["example", name]) == 0
        title = yaml.safe_load(capsys.readouterr().out)["name"]
        assert line.split(None, 1)[1] == title


# --------------------------------------------------------------------------- 5. the empirical beta


def test_the_empirical_beta_of_a_noise_free_plant_is_computed(run):
    _, cert, _ = run
    beta = cert.data["constants"]["beta"]
    observed = cert.data["simulation"]["observed"]["beta"]
    assert observed["value"] is not None and observed["value"] > 0
    assert beta["empirical"] == observed["value"]
    assert "empirical: min over W* of max |h - W*^T phi| / |x|^2 over" in beta["method"]
    # The returned W* attains the value.
    assert observed["max_ratio_at_W_star"] == pytest.approx(observed["value"], rel=1e-6)


def test_the_beta_lp_is_solved_where_x_squared_is_below_highs_smallest_entry():
    """States with |x|^2 down to 1e-14 (HiGHS drops entries below 1e-9 and called the unscaled LP infeasible).

    phi = [1] (the bias feature only) and h_t = +-b0 |x_t|^2 in pairs at the same |x_t|: any W* other than 0
    raises one of a pair, so the exact minimum of max |h_t - W^T phi_t| / |x_t|^2 is b0.
    """
    import numpy as np

    from deepmpc_verify.observed import _fit_beta

    b0 = 3.7
    r2 = np.repeat(np.logspace(-14, -2, 13), 2)
    h = (b0 * r2 * np.tile([1.0, -1.0], 13))[:, None]
    fit = _fit_beta(h, np.ones((r2.size, 1)), r2)
    # Rows divided by |x_t|: exact to rounding (the unscaled LP is off by about 1e-7 relative here).
    assert fit["value"] == pytest.approx(b0, rel=1e-9)
    assert np.max(np.abs(fit["residual"][:, 0]) / r2) == pytest.approx(b0, rel=1e-9)


def test_a_failed_beta_lp_says_what_failed(run, monkeypatch):
    import scipy.optimize

    from deepmpc_verify.observed import empirical_beta

    _, cert, _ = run
    arr = cert.simulation.arrays["deep"]
    level = cert.data["constants"]["c"]["sound"]

    class Infeasible:
        status, x, message = 2, None, "The problem is infeasible. (HiGHS Status 8)"

    monkeypatch.setattr(scipy.optimize, "linprog", lambda *a, **k: Infeasible())
    beta = empirical_beta(cert.plan, "deep", arr, level)
    assert beta["value"] is None
    method = beta["method"]
    assert method.startswith("none: the LP min beta s.t. |h_t - W*^T phi_t| <= beta |x_t|^2 over ")
    assert "failed: HiGHS highs reported the problem infeasible (The problem is infeasible. (HiGHS Status 8)); " \
           "HiGHS highs-ipm reported the problem infeasible" in method
    assert "It is feasible (W* = 0 gives beta = " in method and "|x_t|^2 ranges over [" in method
    # judged with it, the certificate says so in constants.beta.method
    from certificates.certificate import judge

    data = judge(cert.proof, beta)
    assert data["constants"]["beta"]["empirical"] is None
    assert "empirical: none: the LP min beta" in data["constants"]["beta"]["method"]


def test_no_simulated_point_in_the_region_is_said(run):
    from deepmpc_verify.observed import empirical_beta

    _, cert, _ = run
    arr = cert.simulation.arrays["deep"]
    beta = empirical_beta(cert.plan, "deep", arr, level=-1.0)
    assert beta["value"] is None
    assert beta["method"].startswith("none: nothing to fit, no state of the 1 simulated runs of deep lies in "
                                     "X_c_hat(0) = {V_m <= -1} at t >= N_g = 80")
    zero = {**arr, "x": np.zeros_like(arr["x"])}
    beta = empirical_beta(cert.plan, "deep", zero, cert.data["constants"]["c"]["sound"])
    assert beta["value"] is None and "are the origin, where |h - W*^T phi| / |x|^2 is undefined" in beta["method"]


# --------------------------------------------------------------------------- 6. the benchmarks command


@pytest.mark.parametrize("certify_s,code", [(12.0, 0), (45.0, 1)])
def test_benchmarks_print_a_header_and_exit_1_on_a_missed_target(tmp_path, monkeypatch, capsys, certify_s, code):
    """Section (b) with its measurements replaced: the table, its header, and the exit code follow the targets."""
    from benchmarks import run as bench

    monkeypatch.setattr(bench, "certificate_time", lambda text, repeat: {"median_s": 4.0, "plan_median_s": 1.0,
                                                                         "repeat": repeat})
    monkeypatch.setattr(bench, "certify_wall", lambda runs, workers, repeat, tmp: {
        "median_s": certify_s, "runs": runs, "workers": workers, "repeat": repeat})
    monkeypatch.setattr(bench, "governor_time", lambda text, n: {
        "compiled_first_s": 0.05, "compiled_median_s": 0.008, "rebuilt_median_s": 0.16,
        "max_relative_cost_difference": 1e-15, "starts": n, "horizon": 80})
    assert bench.main(["--quick", "--skip", "a,c,d,e", "--out", str(tmp_path)]) == code
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert lines[0].split() == ["measure", "value", "target", "status"] and set(lines[1]) == {"-"}
    assert lines[2].startswith("certificate of the paper's config") and lines[2].endswith("MET")
    assert lines[3].endswith("MET" if code == 0 else "MISSED")
    assert [ln.split()[-1] for ln in lines[6:8]] == ["MET", "MET"] and " 20x " in lines[6]
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["targets"]["all_met"] is (code == 0)
    if code:
        assert captured.err == "targets missed (1): certify, paper config, 20 runs, 2 workers (s)\n"
        assert saved["targets"]["missed"] == ["certify, paper config, 20 runs, 2 workers (s)"]
    else:
        assert captured.err == ""


def test_benchmark_growth_fits_use_at_least_four_sizes():
    from benchmarks import run as bench

    assert len(bench.GROWTH_D) >= 4 and len(bench.QUICK_GROWTH_D) >= 4
    assert len(bench.GROWTH_N) >= 4 and len(bench.QUICK_GROWTH_N) >= 4
    fit = bench.fit_exponent([2, 3, 4, 6], [5 * d**1.5 for d in (2, 3, 4, 6)])
    assert fit["exponent"] == pytest.approx(1.5) and fit["r_squared"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="at least 4 sizes, got 2"):
        bench.fit_exponent([2, 4], [1.0, 2.0])
