"""The Monte Carlo does not depend on how the caller's code is run.

The README's API call (``dv.certify(..., runs=2, workers=2, out=...)``)
with no ``if __name__ == "__main__"`` guard, run as a script, as a module
(``python -m``), with ``python -c``, from stdin (``python -``), from a
notebook-style ``__main__`` without a file (what IPython installs), and
inside a pytest test. CPython's forkserver and spawn workers used to run
the caller's main module again (``multiprocessing.spawn.prepare``): a
script without a guard started the whole job again in every worker, stdin
could not be found; every way ended in ``a worker process died twice``.
Each way is a subprocess with 2 worker processes and 2 runs of a tiny
config; each must exit with the certificate's exit code, write the
certificate, print the body's line once (no worker ran it again), and all
must write the same ``certificate.json``. And with ``workers=1`` the runs
are in the caller's own process, whose background trainer (a spawned
process) ran the script again too: it must not.

The subprocesses run at the same time (one fixture starts them all).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

from tests.conftest import small_config

ROOT = Path(__file__).resolve().parents[2]


def _body(cfg: Path, out: Path) -> str:
    """The README's example, without a guard."""
    return textwrap.dedent(f"""\
        import json
        import deepmpc_verify as dv

        print("BODY RUNS", flush=True)
        cert = dv.certify({str(cfg)!r}, runs=2, workers=2, out={str(out)!r})
        print("RESULT " + json.dumps({{"exit_code": cert.exit_code, "runs": cert.simulation.runs,
                                      "proposition1": cert.verdicts["proposition1"]}}), flush=True)
        """)


NOTEBOOK = """\
import sys, types
# What IPython does: the code runs in a module named __main__ that has no file and no spec.
main = types.ModuleType("__main__")
sys.modules["__main__"] = main
code = open(sys.argv[1]).read()
exec(compile(code, "<cell>", "exec"), main.__dict__)
"""


TRAINER_BODY = """\
import json
import deepmpc_verify as dv

print("BODY RUNS", flush=True)
cert = dv.certify({cfg!r}, runs=1, workers=1)
events = cert.simulation.run_info["training_events"]["deep"][0]
print("TRAINER " + json.dumps(sorted({{e["status"] for e in events}})), flush=True)
raise SystemExit(cert.exit_code)
"""


