"""Faults of the Monte Carlo, on the real path: the CLI in a subprocess, real signals to its real worker processes.

Ctrl-C and SIGTERM exit 130 with one line and keep the finished runs (a
rerun resumes and says so); a SIGKILLed worker is replaced once and the
results are byte-identical; after kill -9 of the main process no process of
its tree survives; a bad ``--scheduler`` is one line, exit 2, in seconds.

The config is ``wing-rock-small`` shortened to 60 steps and paced at
``realtime_factor: 3`` (one run takes at least 1 s of wall time, whatever
the load of the machine, and contains one retraining), so 12 runs on 2
workers leave at least 4 s to interrupt after the first run is saved.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from tests.conftest import EXAMPLES

psutil = pytest.importorskip("psutil")

RUNS = 4
TOTAL = 3 * RUNS  # tube, shallow, deep
INTERRUPTED = re.compile(r"^interrupted: (\d+) finished runs are saved in (.+); rerun the same command to resume$")
RESUMING = re.compile(r"^resuming: (\d+) of (\d+) runs are saved in (.+)$", re.M)


@pytest.fixture(scope="module")
def cfg(tmp_path_factory) -> Path:
    data = yaml.safe_load((EXAMPLES / "wing-rock-small.yaml").read_text())
    data["simulation"]["steps"] = 60
    data["simulation"]["realtime_factor"] = 3
    path = tmp_path_factory.mktemp("faults") / "cfg.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _cmd(cfg: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "deepmpc_verify.cli", "certify", str(cfg), "--out", str(out),
            "--workers", "2", "--runs", str(RUNS), *extra]


def _start(cfg: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(_cmd(cfg, out, *extra), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=out.parent)


def _wait_for_a_saved_run(out: Path, proc=None, timeout: float = 300) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list((out / ".runs").glob("*.npz")):
            return
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"certify ended (exit {proc.returncode}) before a run was saved: {proc.stderr.read()}")
        time.sleep(0.02)
    pytest.fail("no run saved in time")


def _alive(p) -> bool:
    try:
        return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _workers(pid: int, n: int = 2, timeout: float = 60) -> list:
    """The pool's workers: the children of the forkserver, a child of the main process."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        tree = psutil.Process(pid).children(recursive=True)
        workers = [p for p in tree if _alive(p) and p.ppid() != pid]
        if len(workers) >= n:
            return workers
        time.sleep(0.02)
    pytest.fail("the workers did not start")


class _Reaper:
    """Processes a test started; whatever is still alive at the end is killed (a failing test leaves nothing)."""

    def __init__(self) -> None:
        self.procs: list = []

    def add(self, pid: int) -> list:
        tree = [psutil.Process(pid), *psutil.Process(pid).children(recursive=True)]
        self.procs.extend(tree)
        return tree

    def kill(self) -> None:
        for p in self.procs:
            try:
                if _alive(p):
                    p.kill()
            except psutil.Error:
                pass


@pytest.fixture
def reaper():
    r = _Reaper()
    yield r
    r.kill()


def _wait_gone(procs: list, timeout: float) -> tuple[float, list]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        alive = [p for p in procs if _alive(p)]
        if not alive:
            return time.monotonic() - t0, []
        time.sleep(0.05)
    return time.monotonic() - t0, [p for p in procs if _alive(p)]


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


