"""Monte Carlo runs of the closed loop, behind a small executor seam.

A task is ``(controller, run)``; a worker rebuilds the plan from the config
text (cached per process), builds the controller for that run and
simulates it. Results depend only on ``(config, controller, run)``, so any
executor (in-process, local processes, a Dask cluster) gives the same
trajectories.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from controller.closed_loop import Trajectory, simulate

from .build import Plan, make_controller, make_plan, make_uncertainty, run_seeds
from .config import ConfigError, load_config_text


@dataclass(frozen=True)
class Task:
    controller: str
    run: int


_PLANS: dict[tuple[str, tuple[str, ...]], Plan] = {}


def _plan_from_text(text: str, controllers: tuple[str, ...]) -> Plan:
    """The plan of a config, computed once per process (or installed by :func:`install_plan`)."""
    key = (text, tuple(controllers))
    plan = _PLANS.get(key)
    if plan is None:
        if len(_PLANS) >= 4:
            _PLANS.clear()
        plan = _PLANS[key] = make_plan(load_config_text(text), controllers)
    return plan


def install_plan(text: str, controllers: tuple[str, ...], plan: Plan) -> None:
    """Make ``plan`` the cached plan of ``(text, controllers)`` in this process."""
    _PLANS[(text, tuple(controllers))] = plan


def run_task(text: str, controllers: tuple[str, ...], task: Task, trainer_mode: str | None = None) -> Trajectory:
    """Simulate one run of one controller (what a worker executes)."""
    import time

    import torch

    torch.set_num_threads(1)
    start = time.perf_counter()
    plan = _plan_from_text(text, controllers)
    seeds = run_seeds(plan.cfg.seed, task.run)
    ctrl = make_controller(plan, task.controller, task.run, trainer_mode=trainer_mode)
    unc = make_uncertainty(plan.cfg, plan.dz)
    sim = plan.cfg.simulation
    mode = trainer_mode or plan.cfg.network.trainer
    factor = sim.realtime_factor if sim.realtime_factor is not None else (1.0 if mode == "background" else None)
    pace = (plan.dz.dt or 0.05) / factor if factor else 0.0
    tr = simulate(plan.prior.model, unc, ctrl, plan.initial_state(task.run), sim.steps,
                  np.random.default_rng(seeds["noise"]), pace_s=pace, episodes=sim.episodes)
    # The run's wall time: set-up, steps and training, not the diagnostics measured after it (loss floors).
    tr.run_s = time.perf_counter() - start - (tr.diagnostics_s or 0.0)
    return tr


class Executor(Protocol):
    def run(self, fn: Callable, tasks: list, on_done: Callable[[int, object], None] | None = None) -> list: ...


class InProcess:
    """Runs tasks one after the other in this process."""

    workers = 1

    def run(self, fn, tasks, on_done=None):
        out = []
        for k, t in enumerate(tasks):
            out.append(fn(t))
            if on_done:
                on_done(k, out[-1])
        return out


def _init_worker(plans: list, main_pid: int | None = None) -> None:  # pragma: no cover - runs in workers
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # Ctrl-C is the parent's to handle: it saves what finished and stops the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Stopped by the parent (SIGTERM): take this worker's own children (a background trainer) along.
    signal.signal(signal.SIGTERM, lambda *_: _exit_worker(143))
    _die_with_parent(main_pid)
    for text, controllers, plan in plans:
        install_plan(text, controllers, plan)


PR_SET_PDEATHSIG = 1
WATCH_INTERVAL_S = 0.25


def _exit_worker(code: int) -> None:  # pragma: no cover - runs in workers
    """End this worker now, and the processes it started (a background trainer)."""
    try:
        import multiprocessing as mp

        for child in mp.active_children():
            child.kill()
    except Exception:  # noqa: BLE001 - exiting anyway
        pass
    os._exit(code)


def _die_with_parent(main_pid: int | None) -> None:  # pragma: no cover - runs in workers
    """A worker ends when the process that ran the Monte Carlo ends, however it ends (kill -9 included).

    A worker is a child of the forkserver, not of the main process: the
    parent-death signal covers the forkserver, a watchdog thread covers the
    main process (its pid is passed in). Once the workers are gone, the
    forkserver and the resource tracker see their pipes close and exit too.
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except Exception:  # noqa: BLE001 - the watchdog still covers it
            pass
    parent = os.getppid()
    pidfd = None
    if main_pid is not None and hasattr(os, "pidfd_open"):
        try:
            pidfd = os.pidfd_open(main_pid)
        except ProcessLookupError:
            _exit_worker(1)  # the main process is already gone
        except OSError:
            pidfd = None

    def gone() -> bool:
        if os.getppid() != parent:
            return True
        if main_pid is None:
            return False
        if pidfd is not None:  # readable once the main process has exited (a zombie included)
            import select

            return bool(select.select([pidfd], [], [], 0)[0])
        try:
            os.kill(main_pid, 0)
        except ProcessLookupError:
            return True
        except OSError:
            pass
        return False

    def watch() -> None:
        import time

        while not gone():
            time.sleep(WATCH_INTERVAL_S)
        _exit_worker(1)

    threading.Thread(target=watch, name="deepmpc-verify-parent-watchdog", daemon=True).start()


