"""Faults of a Dask cluster under ``certify --scheduler``: each ends in bounded time with one line, saved runs kept.

Real processes on 127.0.0.1: a scheduler (a ``distributed.Scheduler`` in
a subprocess, so that it can be killed), workers started as ``python -m
distributed.cli.dask_worker ... --no-nanny`` (no nanny to restart a killed
one), the CLI in a subprocess; the kills are ``SIGKILL``. The waits are
shortened with ``DEEPMPC_DASK_WAIT_S`` and ``DEEPMPC_DASK_STALL_S``.

- no worker at the start: a note ``waiting for Dask workers at ADDRESS
  (none connected yet; giving up after 2 s)``, then exit 2 with ``error:
  --scheduler: no worker connected at ADDRESS within 2 s; ...``;
- the only worker killed mid-run: the note ``waiting for Dask workers at
  ADDRESS (every worker left after K of N runs; ...)``, then exit 1,
  ``failed: no Dask worker was connected at ADDRESS for 2 s (...); K finished
  runs are saved in OUT/.runs; rerun the same command to resume``;
- the scheduler killed mid-run: exit 1 at once, one line ``failed: lost
  the Dask scheduler at ADDRESS after K of N runs; K finished runs are
  saved in OUT/.runs; rerun the same command to resume`` (no traceback, no
  log line of distributed);
- workers connected but no run finishing: ``ClusterLost`` after the stall limit;
- Ctrl-C: exit 130 with one line (slow).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tests.conftest import EXAMPLES

distributed = pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[2]
RUNS = 4
WAIT_S = 2
SCHEDULER = """
import asyncio
from distributed import Scheduler

async def main():
    async with Scheduler(host="127.0.0.1", port=0, dashboard_address=None) as s:
        print(s.address, flush=True)
        await s.finished()