@pytest.fixture(scope="module")
def baseline(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("baseline") / "out"
    res = subprocess.run(_cmd(cfg, out, "--quiet"), capture_output=True, text=True, timeout=900, cwd=out.parent)
    assert res.returncode in (0, 1), res.stderr
    return res.returncode, out


# --------------------------------------------------------------------------- Ctrl-C, a killed worker


# The default selection has the same handler on the same path (SIGTERM is Ctrl-C) in
# test_sigterm_of_a_certify_whose_output_is_captured_..., and a rerun resuming after a signal in
# test_signals_every_stage; this one adds the byte-for-byte resume of a 2-worker Monte Carlo (30 s).
@pytest.mark.slow
def test_ctrl_c_with_two_workers_exits_130_with_one_line_and_a_rerun_resumes(cfg, baseline, tmp_path, reaper):
    code, ref = baseline
    out = tmp_path / "out"
    proc = _start(cfg, out, "--quiet")
    _wait_for_a_saved_run(out, proc)
    tree = reaper.add(proc.pid)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    lines = _lines(err)
    assert len(lines) == 1 and INTERRUPTED.match(lines[0]), err
    saved = int(INTERRUPTED.match(lines[0]).group(1))
    assert saved >= 1 and saved == len(list((out / ".runs").glob("*-*.json")))
    assert Path(INTERRUPTED.match(lines[0]).group(2)) == out / ".runs"
    assert not (out / "certificate.json").exists()
    assert _wait_gone(tree, 10)[1] == []

    rerun = subprocess.run(_cmd(cfg, out), capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert rerun.returncode == code, rerun.stderr
    m = RESUMING.search(rerun.stderr)
    assert m and int(m.group(1)) == saved and int(m.group(2)) == TOTAL, rerun.stderr
    assert "resuming: the proof saved in" in rerun.stderr
    for name in ("certificate.json", "simulation.json"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    assert not (out / ".runs").exists()


@pytest.mark.slow  # CI runs the same real path in test_reliability.test_a_killed_worker_is_replaced_...
def test_a_sigkilled_worker_is_replaced_once_and_the_results_are_identical(cfg, baseline, tmp_path, reaper):
    code, ref = baseline
    out = tmp_path / "out"
    proc = _start(cfg, out, "--quiet")
    _wait_for_a_saved_run(out, proc)
    workers = _workers(proc.pid)
    reaper.add(proc.pid)
    victim = workers[-1]
    victim.kill()
    replaced = False
    while proc.poll() is None:
        try:
            replaced = replaced or any(p.pid not in {w.pid for w in workers} for p in _workers(proc.pid, 1, 0.5))
        except (psutil.Error, pytest.fail.Exception):
            pass
        time.sleep(0.05)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == code, err
    assert err.strip() == "", err
    assert replaced, "no new worker was started"
    for name in ("certificate.json", "simulation.json"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name


# --------------------------------------------------------------------------- kill -9 and SIGTERM of the main process


def test_after_kill_9_of_the_main_process_no_process_of_its_tree_survives(cfg, tmp_path, reaper):
    out = tmp_path / "out"
    proc = _start(cfg, out, "--quiet")
    _wait_for_a_saved_run(out, proc)
    _workers(proc.pid)
    tree = reaper.add(proc.pid)[1:]  # resource tracker, forkserver, workers
    assert len(tree) >= 4, [p.cmdline()[-1][:60] for p in tree]
    proc.kill()
    proc.wait(timeout=10)
    _, alive = _wait_gone(tree, 10)
    assert alive == [], [(p.pid, " ".join(p.cmdline())[:80]) for p in alive]
    # and nothing holds the caller's pipes open any more
    proc.stdout.read()
    proc.stderr.read()


def test_sigterm_of_a_certify_whose_output_is_captured_returns_promptly_with_exit_130(cfg, tmp_path, reaper):
    out = tmp_path / "out"
    sent: dict = {}

    def terminate() -> None:
        _wait_for_a_saved_run(out)
        main = next(p for p in psutil.Process().children() if str(out) in " ".join(p.cmdline()))
        sent["tree"] = reaper.add(main.pid)
        sent["t"] = time.monotonic()
        os.kill(main.pid, signal.SIGTERM)

    killer = threading.Thread(target=terminate, daemon=True)
    killer.start()
    res = subprocess.run(_cmd(cfg, out, "--quiet"), capture_output=True, text=True, timeout=300, cwd=tmp_path)
    returned = time.monotonic() - sent["t"]
    killer.join(5)
    assert res.returncode == 130, res.stderr
    lines = _lines(res.stderr)
    assert len(lines) == 1 and INTERRUPTED.match(lines[0]), res.stderr
    assert int(INTERRUPTED.match(lines[0]).group(1)) >= 1
    assert returned < 10, f"returned {returned:.1f} s after SIGTERM"
    assert _wait_gone(sent["tree"], 10)[1] == []


# --------------------------------------------------------------------------- the handlers and the reporter, in process


def test_sigterm_as_interrupt_raises_keyboard_interrupt_and_restores_the_handler():
    from deepmpc_verify.montecarlo import sigterm_as_interrupt

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt), sigterm_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
    assert signal.getsignal(signal.SIGTERM) is before

    seen = []

    def in_thread():
        with sigterm_as_interrupt():  # not the main thread: does nothing
            seen.append(signal.getsignal(signal.SIGTERM))

    t = threading.Thread(target=in_thread)
    t.start()
    t.join()
    assert seen == [before]


def test_stop_ends_the_workers_of_a_pool_after_shutdown_dropped_them():
    """Python 3.11 sets pool._processes to None on shutdown: _stop takes them before."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from deepmpc_verify.montecarlo import _stop

    pool = ProcessPoolExecutor(2, mp_context=mp.get_context("fork"))
    futs = [pool.submit(time.sleep, 30) for _ in range(4)]
    time.sleep(0.5)
    procs = list(pool._processes.values())
    assert procs
    t0 = time.monotonic()
    _stop(pool)
    assert time.monotonic() - t0 < 5
    # Not p.is_alive(): once the pool's own thread has reaped a worker, is_alive() of this handle can still
    # say True (its waitpid fails). Ask the system: gone, or a zombie waiting to be reaped.
    import psutil

    def ended(pid: int) -> bool:
        try:
            return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return True

    deadline = time.monotonic() + 5
    while not all(ended(p.pid) for p in procs) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert all(ended(p.pid) for p in procs), [p.pid for p in procs if not ended(p.pid)]
    deadline = time.monotonic() + 10
    while not all(f.done() for f in futs) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert all(f.done() for f in futs)


def test_reporter_note_is_silent_and_progress_bars_print_it_as_written(capsys):
    from deepmpc_verify.pipeline import Reporter
    from deepmpc_verify.progress import ProgressBars

    Reporter().note("resuming: [bold]x[/x]")
    assert capsys.readouterr() == ("", "")
    ProgressBars().note("resuming: 3 of 18 runs are saved in /tmp/[/x]/.runs")
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == "resuming: 3 of 18 runs are saved in /tmp/[/x]/.runs\n"


# --------------------------------------------------------------------------- --scheduler


@pytest.mark.parametrize("address, says", [
    ("", "empty address"),
    ("foo://127.0.0.1:8786", "unknown address scheme 'foo'"),
    ("http://scheduler:8786", "unknown address scheme 'http'"),
    ("tcp://", "no host"),
    ("tcp://host:8786\nsecond line", "control characters"),
])
def test_a_bad_scheduler_address_is_a_config_error(address, says):
    from deepmpc_verify.config import ConfigError
    from deepmpc_verify.montecarlo import DaskExecutor

    with pytest.raises(ConfigError) as exc:
        DaskExecutor(address).connect()
    assert str(exc.value).startswith("--scheduler: ") and says in str(exc.value)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("address", ["tcp://scheduler:8786", "127.0.0.1:8786", "tls://h:1", "inproc://10.0.0.1/1/2",
                                     "ucx://h:1", "ws://h:1", "wss://h:1"])
def test_good_scheduler_addresses_pass_the_check(address):
    from deepmpc_verify.montecarlo import check_scheduler_address

    assert check_scheduler_address(address) == address


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_or_foreign_scheduler_fails_in_a_few_seconds():
    pytest.importorskip("distributed")
    from deepmpc_verify.config import ConfigError
    from deepmpc_verify.montecarlo import CONNECT_TIMEOUT_S, DaskExecutor

    # nothing listening
    t0 = time.monotonic()
    with pytest.raises(ConfigError, match=r"^--scheduler: cannot reach a Dask scheduler at"):
        DaskExecutor(f"tcp://127.0.0.1:{_closed_port()}").connect()
    assert time.monotonic() - t0 < CONNECT_TIMEOUT_S + 5

    # a server that is not a Dask scheduler (an HTTP server answers garbage to Dask's handshake)
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()

    def answer():
        conn, _ = server.accept()
        with conn:
            conn.sendall(b"HTTP/1.1 400 Bad Request\r\ncontent-length: 0\r\n\r\n" * 4)
            time.sleep(CONNECT_TIMEOUT_S + 2)

    threading.Thread(target=answer, daemon=True).start()
    t0 = time.monotonic()
    with pytest.raises(ConfigError, match=r"^--scheduler: cannot reach a Dask scheduler at") as exc:
        DaskExecutor(f"tcp://127.0.0.1:{server.getsockname()[1]}").connect()
    assert time.monotonic() - t0 < CONNECT_TIMEOUT_S + 5
    assert "\n" not in str(exc.value)
    server.close()


@pytest.mark.parametrize("scheduler", ["foo://127.0.0.1:8786", "tcp://127.0.0.1:{port}"])
def test_certify_with_a_bad_scheduler_exits_2_with_one_line_in_seconds(cfg, tmp_path, scheduler):
    out = tmp_path / "out"
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", "certify", str(cfg), "--out", str(out),
                          "--runs", "1", "--scheduler", scheduler.format(port=_closed_port())],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    elapsed = time.monotonic() - t0
    assert res.returncode == 2, res.stderr
    lines = _lines(res.stderr)
    assert len(lines) == 1 and lines[0].startswith("error: --scheduler: "), res.stderr
    assert elapsed < 60, elapsed  # design + prove + at most CONNECT_TIMEOUT_S
    # The scheduler is contacted in simulate, after the proof is saved in .runs for a resume: at most that file
    # is left (the CLI removes a results folder it created for a job that exits 2).
    written = sorted(str(p.relative_to(out)) for p in out.rglob("*")) if out.exists() else []
    assert all(w == ".runs" or (w.startswith(".runs/") and w.endswith(".proof.json")) for w in written), written