#: Thread limits of the worker processes (unless set already).
WORKER_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

#: What the forkserver imports once, before it forks the workers.
FORKSERVER_PRELOAD = ("deepmpc_verify.montecarlo", "controller.trainer", "torch")


def start_forkserver() -> bool:
    """Start the forkserver now, in the background (its imports, torch's included, take seconds).

    Returns at once; the server imports :data:`FORKSERVER_PRELOAD` in its own
    process while the caller goes on (``certify`` proves meanwhile), and a
    pool made later forks its workers from it. False where there is no
    forkserver (not Linux). The workers and their results are the same
    either way.
    """
    import multiprocessing as mp

    if "forkserver" not in mp.get_all_start_methods():  # pragma: no cover - not Linux
        return False
    from multiprocessing import forkserver

    mp.get_context("forkserver").set_forkserver_preload(list(FORKSERVER_PRELOAD))
    # One BLAS/OpenMP thread per worker: the server imports numpy and torch, so the limits must be in
    # its environment when it starts (setting them in a worker comes too late). Without them two
    # workers, each with a thread per core, ran the paper's Monte Carlo 5x slower than one.
    saved = {k: os.environ.get(k) for k in WORKER_THREAD_VARS}
    for k in WORKER_THREAD_VARS:
        os.environ.setdefault(k, "1")
    try:
        forkserver.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return True


class LocalProcesses:
    """A pool of local worker processes.

    ``forkserver`` where available (children fork from a clean server
    process with the package preloaded: quick to start and safe with torch),
    ``spawn`` otherwise. The parent's plans are sent to every worker once,
    so no worker recomputes the design.
    """

    def __init__(self, workers: int) -> None:
        self.workers = max(1, int(workers))
        self._pool: ProcessPoolExecutor | None = None

    def _make_pool(self) -> ProcessPoolExecutor:
        import multiprocessing as mp

        if "forkserver" in mp.get_all_start_methods():
            ctx = mp.get_context("forkserver")
            start_forkserver()
        else:  # pragma: no cover - not Linux
            ctx = mp.get_context("spawn")
        plans = [(t, c, p) for (t, c), p in _PLANS.items()]
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=_init_worker,
                                   initargs=(plans, os.getpid()))

    def __enter__(self) -> "LocalProcesses":
        """Keep one pool for several :meth:`run` calls (workers start once)."""
        self._pool = self._make_pool()
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if self._pool is not None:
            if exc_type is None:
                self._pool.shutdown(wait=True, cancel_futures=True)
            else:  # an interrupt or an error: do not wait for the runs in flight
                _stop(self._pool)
            self._pool = None

    def run(self, fn, tasks, on_done=None):
        """Run ``tasks``; a pool broken by a killed worker is replaced once, for the tasks left."""
        from concurrent.futures.process import BrokenProcessPool

        results: list = [None] * len(tasks)
        todo = list(range(len(tasks)))
        for attempt in range(2):
            pool = self._pool if (attempt == 0 and self._pool is not None) else self._make_pool()
            try:
                futs = {pool.submit(fn, tasks[k]): k for k in todo}
                for fut in as_completed(futs):
                    k = futs[fut]
                    results[k] = fut.result()
                    todo.remove(k)
                    if on_done:
                        on_done(k, results[k])
                break
            except BrokenProcessPool as exc:
                _stop(pool)
                if pool is self._pool:
                    self._pool = None
                if attempt == 1:
                    raise WorkerDied(f"a worker process died twice ({exc}); {len(tasks) - len(todo)} of {len(tasks)} runs finished") from None
            except BaseException:
                _stop(pool)
                if pool is self._pool:
                    self._pool = None
                raise
            finally:
                if pool is not self._pool:
                    pool.shutdown(wait=False, cancel_futures=True)
        return results


class WorkerDied(RuntimeError):
    """Monte Carlo workers kept dying; the finished runs are saved."""