asyncio.run(main())
"""
BAR = re.compile(r"━|^\s*(Monte Carlo runs|trainings)\s")


@pytest.fixture(scope="module")
def cfg(tmp_path_factory) -> Path:
    """wing-rock-small, deep MPC only, 30 steps paced at real time: each run takes at least 1.5 s."""
    data = yaml.safe_load((EXAMPLES / "wing-rock-small.yaml").read_text())
    data["simulation"].update(steps=30, controllers=["deep"], realtime_factor=1)
    path = tmp_path_factory.mktemp("dask") / "cfg.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class _Procs:
    """The processes a test starts; every one still alive at the end is killed (by its pid)."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, args, **kw) -> subprocess.Popen:
        p = subprocess.Popen(args, **kw)
        self.procs.append(p)
        return p

    def scheduler(self) -> tuple[subprocess.Popen, str]:
        p = self.start([sys.executable, "-c", SCHEDULER], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        address = p.stdout.readline().strip()
        assert address.startswith("tcp://127.0.0.1:"), address
        return p, address

    def worker(self, address: str) -> subprocess.Popen:
        return self.start([sys.executable, "-m", "distributed.cli.dask_worker", address, "--no-nanny", "--nthreads", "1",
                           "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)

    def certify(self, cfg: Path, out: Path, address: str, *extra: str) -> subprocess.Popen:
        env = dict(os.environ, DEEPMPC_DASK_WAIT_S=str(WAIT_S))
        return self.start([sys.executable, "-m", "deepmpc_verify.cli", "certify", str(cfg), "--out", str(out),
                           "--runs", str(RUNS), "--scheduler", address, *extra],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=out.parent)

    def kill_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)


@pytest.fixture
def procs():
    p = _Procs()
    yield p
    p.kill_all()


def _wait_for_a_saved_run(out: Path, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list((out / ".runs").glob("*-deep-*.json")):
            return
        if proc.poll() is not None:
            pytest.fail(f"certify ended (exit {proc.returncode}) before a run was saved: {proc.stderr.read()}")
        time.sleep(0.02)
    pytest.fail("no run saved in time")


def _lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.strip() and not BAR.search(ln)]


def _saved(out: Path) -> int:
    return len(list((out / ".runs").glob("*-deep-*.json")))


SAVED = re.compile(r"; (\d+) finished runs are saved in (\S+); rerun the same command to resume$")


def test_no_worker_at_the_start_is_a_noted_bounded_wait_then_exit_2_with_one_line(cfg, tmp_path, procs):
    _, address = procs.scheduler()
    out = tmp_path / "out"
    t0 = time.monotonic()
    p = procs.certify(cfg, out, address)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2, err
    assert _lines(err) == [
        f"waiting for Dask workers at {address} (none connected yet; giving up after {WAIT_S} s)",
        f"error: --scheduler: no worker connected at {address} within {WAIT_S} s; start workers "
        f"('dask worker {address}') or run without --scheduler",
    ], err
    assert time.monotonic() - t0 < 60


def test_the_only_worker_killed_mid_run_ends_with_exit_1_in_bounded_time_and_the_saved_runs_named(cfg, tmp_path, procs):
    _, address = procs.scheduler()
    worker = procs.worker(address)
    out = tmp_path / "out"
    p = procs.certify(cfg, out, address)
    _wait_for_a_saved_run(out, p)
    os.kill(worker.pid, signal.SIGKILL)
    t0 = time.monotonic()
    _, err = p.communicate(timeout=120)
    elapsed = time.monotonic() - t0
    assert p.returncode == 1, err
    lines = _lines(err)
    assert len(lines) == 2, err
    m = re.fullmatch(rf"waiting for Dask workers at {re.escape(address)} \(every worker left after (\d+) of {RUNS} runs; "
                     rf"giving up after {WAIT_S} s\)", lines[0])
    assert m, err
    k = int(m.group(1))
    assert lines[1].startswith(f"failed: no Dask worker was connected at {address} for {WAIT_S} s (every worker left "
                               f"after {k} of {RUNS} runs); "), err
    saved = SAVED.search(lines[1])
    assert saved and int(saved.group(1)) == k == _saved(out) >= 1 and Path(saved.group(2)) == out / ".runs", err
    assert elapsed < WAIT_S + 15, elapsed
    assert not (out / "certificate.json").exists()


def test_the_scheduler_killed_mid_run_is_exit_1_at_once_with_one_line_and_the_saved_runs_named(cfg, tmp_path, procs):
    scheduler, address = procs.scheduler()
    procs.worker(address)
    out = tmp_path / "out"
    p = procs.certify(cfg, out, address, "--quiet")
    _wait_for_a_saved_run(out, p)
    os.kill(scheduler.pid, signal.SIGKILL)
    t0 = time.monotonic()
    _, err = p.communicate(timeout=120)
    elapsed = time.monotonic() - t0
    assert p.returncode == 1, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err  # no traceback, no log line of distributed
    m = re.fullmatch(rf"failed: lost the Dask scheduler at {re.escape(address)} after (\d+) of {RUNS} runs; (\d+) "
                     rf"finished runs are saved in (\S+); rerun the same command to resume", lines[0])
    assert m and int(m.group(1)) == int(m.group(2)) == _saved(out) >= 1 and Path(m.group(3)) == out / ".runs", err
    assert elapsed < 15, elapsed


# --------------------------------------------------------------------------- in process: the stall limit, the settings


def test_workers_that_finish_no_run_within_the_stall_limit_end_the_job_with_cluster_lost():
    from deepmpc_verify.montecarlo import ClusterLost, DaskExecutor

    notes: list[str] = []
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        with DaskExecutor(cluster.scheduler_address, wait_s=5, stall_s=1, note=notes.append) as executor:
            assert executor.wait_for_workers() == 1 and notes == []
            t0 = time.monotonic()
            with pytest.raises(ClusterLost) as exc:
                executor.run(time.sleep, [3, 3])
            assert time.monotonic() - t0 < 2.5
    assert str(exc.value) == (f"no Monte Carlo run finished on the 1 Dask worker at {cluster.scheduler_address} for 1 s "
                              "(after 0 of 2 runs; DEEPMPC_DASK_STALL_S sets this limit)")


def test_a_worker_that_appears_during_the_wait_ends_it():
    from deepmpc_verify.montecarlo import DaskExecutor

    notes: list[str] = []
    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=None) as cluster:
        with DaskExecutor(cluster.scheduler_address, wait_s=30, note=notes.append) as executor:
            import threading

            threading.Timer(0.5, lambda: cluster.scale(1)).start()
            t0 = time.monotonic()
            assert executor.wait_for_workers() >= 1
            assert time.monotonic() - t0 < 20
            assert executor.run(abs, [-1, -2]) == [1, 2]
    assert notes == [f"waiting for Dask workers at {cluster.scheduler_address} (none connected yet; giving up after 30 s)"]


@pytest.mark.parametrize("value", ["abc", "0", "-1", "inf", "nan"])
def test_a_bad_wait_setting_is_a_config_error_before_any_work(monkeypatch, value):
    from deepmpc_verify.config import ConfigError
    from deepmpc_verify.montecarlo import DaskExecutor

    monkeypatch.setenv("DEEPMPC_DASK_WAIT_S", value)
    with pytest.raises(ConfigError, match=r"^DEEPMPC_DASK_WAIT_S: expected a positive number of seconds"):
        DaskExecutor("tcp://127.0.0.1:1").connect()


def test_the_default_limits(monkeypatch):
    from deepmpc_verify.config import load_config_text
    from deepmpc_verify.montecarlo import DASK_STALL_MIN_S, DASK_WAIT_S, DaskExecutor, dask_stall_limit

    monkeypatch.delenv("DEEPMPC_DASK_WAIT_S", raising=False)
    monkeypatch.delenv("DEEPMPC_DASK_STALL_S", raising=False)
    assert DaskExecutor("tcp://h:1").limits() == (DASK_WAIT_S, DASK_STALL_MIN_S) == (60.0, 600.0)
    paper = load_config_text((EXAMPLES / "wing-rock.yaml").read_text())
    assert dask_stall_limit(paper) >= DASK_STALL_MIN_S
    long = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    long["simulation"].update(steps=20_000, realtime_factor=1)
    long["monte_carlo"]["runs"] = 1
    assert dask_stall_limit(load_config_text(yaml.safe_dump(long))) >= 10 * 20_000 * 0.05  # 10 x a paced run
    monkeypatch.setenv("DEEPMPC_DASK_STALL_S", "7")
    assert dask_stall_limit(paper) == 7.0 and DaskExecutor("tcp://h:1").limits()[1] == 7.0


# --------------------------------------------------------------------------- Ctrl-C


@pytest.mark.slow  # the same interrupt with local workers runs unmarked in test_faults; the Dask path adds ~15 s
def test_ctrl_c_with_a_dask_cluster_exits_130_with_one_line_and_a_local_rerun_resumes(cfg, tmp_path, procs):
    _, address = procs.scheduler()
    procs.worker(address)
    out = tmp_path / "out"
    p = procs.certify(cfg, out, address, "--quiet")
    _wait_for_a_saved_run(out, p)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and re.fullmatch(r"interrupted: (\d+) finished runs are saved in (\S+); rerun the same "
                                            r"command to resume", lines[0]), err
    k = _saved(out)
    rerun = subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", "certify", str(cfg), "--out", str(out),
                            "--runs", str(RUNS), "--workers", "1"], capture_output=True, text=True, timeout=300,
                           cwd=tmp_path)
    assert rerun.returncode == 0, rerun.stderr
    assert f"resuming: {k} of {RUNS} runs are saved in {out / '.runs'}" in rerun.stderr