def _start(way: str, tmp: Path, cfg: Path) -> tuple[subprocess.Popen, Path, str | None]:
    out = tmp / f"out-{way}"
    body = _body(cfg, out)
    stdin = None
    if way == "trainer":  # in this process (one worker), with a background trainer: a spawned process of its own
        (tmp / "api_trainer.py").write_text(TRAINER_BODY.format(cfg=str(_background(cfg))))
        args = [sys.executable, "api_trainer.py"]
    elif way == "script":
        (tmp / "api_script.py").write_text(body + "raise SystemExit(cert.exit_code)\n")
        args = [sys.executable, "api_script.py"]
    elif way == "module":
        (tmp / "api_module.py").write_text(body + "raise SystemExit(cert.exit_code)\n")
        args = [sys.executable, "-m", "api_module"]
    elif way == "dash_c":
        args = [sys.executable, "-c", body + "raise SystemExit(cert.exit_code)\n"]
    elif way == "stdin":
        args, stdin = [sys.executable, "-"], body + "raise SystemExit(cert.exit_code)\n"
    elif way == "notebook":
        (tmp / "cell.py").write_text(body + "raise SystemExit(cert.exit_code)\n")
        (tmp / "kernel.py").write_text(NOTEBOOK)
        args = [sys.executable, "-m", "kernel", "cell.py"]
    else:  # pytest, by its console script (its __main__ is a file)
        (tmp / "test_api_in_pytest.py").write_text(
            "def test_certify():\n" + textwrap.indent(body, "    ") + "    assert cert.exit_code == 0\n")
        script = Path(sys.executable).with_name("pytest")
        launcher = [str(script)] if script.exists() else [sys.executable, "-m", "pytest"]
        args = [*launcher, "-q", "-s", "-p", "no:cacheprovider", "-p", "no:xdist", "--rootdir", str(tmp),
                "test_api_in_pytest.py"]
    proc = subprocess.Popen(args, cwd=tmp, stdin=subprocess.PIPE if stdin is not None else subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if stdin is not None:
        proc.stdin.write(stdin)
        proc.stdin.close()
        proc.stdin = None  # written and closed: communicate() has nothing more to send
    return proc, out, stdin


def _tiny(tmp: Path) -> Path:
    return small_config(tmp, steps=30, runs=2, name="tiny.yaml")


def _background(cfg: Path) -> Path:
    """The tiny config with the background trainer (retraining at steps 10 and 20), paced 5x real time."""
    data = yaml.safe_load(cfg.read_text())
    data["network"].update(trainer="background", retrain_every=10, training_delay=2,
                           buffer={"p_max": 20, "p0": 10, "selection": "svd"})
    data["simulation"]["realtime_factor"] = 5
    path = cfg.with_name("background.yaml")
    path.write_text(yaml.safe_dump(data))
    return path


def _run_all(tmp: Path, ways: tuple[str, ...]) -> dict:
    """The ways started at once; ``{way: (returncode, stdout, stderr, out)}`` once each has ended."""
    cfg = _tiny(tmp)
    started = {}
    for way in ways:
        d = tmp / way
        d.mkdir()
        started[way] = _start(way, d, cfg)
    results = {}
    try:
        for way, (proc, out, _) in started.items():
            stdout, stderr = proc.communicate(timeout=600)
            results[way] = (proc.returncode, stdout, stderr, out)
    finally:
        for proc, _, _ in started.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
    return results


#: The two ways that failed before (a script without a guard; stdin), unmarked; the others (which either failed
#: the same way, ``-m``, or guard against a regression) are slow: each subprocess takes ~10 s of CPU.
FAST = ("script", "stdin", "trainer")
SLOW = ("module", "dash_c", "notebook", "pytest")


@pytest.fixture(scope="module")
def fast(tmp_path_factory):
    return _run_all(tmp_path_factory.mktemp("api-scripts"), FAST)


@pytest.fixture(scope="module")
def slow(tmp_path_factory):
    return _run_all(tmp_path_factory.mktemp("api-scripts-slow"), SLOW)


def _check(results: dict, way: str) -> None:
    code, stdout, stderr, out = results[way]
    assert "worker process died" not in stderr and "Traceback" not in stderr, stderr
    assert code == 0, (stdout, stderr)
    assert stdout.count("BODY RUNS") == 1, stdout  # the workers never ran the caller's code again
    result = json.loads(next(ln for ln in stdout.splitlines() if ln.startswith("RESULT "))[len("RESULT "):])
    assert result == {"exit_code": 0, "runs": 2, "proposition1": "certified"}
    assert (out / "certificate.json").is_file()
    assert json.loads((out / "run.json").read_text())["workers"] == 2


def _same_certificates(results: dict) -> None:
    certificates = {way: (r[3] / "certificate.json").read_bytes() for way, r in results.items()}
    assert len(set(certificates.values())) == 1, "the ways wrote different certificates"


@pytest.mark.parametrize("way", ("script", "stdin"))
def test_the_api_example_runs_its_monte_carlo_on_two_workers_as_a_script_without_guard_and_from_stdin(fast, way):
    _check(fast, way)


def test_a_script_and_stdin_write_the_same_certificate(fast):
    _same_certificates({way: fast[way] for way in ("script", "stdin")})


def test_a_background_trainer_started_in_the_callers_process_does_not_run_its_script_again(fast):
    """``workers=1``: the runs are in the script's own process, whose background trainer is a spawned process."""
    code, stdout, stderr, _ = fast["trainer"]
    assert code == 0, (stdout, stderr)
    assert stdout.count("BODY RUNS") == 1, stdout  # before: twice, and the trainer died with the rerun
    statuses = json.loads(next(ln for ln in stdout.splitlines() if ln.startswith("TRAINER "))[len("TRAINER "):])
    assert "trainer_died" not in statuses, statuses


@pytest.mark.slow
@pytest.mark.parametrize("way", SLOW)
def test_the_api_example_runs_its_monte_carlo_on_two_workers_however_else_it_is_started(slow, way):
    _check(slow, way)


@pytest.mark.slow
def test_every_other_way_writes_the_same_certificate(slow, fast):
    _same_certificates({**slow, "script": fast["script"]})


def test_the_main_module_is_hidden_only_while_a_worker_is_launched(monkeypatch):
    import types
    from multiprocessing import spawn

    from deepmpc_verify.montecarlo import _main_hidden

    main = types.ModuleType("__main__")
    main.__file__ = "/somewhere/script_without_guard.py"
    spec = main.__spec__ = types.SimpleNamespace(name="script_without_guard")
    monkeypatch.setitem(sys.modules, "__main__", main)
    assert "init_main_from_name" in spawn.get_preparation_data("x")
    with _main_hidden():
        data = spawn.get_preparation_data("x")
        assert "init_main_from_name" not in data and "init_main_from_path" not in data
    assert main.__file__ == "/somewhere/script_without_guard.py" and main.__spec__ is spec
    main.__spec__ = None
    assert spawn.get_preparation_data("x")["init_main_from_path"] == "/somewhere/script_without_guard.py"
    with _main_hidden():
        assert "init_main_from_path" not in spawn.get_preparation_data("x")
    assert main.__file__ == "/somewhere/script_without_guard.py" and main.__spec__ is None