def _stop(pool: ProcessPoolExecutor, timeout: float = 2.0) -> None:
    """Cancel what has not started and end the workers now (interrupt, broken pool).

    The workers are taken before ``shutdown`` (which drops the pool's list
    of processes), terminated, then joined; one still alive after
    ``timeout`` seconds is killed.
    """
    import time

    procs = list((getattr(pool, "_processes", None) or {}).values())
    calls = getattr(pool, "_call_queue", None)
    if calls is not None:
        # Tasks already in the call queue's pipe are never read once the workers are gone: its feeder thread may be
        # blocked writing them, and the pool's shutdown (and the interpreter's exit) would wait for it forever. Do
        # not wait for it, and close this process's read end so the blocked write fails (as CPython does for a
        # broken pool).
        calls.cancel_join_thread()
    for proc in procs:
        try:
            proc.terminate()
        except Exception:  # noqa: BLE001 - already gone
            pass
    pool.shutdown(wait=False, cancel_futures=True)
    deadline = time.monotonic() + timeout
    for proc in procs:
        try:
            proc.join(max(0.0, deadline - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join(1.0)
        except Exception:  # noqa: BLE001 - already gone or reaped by the pool's thread
            pass
    if calls is not None:
        try:
            calls._reader.close()
        except Exception:  # noqa: BLE001 - closed already by the pool's thread
            pass


@contextmanager
def sigterm_as_interrupt():
    """SIGTERM raises KeyboardInterrupt while the block runs (handled like Ctrl-C), then the old handler is back.

    Only in the main thread (the only one that may set signal handlers); elsewhere it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


CONNECT_TIMEOUT_S = 5
SCHEDULER_SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")


def check_scheduler_address(address) -> str:
    """``address`` if it is a Dask scheduler address (``SCHEME://HOST:PORT``, ``HOST:PORT`` is tcp), else a ConfigError."""
    if not isinstance(address, str) or not address.strip():
        raise ConfigError("--scheduler: empty address; give SCHEME://HOST:PORT, e.g. tcp://scheduler:8786")
    if any(not ch.isprintable() or ch.isspace() for ch in address):
        raise ConfigError(f"--scheduler: {address!r} contains spaces or control characters")
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    if scheme.lower() not in SCHEDULER_SCHEMES:
        raise ConfigError(f"--scheduler: unknown address scheme {scheme!r} in {address!r}; "
                          f"use one of {', '.join(SCHEDULER_SCHEMES)} (e.g. tcp://scheduler:8786)")
    if not rest:
        raise ConfigError(f"--scheduler: no host in {address!r}; give SCHEME://HOST:PORT, e.g. tcp://scheduler:8786")
    return address


class DaskExecutor:
    """Runs the tasks on a Dask distributed cluster (``dask.distributed.Client``).

    Each Dask worker builds the plan once from the config text (cached per
    worker process) and simulates the runs it is given; the results depend
    only on ``(config, controller, run)``, so they equal a local run's.
    """

    def __init__(self, address: str | object) -> None:
        self.address = address
        self._client = None
        self._own = not hasattr(address, "submit")

    def close(self) -> None:
        """Close the client this executor opened (not one it was given)."""
        if self._client is not None and self._own:
            self._client.close()
        self._client = None

    def __enter__(self) -> "DaskExecutor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def connect(self):
        """The client, connected now (a bad or unreachable address is a ConfigError within a few seconds)."""
        return self._connect()

    def _connect(self):
        if self._client is None:
            if hasattr(self.address, "submit"):  # an existing Client
                self._client = self.address
            else:
                address = check_scheduler_address(self.address)
                try:
                    from distributed import Client
                except ImportError:
                    raise ConfigError("--scheduler: needs the Dask distributed package (pip install distributed)") from None
                try:
                    self._client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
                except Exception as exc:  # noqa: BLE001 - refused, timed out, not a Dask scheduler, no ucx, ...
                    detail = " ".join(str(exc).split())[:200] or type(exc).__name__
                    raise ConfigError(f"--scheduler: cannot reach a Dask scheduler at {address!r} ({detail})") from None
        return self._client

    @property
    def workers(self) -> int:
        try:
            return len(self._connect().scheduler_info()["workers"])
        except Exception:  # noqa: BLE001 - informational only
            return 0

    def run(self, fn, tasks, on_done=None):
        from distributed import as_completed as dask_completed

        client = self._connect()
        futures = client.map(fn, tasks, pure=False)
        index = {f.key: k for k, f in enumerate(futures)}
        results: list = [None] * len(tasks)
        for fut in dask_completed(futures):
            k = index[fut.key]
            results[k] = fut.result()
            if on_done:
                on_done(k, results[k])
        return results


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def make_executor(workers: int | None) -> Executor:
    w = default_workers() if workers is None else int(workers)
    return InProcess() if w <= 1 else LocalProcesses(w)


class _Runner:
    """Picklable task runner bound to one config."""

    def __init__(self, text: str, controllers: tuple[str, ...], trainer_mode: str | None) -> None:
        self.text, self.controllers, self.trainer_mode = text, controllers, trainer_mode

    def __call__(self, task: Task) -> Trajectory:
        return run_task(self.text, self.controllers, task, self.trainer_mode)


class RunCache:
    """Finished runs saved in ``folder`` (``.npz`` and ``.json``, no pickle), keyed by config hash.

    An interrupted job rerun with the same output folder loads these
    instead of recomputing them; the results are the same because every
    run is a function of ``(config, controller, run)``.
    """

    def __init__(self, folder: Path, key: str) -> None:
        self.folder = Path(folder)
        self.key = key[:16]

    def _stem(self, task: Task) -> Path:
        return self.folder / f"{self.key}-{task.controller}-{task.run}"

    def get(self, task: Task) -> Trajectory | None:
        stem = self._stem(task)
        npz, meta = stem.with_suffix(".npz"), stem.with_suffix(".json")
        if not (npz.exists() and meta.exists()):
            return None
        try:
            info = json.loads(meta.read_text())
            # Diverged episodes (an infinite tracking error) are saved as null.
            info["episode_rms_tracking"] = [float("inf") if v is None else float(v)
                                            for v in info.get("episode_rms_tracking", [])]
            with np.load(npz, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            return Trajectory(**arrays, **info)
        except (OSError, ValueError, TypeError, KeyError):
            return None  # a damaged file: recompute the run

    def put(self, task: Task, tr: Trajectory) -> None:
        from .output import write_json, write_npz

        stem = self._stem(task)
        arrays = {f: getattr(tr, f) for f in _ARRAY_FIELDS}
        write_npz(stem.with_suffix(".npz"), arrays)
        write_json(stem.with_suffix(".json"), {"events": tr.events, "qp_fallbacks": tr.qp_fallbacks, "diverged_at": tr.diverged_at,
                                                "run_s": tr.run_s, "episodes": tr.episodes,
                                                "episode_rms_tracking": tr.episode_rms_tracking,
                                                "diagnostics_s": tr.diagnostics_s})

    def saved(self, controllers: list[str], runs: int) -> int:
        """How many of these runs are saved (both files present)."""
        return sum(1 for c in controllers for r in range(runs)
                   if self._stem(Task(c, r)).with_suffix(".npz").exists() and self._stem(Task(c, r)).with_suffix(".json").exists())

    def count(self) -> int:
        return len(list(self.folder.glob(f"{self.key}-*.json"))) if self.folder.exists() else 0

    def clear(self) -> None:
        if self.folder.exists():
            for p in [*self.folder.glob(f"{self.key}-*"), self.folder / f"{self.key}.proof.json"]:
                p.unlink(missing_ok=True)
            try:
                self.folder.rmdir()
            except OSError:
                pass


_ARRAY_FIELDS = ("x", "u", "u_a", "u_m", "h", "h_det", "x_ref", "u_ref", "V", "K_norms", "predicted_next",
                 "terminal", "mpc_inputs", "phi", "step_us")


def run_monte_carlo(
    text: str,
    controllers: list[str],
    runs: int,
    executor: Executor,
    on_done: Callable[[Task, Trajectory], None] | None = None,
    trainer_mode: str | None = None,
    cache: RunCache | None = None,
) -> dict[str, list[Trajectory]]:
    """All runs of all controllers; ``{controller: [trajectory of run 0, 1, ...]}``.

    ``on_done(task, trajectory)`` is called as each run finishes (progress).
    With a ``cache``, runs already saved are loaded, and each new one is
    saved as it finishes.
    """
    tasks = [Task(c, r) for r in range(runs) for c in controllers]
    out: dict[str, list[Trajectory]] = {c: [None] * runs for c in controllers}  # type: ignore[list-item]
    todo = []
    for t in tasks:
        tr = cache.get(t) if cache is not None else None
        if tr is None:
            todo.append(t)
        else:
            out[t.controller][t.run] = tr
            if on_done:
                on_done(t, tr)
    runner = _Runner(text, tuple(controllers), trainer_mode)

    def cb(k, res):
        t = todo[k]
        if cache is not None:
            cache.put(t, res)
        if on_done:
            on_done(t, res)

    results = executor.run(runner, todo, cb) if todo else []
    for t, res in zip(todo, results):
        out[t.controller][t.run] = res
    return out
