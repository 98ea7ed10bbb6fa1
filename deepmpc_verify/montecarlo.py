"""Monte Carlo runs of the closed loop, behind a small executor seam.

A task is a :class:`Batch`: up to :data:`RUNS_PER_TASK` runs of one
controller (runs ``0 .. 24``, ``25 .. 49``, ...); a worker rebuilds the plan
from the config text (cached per process), builds the controllers of those
runs and simulates them side by side, their trainings in lockstep
(:func:`run_batch`). Results depend only on ``(config, controller, run)``,
bit for bit, not on the runs a run is batched with, so any executor
(in-process, local processes, a Dask cluster) and any number of workers
give the same trajectories. Paced runs are tasks of one run.

Local worker processes never import the caller's ``__main__``
(:class:`LocalProcesses`): the Monte Carlo runs the same from a script
without an ``if __name__ == "__main__"`` guard, ``python -c``, stdin, a
notebook or pytest. A Dask cluster's faults end in bounded time with one
line (:class:`DaskExecutor`). Finished runs and the proof kept for a resume
are checked against the job and their checksums before any reuse, and
anything else is recomputed (:class:`RunCache`).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import multiprocessing.context as _mp_context
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from controller.closed_loop import Trajectory, simulate
from controller.processes import main_module_hidden

from .build import DesignFailure, Plan, make_controller, make_plan, make_uncertainty, network_spec, run_seeds
from .config import ConfigError, load_config_text


@dataclass(frozen=True)
class Task:
    controller: str
    run: int


@dataclass(frozen=True)
class Batch:
    """Runs of one controller that one worker simulates side by side (:func:`run_batch`)."""

    controller: str
    runs: tuple[int, ...]


#: Runs of one controller simulated side by side in one task, their trainings in lockstep
#: (:func:`run_batch`): runs ``0 .. B-1`` of a controller form its first task, ``B .. 2B-1`` the next,
#: whatever the executor and its number of workers (a resumed job leaves out the saved runs). A run's
#: results do not depend on the runs it is batched with (tested), only the cost does.
RUNS_PER_TASK = 25


def _shown(text: object) -> str:
    """``text`` on one line: control and line-breaking characters escaped (paths and addresses in notes)."""
    s = str(text)
    if s.isprintable():
        return s
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in s)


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


def _one_torch_thread() -> None:
    """One torch thread in this worker, if torch is loaded. Torch is not imported for it: only the torch
    training backend (networks above ``NUMPY_MAX_NEURONS``) needs it, and it sets one thread itself; its
    import costs a worker 1.4 s of CPU."""
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def run_task(text: str, controllers: tuple[str, ...], task: Task, trainer_mode: str | None = None) -> Trajectory:
    """Simulate one run of one controller (what a worker executes)."""
    import time

    _one_torch_thread()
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


def run_batch(text: str, controllers: tuple[str, ...], batch: Batch, trainer_mode: str | None = None) -> list[Trajectory]:
    """Simulate the runs of ``batch`` (what a worker executes): ``run_task`` of each, side by side.

    The closed loops of the runs step together (:func:`controller.closed_loop.simulate_many`) and their
    trainings, which start at the same steps, are trained in lockstep by one
    :class:`~controller.trainer.TrainingPool`: each trajectory is, bit for bit, the one :func:`run_task`
    gives (only ``step_us``, ``run_s`` and the events' ``seconds``, which are timings, differ). Paced runs
    (a background trainer, ``simulation.realtime_factor``) run one after the other.
    """
    from controller.closed_loop import simulate_many
    from controller.trainer import DeterministicTrainer, TrainingPool

    _one_torch_thread()
    plan = _plan_from_text(text, controllers)
    sim = plan.cfg.simulation
    if runs_per_task(plan.cfg, trainer_mode) == 1 or len(batch.runs) == 1:
        return [run_task(text, controllers, Task(batch.controller, r), trainer_mode) for r in batch.runs]
    pool = TrainingPool()
    ctrls, uncs, x0s, rngs, setup = [], [], [], [], []
    for run in batch.runs:
        start = time.perf_counter()
        seeds = run_seeds(plan.cfg.seed, run)
        ctrl = make_controller(plan, batch.controller, run, trainer_mode=trainer_mode)
        if ctrl.learning is not None and type(ctrl.learning.trainer) is DeterministicTrainer:
            ctrl.learning.trainer = pool.trainer(ctrl.learning.trainer.delay)
        ctrls.append(ctrl)
        uncs.append(make_uncertainty(plan.cfg, plan.dz))
        x0s.append(plan.initial_state(run))
        rngs.append(np.random.default_rng(seeds["noise"]))
        setup.append(time.perf_counter() - start)
    trajectories = simulate_many(plan.prior.model, uncs, ctrls, x0s, sim.steps, rngs, episodes=sim.episodes, pool=pool)
    for tr, s in zip(trajectories, setup):
        # The run's wall time: its set-up, its steps and its share of the trainings (simulate_many's run_s).
        tr.run_s = (tr.run_s or 0.0) + s
    return trajectories


def runs_per_task(cfg, trainer_mode: str | None = None) -> int:
    """:data:`RUNS_PER_TASK`, or 1 for paced runs (a background trainer, ``simulation.realtime_factor``): a paced
    loop runs alone, in wall-clock time, so its runs are tasks of their own."""
    mode = trainer_mode or cfg.network.trainer
    paced = cfg.simulation.realtime_factor is not None or mode == "background"
    return 1 if paced else RUNS_PER_TASK


def batches_of(tasks: list[Task], size: int = RUNS_PER_TASK) -> list[Batch]:
    """The tasks grouped by controller and by ``run // size`` (a fixed assignment of runs to batches).

    The batches of the controllers that retrain come first (they cost the most: the last task to finish
    is then a cheap one).
    """
    groups: dict[tuple[str, int], list[int]] = {}
    for t in tasks:
        groups.setdefault((t.controller, t.run // max(1, int(size))), []).append(t.run)
    order = {c: k for k, c in enumerate(dict.fromkeys(t.controller for t in tasks))}
    keys = sorted(groups, key=lambda cb: (cb[0] in _CHEAP, cb[1], order[cb[0]]))
    return [Batch(c, tuple(sorted(groups[(c, b)]))) for c, b in keys]


#: Controllers without retraining: their runs are steps only.
_CHEAP = ("tube", "deep_frozen")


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

#: What the forkserver imports once, before it forks the workers. Not torch: the workers need it only for the
#: torch training backend (networks above ``trainer.NUMPY_MAX_NEURONS`` hidden neurons), which imports it then;
#: preloading it cost every job 1.4 s of CPU (and seconds of wall time on a busy machine).
FORKSERVER_PRELOAD = ("deepmpc_verify.montecarlo", "controller.trainer")


def start_forkserver() -> bool:
    """Start the forkserver now, in the background (its imports take a second or more).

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
    # One BLAS/OpenMP thread per worker: the server imports numpy (and a worker maybe torch), so the limits must be in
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


#: The caller's ``__main__`` hidden while a worker is launched (:mod:`controller.processes`).
_main_hidden = main_module_hidden


if hasattr(_mp_context, "ForkServerProcess"):  # POSIX
    class _ForkServerWorker(_mp_context.ForkServerProcess):
        """A forkserver process whose launch does not name the caller's ``__main__`` (:func:`_main_hidden`)."""

        @staticmethod
        def _Popen(process_obj):
            with _main_hidden():
                return _mp_context.ForkServerProcess._Popen(process_obj)

    class _ForkServerWorkers(_mp_context.ForkServerContext):
        Process = _ForkServerWorker


class _SpawnWorker(_mp_context.SpawnProcess):
    """A spawned process whose launch does not name the caller's ``__main__`` (:func:`_main_hidden`)."""

    @staticmethod
    def _Popen(process_obj):
        with _main_hidden():
            return _mp_context.SpawnProcess._Popen(process_obj)


class _SpawnWorkers(_mp_context.SpawnContext):
    Process = _SpawnWorker


def worker_context():
    """The multiprocessing context of the Monte Carlo's workers: ``forkserver`` where there is one, else
    ``spawn``; either way a worker never runs the caller's ``__main__`` again (:func:`_main_hidden`)."""
    import multiprocessing as mp

    if "forkserver" in mp.get_all_start_methods():
        return _ForkServerWorkers()
    return _SpawnWorkers()  # pragma: no cover - not Linux


class LocalProcesses:
    """A pool of local worker processes.

    ``forkserver`` where available (children fork from a clean server
    process with the package preloaded: quick to start and safe with torch),
    ``spawn`` otherwise; plain ``fork`` never (a copy of a parent that runs
    torch's and BLAS's threads can deadlock). The parent's plans are sent to
    every worker once, so no worker recomputes the design. A worker is told
    of no main module (:func:`worker_context`): however the caller runs (a
    script without a ``__main__`` guard, ``python -c``, stdin, a notebook,
    pytest), the workers import only this package.
    """

    def __init__(self, workers: int) -> None:
        self.workers = max(1, int(workers))
        self._pool: ProcessPoolExecutor | None = None

    def _make_pool(self) -> ProcessPoolExecutor:
        ctx = worker_context()
        if ctx.get_start_method() == "forkserver":
            start_forkserver()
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


#: Seconds the Monte Carlo waits while no Dask worker is connected: at the start (then ``ConfigError``, exit 2) and
#: after every worker left mid-run (then :class:`ClusterLost`, exit 1). ``DEEPMPC_DASK_WAIT_S`` overrides it.
DASK_WAIT_S = 60.0
#: The least stall limit: the seconds without a finished run while workers are connected (:func:`dask_stall_limit`).
#: ``DEEPMPC_DASK_STALL_S`` sets the limit outright.
DASK_STALL_MIN_S = 600.0
#: How often the run loop looks at the futures and the cluster, and the bound on one query of the scheduler.
DASK_POLL_S = 0.5
DASK_QUERY_S = 5.0
#: Loggers silenced while this process holds its own Dask client (their lines would break the CLI's one-line errors).
DASK_LOGGERS = ("distributed", "tornado", "asyncio")
#: Upper estimates of one closed-loop step and one SGD step, in seconds (for the default stall limit only).
STEP_S_BOUND = 5e-3
SGD_S_BOUND = 1e-4


def env_seconds(name: str, default: float | None) -> float | None:
    """A positive number of seconds from the environment variable ``name``, else ``default``; ConfigError if not one."""
    text = os.environ.get(name)
    if text is None or not text.strip():
        return default
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name}: expected a positive number of seconds, got {_shown(text)}")
    return value


def dask_stall_limit(cfg) -> float:
    """The most a Dask job waits without a finished run while workers are connected.

    ``DEEPMPC_DASK_STALL_S`` when set; else ten times an upper estimate of
    one task of this config (:func:`runs_per_task` runs, each its pacing,
    :data:`STEP_S_BOUND` per step and :data:`SGD_S_BOUND` per SGD step of
    its trainings), and at least :data:`DASK_STALL_MIN_S`.
    """
    env = env_seconds("DEEPMPC_DASK_STALL_S", None)
    if env is not None:
        return env
    from .config import work_estimate

    w, sim = work_estimate(cfg), cfg.simulation
    steps = sim.steps * sim.episodes
    per_run = steps * ((w["pace_s"] or 0.0) + STEP_S_BOUND) + w["trainings_per_run"] * w["sgd_steps_per_training"] * SGD_S_BOUND
    return max(DASK_STALL_MIN_S, 10.0 * runs_per_task(cfg) * per_run)


class ClusterLost(DesignFailure):
    """The Dask cluster stopped running the Monte Carlo part-way: the scheduler was lost, every worker left and
    none came back within the wait, or no run finished within the stall limit.

    The CLI prints it as one line, ``failed: ...``, and exits 1 (it derives
    from :class:`~deepmpc_verify.build.DesignFailure` for that exit code
    only: it is no fault of the design). The runs finished before are saved
    in ``.runs`` as each finishes, and :func:`deepmpc_verify.pipeline.simulate`
    names them; rerunning the same command resumes from them.
    """


class DaskExecutor:
    """Runs the tasks on a Dask distributed cluster (``dask.distributed.Client``).

    Each Dask worker builds the plan once from the config text (cached per
    worker process) and simulates the runs it is given; the results depend
    only on ``(config, controller, run)``, so they equal a local run's.

    Every wait is bounded, and every fault is one line:

    - an address that is bad or does not answer: ``ConfigError`` within
      :data:`CONNECT_TIMEOUT_S` (exit 2);
    - no worker connected at the start: a note ``waiting for Dask workers at
      ADDRESS (none connected yet; giving up after 60 s)``, then a
      ``ConfigError`` after :data:`DASK_WAIT_S` (exit 2: the cluster given
      cannot run the job; nothing but the proof was computed);
    - mid-run, every worker gone: a note ``waiting for Dask workers at
      ADDRESS (every worker left after K of N runs; giving up after 60 s)``,
      then :class:`ClusterLost` (exit 1) if none comes back in time;
    - mid-run, the scheduler lost: :class:`ClusterLost` at once (exit 1);
    - workers connected but no run finishing for ``stall_s``
      (:func:`dask_stall_limit`): :class:`ClusterLost` (exit 1);
    - a run that killed its worker as often as Dask allows (``KilledWorker``):
      :class:`WorkerDied`, as for local workers.

    The runs finished before a fault are saved (``on_done`` saves each as it
    finishes); the futures still pending are cancelled on any fault and on
    Ctrl-C. ``wait_s`` and ``stall_s`` default to ``DEEPMPC_DASK_WAIT_S``
    (else :data:`DASK_WAIT_S`) and ``DEEPMPC_DASK_STALL_S`` (else
    :data:`DASK_STALL_MIN_S`). ``note`` receives the waiting lines
    (:meth:`deepmpc_verify.pipeline.Reporter.note`).
    """

    def __init__(self, address: str | object, *, wait_s: float | None = None, stall_s: float | None = None,
                 note: Callable[[str], None] | None = None) -> None:
        self.address = address
        self._client = None
        self._own = not hasattr(address, "submit")
        self.wait_s, self.stall_s = wait_s, stall_s
        self.note = note or (lambda text: None)
        self._levels: dict | None = None

    def close(self) -> None:
        """Close the client this executor opened (not one it was given), within a few seconds."""
        client, self._client = self._client, None
        if client is not None and self._own:
            try:
                client.close(timeout=DASK_QUERY_S)
            except BaseException:  # noqa: BLE001 - a lost scheduler: the client is closed as far as it can be
                pass
        self._restore_logging()

    def __enter__(self) -> "DaskExecutor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def shown(self) -> str:
        """The scheduler's address, for messages."""
        if hasattr(self.address, "submit"):
            return _shown(getattr(getattr(self.address, "scheduler", None), "address", None) or "the given client")
        return _shown(self.address)

    def limits(self) -> tuple[float, float]:
        """``(wait_s, stall_s)``: the arguments, else the environment, else the defaults (ConfigError if bad)."""
        wait = self.wait_s if self.wait_s is not None else env_seconds("DEEPMPC_DASK_WAIT_S", DASK_WAIT_S)
        stall = self.stall_s if self.stall_s is not None else env_seconds("DEEPMPC_DASK_STALL_S", DASK_STALL_MIN_S)
        return float(wait), float(stall)

    def connect(self):
        """The client, connected now (a bad or unreachable address is a ConfigError within a few seconds)."""
        self.limits()  # a bad DEEPMPC_DASK_* is bad input too, before any work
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
                self._quiet_logging()
                try:
                    self._client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
                except Exception as exc:  # noqa: BLE001 - refused, timed out, not a Dask scheduler, no ucx, ...
                    self._restore_logging()
                    detail = " ".join(str(exc).split())[:200] or type(exc).__name__
                    raise ConfigError(f"--scheduler: cannot reach a Dask scheduler at {address!r} ({detail})") from None
        return self._client

    def _quiet_logging(self) -> None:
        """Silence Dask's loggers while this executor's own client lives (its reconnect errors, tracebacks)."""
        import logging

        if self._levels is None:
            # distributed configures a level and a handler on several of its loggers (distributed.client, ...):
            # each existing one is raised, not only the top ones.
            names = [n for n in list(logging.root.manager.loggerDict)
                     if any(n == top or n.startswith(top + ".") for top in DASK_LOGGERS)]
            self._levels = {name: logging.getLogger(name).level for name in {*DASK_LOGGERS, *names}}
            for name in self._levels:
                logging.getLogger(name).setLevel(logging.CRITICAL + 1)

    def _restore_logging(self) -> None:
        import logging

        levels, self._levels = self._levels, None
        for name, level in (levels or {}).items():
            logging.getLogger(name).setLevel(level)

    @property
    def workers(self) -> int:
        try:
            return len(self._connect().scheduler_info()["workers"])
        except Exception:  # noqa: BLE001 - informational only
            return 0

    def _connected(self, client) -> bool:
        return getattr(client, "status", "running") == "running"

    def _worker_count(self, client) -> int | None:
        """Workers connected to the scheduler now, or None if it does not answer within :data:`DASK_QUERY_S`."""
        for kwargs in ({"n_workers": 0}, {}):
            try:
                info = client.sync(client.scheduler.identity, callback_timeout=DASK_QUERY_S, **kwargs)
            except Exception:  # noqa: BLE001 - an older scheduler without n_workers, or no answer
                continue
            n = info.get("n_workers")
            return int(n if n is not None else len(info.get("workers") or {}))
        return None

    def wait_for_workers(self) -> int:
        """Return once a worker is connected; ConfigError (exit 2) after ``wait_s`` without one, with a note first."""
        client = self._connect()
        wait, _ = self.limits()
        n = self._worker_count(client)
        if n:
            return n
        self.note(f"waiting for Dask workers at {self.shown} (none connected yet; giving up after {wait:g} s)")
        deadline = time.monotonic() + wait
        while True:
            if not self._connected(client):
                raise ConfigError(f"--scheduler: lost the Dask scheduler at {self.shown} while waiting for workers")
            if n:
                return n
            if time.monotonic() >= deadline:
                why = "the scheduler does not answer" if n is None else "no worker connected"
                raise ConfigError(f"--scheduler: {why} at {self.shown} within {wait:g} s; start workers "
                                  f"('dask worker {self.shown}') or run without --scheduler")
            time.sleep(min(DASK_POLL_S, max(0.0, deadline - time.monotonic())))
            n = self._worker_count(client)

    def run(self, fn, tasks, on_done=None):
        """Run ``tasks`` on the cluster; every wait bounded (see the class), the pending runs cancelled on a fault."""
        from distributed import as_completed as dask_completed

        client = self._connect()
        wait_s, stall_s = self.limits()
        futures = client.map(fn, tasks, pure=False)
        index = {f.key: k for k, f in enumerate(futures)}
        results: list = [None] * len(tasks)
        pending = {f.key: f for f in futures}
        completed = dask_completed(futures)  # each future's completion tracked once, polled without blocking
        finished = 0
        last_progress = time.monotonic()
        next_look = last_progress + DASK_POLL_S
        alone_since: float | None = None

        def progress() -> str:
            return f"after {finished} of {len(tasks)} runs"

        try:
            while pending:
                done = completed.next_batch(block=False)
                if not done and time.monotonic() < next_look:
                    time.sleep(0.05)
                    continue
                next_look = time.monotonic() + DASK_POLL_S
                for fut in done:
                    pending.pop(fut.key, None)
                    k = index[fut.key]
                    if fut.status == "finished":
                        try:  # bounded: a result lost with its worker would wait for a worker to recompute it
                            results[k] = fut.result(timeout=wait_s + DASK_QUERY_S)
                        except Exception as err:  # noqa: BLE001 - a timeout, or the scheduler lost meanwhile
                            raise ClusterLost(f"could not fetch a finished run from the Dask cluster at {self.shown} "
                                              f"{progress()} ({type(err).__name__})") from None
                        finished += 1
                        last_progress = time.monotonic()
                        if on_done:
                            on_done(k, results[k])
                    elif fut.status == "cancelled" or not self._connected(client):
                        raise ClusterLost(f"lost the Dask scheduler at {self.shown} {progress()}")
                    else:
                        self._failed(fut, progress())
                if done:
                    continue
                if not self._connected(client):
                    raise ClusterLost(f"lost the Dask scheduler at {self.shown} {progress()}")
                now = time.monotonic()
                n = self._worker_count(client)
                if not n:
                    if alone_since is None:
                        alone_since = now
                        who = "the scheduler does not answer" if n is None else "every worker left"
                        self.note(f"waiting for Dask workers at {self.shown} ({who} {progress()}; "
                                  f"giving up after {wait_s:g} s)")
                    elif now - alone_since >= wait_s:
                        who = "the scheduler did not answer" if n is None else "no Dask worker was connected"
                        raise ClusterLost(f"{who} at {self.shown} for {wait_s:g} s (every worker left {progress()})")
                else:
                    alone_since = None
                    if now - last_progress >= stall_s:
                        raise ClusterLost(f"no Monte Carlo run finished on the {n} Dask worker{'s' if n != 1 else ''} "
                                          f"at {self.shown} for {stall_s:g} s ({progress()}; DEEPMPC_DASK_STALL_S "
                                          "sets this limit)")
        except BaseException:
            self._cancel(client, list(pending.values()))
            raise
        return results

    def _failed(self, fut, progress: str) -> None:
        """A run that ended in an error on the cluster: a killed worker is :class:`WorkerDied`; else its error."""
        try:
            exc = fut.exception(timeout=DASK_QUERY_S)
        except Exception as err:  # noqa: BLE001 - the error could not be fetched: the cluster is gone
            raise ClusterLost(f"lost the Dask scheduler at {self.shown} {progress} ({type(err).__name__})") from None
        if type(exc).__name__ == "KilledWorker":
            raise WorkerDied(f"a Monte Carlo run killed its Dask worker as often as Dask allows {progress} "
                             f"({' '.join(str(exc).split())[:200]})") from None
        if isinstance(exc, ImportError):
            raise ClusterLost(f"the Dask workers at {self.shown} cannot run the Monte Carlo ({type(exc).__name__}: "
                              f"{' '.join(str(exc).split())[:200]}; install deepmpc-verify on them) {progress}") from None
        raise exc

    def _cancel(self, client, futures) -> None:
        """Cancel ``futures`` on the cluster if it is still there: best effort, for at most :data:`DASK_QUERY_S`."""
        if not futures or not self._connected(client):
            return

        def cancel() -> None:
            try:
                client.cancel(list(futures))
            except BaseException:  # noqa: BLE001 - the job ends anyway
                pass

        worker = threading.Thread(target=cancel, name="deepmpc-verify-dask-cancel", daemon=True)
        worker.start()
        worker.join(DASK_QUERY_S)


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def make_executor(workers: int | None) -> Executor:
    w = default_workers() if workers is None else int(workers)
    return InProcess() if w <= 1 else LocalProcesses(w)


class _Runner:
    """Picklable task runner bound to one config: a :class:`Batch` of runs, or one :class:`Task`."""

    def __init__(self, text: str, controllers: tuple[str, ...], trainer_mode: str | None) -> None:
        self.text, self.controllers, self.trainer_mode = text, controllers, trainer_mode

    def __call__(self, task: Batch | Task) -> list[Trajectory] | Trajectory:
        if isinstance(task, Batch):
            return run_batch(self.text, self.controllers, task, self.trainer_mode)
        return run_task(self.text, self.controllers, task, self.trainer_mode)


#: The envelope of a saved run's ``.json`` and of the saved proof (``.runs/<key>.proof.json``).
RUN_SCHEMA = "deepmpc-verify/saved-run/v2"
PROOF_SCHEMA = "deepmpc-verify/saved-proof/v2"
#: The metadata of a saved run (its ``.json`` payload); the arrays are in its ``.npz``.
_INFO_FIELDS = ("events", "qp_fallbacks", "diverged_at", "run_s", "episodes", "episode_rms_tracking", "diagnostics_s")
#: Where a loaded run's state may be, at most (the closed loop's divergence limit).
_STATE_LIMIT = 1e9


def canonical_json(obj, allow_nan: bool = False) -> bytes:
    """The bytes a checksum is taken over: compact JSON, sorted keys, ASCII."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=allow_nan).encode()


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@dataclass(frozen=True)
class CacheIdentity:
    """What a saved run or proof is reused for: the config's hash, the job's controllers and the code's fingerprint.

    :attr:`key` hashes the three (the file names carry its first 16
    characters); a saved entry holds all four, and each is compared on its
    own before reuse, so a notice can say which one differs.
    """

    config_sha256: str | None
    controllers: tuple[str, ...]
    code: str | None

    @property
    def key(self) -> str:
        return hashlib.sha256(f"{self.config_sha256}|{','.join(self.controllers)}|{self.code}".encode()).hexdigest()


@dataclass(frozen=True)
class RunShape:
    """The shape every saved run of a config must have (``Trajectory``'s arrays, ``controller/closed_loop.py``).

    ``steps`` T, ``states`` d, ``inputs`` m, ``horizon`` N, ``episodes`` and,
    per controller, ``features`` (the length of ``phi``: ``n_L + 1``, 1 for tube MPC).
    """

    steps: int
    states: int
    inputs: int
    horizon: int
    episodes: int
    features: dict = field(default_factory=dict)

    @classmethod
    def of(cls, cfg, controllers) -> "RunShape":
        return cls(steps=int(cfg.simulation.steps), states=len(cfg.system.states), inputs=len(cfg.system.inputs),
                   horizon=int(cfg.mpc.horizon), episodes=int(cfg.simulation.episodes),
                   features={c: 1 if c == "tube" else int(network_spec(cfg, c)[0][-1]) + 1 for c in controllers})

    def npz_bytes(self, controller: str) -> int:
        """A bound on a saved run's ``.npz`` (its arrays uncompressed, plus the archive's overhead)."""
        T, d, m, N = self.steps, self.states, self.inputs, self.horizon
        k = self.features.get(controller, 1)
        values = (T + 1) * d + 7 * T * m + 3 * T * d + 2 * T + T * N * m + T * k
        return 8 * values + 64 * 1024


class _Unusable(Exception):
    """A saved entry that is not used: ``reason`` for the notice, ``path`` the file at fault; ``mismatch``: it is
    intact but of another job or edited (the notice says "does not match this job"), else damaged ("is damaged")."""

    def __init__(self, reason: str, path: Path | None = None, mismatch: bool = False) -> None:
        super().__init__(reason)
        self.reason, self.path, self.mismatch = reason, path, mismatch


def check_cache_folder(folder: Path) -> None:
    """Refuse a folder of saved runs (``--out``'s ``.runs``) that cannot be listed or written, before any work.

    Absent is fine (it is created when the first run is saved). Raises a
    one-line :class:`ConfigError` naming the folder: not a folder, a dangling
    link, cannot be read (listed) or written (a probe file cannot be created
    and removed). The CLI exits 2 with it.
    """
    import tempfile

    folder = Path(folder)
    shown = _shown(folder)
    try:
        if not os.path.lexists(folder):
            return
        if not os.path.isdir(folder):
            if os.path.islink(folder) and not os.path.exists(folder):
                raise ConfigError(f"{shown} is a symbolic link to nothing (dangling); finished runs are kept there")
            raise ConfigError(f"{shown} is not a folder; finished runs are kept there")
    except OSError as exc:
        raise ConfigError(f"{shown}: cannot access the folder of saved runs ({exc.strerror or type(exc).__name__})") from None
    try:
        os.listdir(folder)
    except OSError as exc:
        raise ConfigError(f"{shown}: cannot read the folder of saved runs ({exc.strerror or type(exc).__name__}); "
                          "fix its permissions or remove it") from None
    try:
        fd, name = tempfile.mkstemp(prefix=".deepmpc-verify-probe-", dir=folder)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise ConfigError(f"{shown}: cannot write in the folder of saved runs ({exc.strerror or type(exc).__name__}); "
                          "fix its permissions or remove it") from None


def _remove(path: Path) -> None:
    """Delete a cache entry of any kind (a file, a link, a FIFO; a folder in its place with what it holds)."""
    import shutil

    try:
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path, ignore_errors=True)
        else:
            os.unlink(path)
    except FileNotFoundError:
        pass
    except OSError:
        pass  # left as it is: the rewrite of the entry replaces it, or the entry is recomputed again next time


def _write_arrays(path: Path, data: bytes, mode: int) -> None:
    """A saved run's ``.npz`` (file mode ``mode``), written in place: whatever was at ``path`` removed first, then a new file (never
    through a link, never into a FIFO: ``O_EXCL | O_NOFOLLOW``), no temporary file, no fsync.

    The ``.json`` written after it (:func:`_write_envelope`) is the entry's commit: an ``.npz`` without its
    ``.json`` is an interrupted save, which a later read removes, and one torn or changed fails the checksum the
    ``.json`` holds. The temporary file, rename and fsync of ``output.write_bytes`` cost 5-15 ms a run here (a
    job of 1000 runs of 4 controllers saves 4000), and protect nothing the checksums do not.
    """
    _remove(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), mode)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def _write_envelope(path: Path, data: bytes, mode: int) -> None:
    """A saved run's ``.json``, atomically (a temporary file, then a rename, as ``output.write_bytes``), without
    fsync: a run lost with the machine is only computed again (every entry is checked before reuse)."""
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        try:
            os.fchmod(fd, mode)
        except OSError:  # a file system without modes: mkstemp's 0o600, the safe side
            pass
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _read_cache_file(path: Path, limit: int) -> bytes:
    """The bytes of a cache file by :func:`~deepmpc_verify.output.read_guarded` (no read can hang or exhaust memory)."""
    from .output import read_guarded

    try:
        return read_guarded(path, limit)
    except ConfigError as exc:
        text = str(exc)
        prefix = f"{path}: "
        raise _Unusable(text[len(prefix):] if text.startswith(prefix) else text, path) from None


def _read_envelope(path: Path, schema: str, limit: int) -> dict:
    from .output import MAX_JSON_BYTES

    data = _read_cache_file(path, min(limit, MAX_JSON_BYTES))
    try:
        env = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise _Unusable("not UTF-8 text", path) from None
    except json.JSONDecodeError as exc:
        raise _Unusable(f"not valid JSON: {exc.msg} at line {exc.lineno}", path) from None
    except RecursionError:
        raise _Unusable("not valid JSON: nested too deeply", path) from None
    if not isinstance(env, dict) or "payload" not in env:
        raise _Unusable("not a saved entry of this tool (no envelope)", path, mismatch=True)
    if env.get("schema") != schema:
        raise _Unusable(f"saved in another format ({_shown(str(env.get('schema')))[:60]}, expected {schema})", path,
                        mismatch=True)
    return env


def _check_identity(env: dict, identity: CacheIdentity, path: Path) -> None:
    """Each part of the key compared on its own (the notice names which differs), then the key itself."""
    if env.get("config_sha256") != identity.config_sha256:
        raise _Unusable("saved for another config: config hash differs", path, mismatch=True)
    saved = env.get("controllers")
    if not (isinstance(saved, list) and saved == list(identity.controllers)):
        what = ",".join(map(str, saved)) if isinstance(saved, list) else _shown(saved)[:60]
        raise _Unusable(f"saved for controllers {what}, this job runs {','.join(identity.controllers)}", path,
                        mismatch=True)
    if env.get("code") != identity.code:
        raise _Unusable("saved by other code: code fingerprint differs", path, mismatch=True)
    if env.get("key") != identity.key:
        raise _Unusable("cache key differs", path, mismatch=True)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _load_arrays(data: bytes, path: Path, limit: int) -> dict[str, np.ndarray]:
    """The arrays of a saved run's ``.npz`` bytes: exactly the trajectory's fields, float64, nothing pickled."""
    import zipfile
    import zlib

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            if not hasattr(npz, "files"):
                raise _Unusable("not an npz archive (a single array)", path)
            names = list(npz.files)
            if sorted(names) != sorted(_ARRAY_FIELDS):
                missing = [f for f in _ARRAY_FIELDS if f not in names]
                extra = [n for n in names if n not in _ARRAY_FIELDS]
                raise _Unusable("arrays " + "; ".join(p for p in (
                    f"missing {', '.join(missing)}" if missing else "",
                    f"not of a run: {_shown(', '.join(extra))[:80]}" if extra else "") if p), path)
            inflated = sum(info.file_size for info in npz.zip.infolist())
            if inflated > limit:
                raise _Unusable(f"its arrays hold {inflated} bytes, more than a run of this config ({limit})", path)
            arrays = {}
            for name in _ARRAY_FIELDS:
                arr = npz[name]
                if arr.dtype != np.float64:
                    raise _Unusable(f"{name} holds {arr.dtype} values, not float64", path)
                arrays[name] = arr
            return arrays
    except _Unusable:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, KeyError, TypeError, AttributeError,
            NotImplementedError, RuntimeError) as exc:
        raise _Unusable(f"damaged arrays ({type(exc).__name__}: {' '.join(str(exc).split())[:120]})", path) from None


def _validated_run(info, arrays: dict[str, np.ndarray], shape: RunShape | None, controller: str, path: Path) -> Trajectory:
    """A loaded run as a ``Trajectory``, every field checked (names, dtypes, shapes, ranges); else :class:`_Unusable`."""

    def bad(text: str) -> _Unusable:
        return _Unusable(text, path)

    if not isinstance(info, dict) or sorted(info) != sorted(_INFO_FIELDS):
        keys = sorted(info) if isinstance(info, dict) else type(info).__name__
        raise bad(f"its metadata has the fields {_shown(keys)[:120]}, expected {', '.join(_INFO_FIELDS)}")
    x, u = arrays["x"], arrays["u"]
    if x.ndim != 2 or u.ndim != 2 or x.shape[0] < 2:
        raise bad(f"x has shape {x.shape} and u {u.shape}, expected (T + 1, d) and (T, m)")
    T, d, m = x.shape[0] - 1, x.shape[1], u.shape[1]
    N = arrays["mpc_inputs"].shape[1] if arrays["mpc_inputs"].ndim == 3 else -1
    k = arrays["phi"].shape[1] if arrays["phi"].ndim == 2 else -1
    if shape is not None:
        want = {"steps": (T, shape.steps), "states": (d, shape.states), "inputs": (m, shape.inputs),
                "horizon": (N, shape.horizon), "features": (k, shape.features.get(controller, k))}
        for what, (have, expected) in want.items():
            if have != expected:
                raise bad(f"its arrays have {what} {have}, the config {expected} "
                          f"(x {x.shape}, u {u.shape}, mpc_inputs {arrays['mpc_inputs'].shape}, phi {arrays['phi'].shape})")
    expected_shapes = {"x": (T + 1, d), "u": (T, m), "u_a": (T, m), "u_m": (T, m), "h": (T, m), "h_det": (T, m),
                       "x_ref": (T, d), "u_ref": (T, m), "V": (T,), "K_norms": (T, m), "predicted_next": (T, d),
                       "terminal": (T, d), "mpc_inputs": (T, N, m), "phi": (T, k), "step_us": (T,)}
    for name, want_shape in expected_shapes.items():
        if arrays[name].shape != want_shape:
            raise bad(f"{name} has shape {arrays[name].shape}, expected {want_shape}")
    dv = info["diverged_at"]
    if dv is not None and not (_is_int(dv) and 1 <= dv <= T):
        raise bad(f"diverged_at is {_shown(repr(dv))[:40]}, not null or a step from 1 to {T}")
    # Finite where the closed loop writes numbers: every row of a run that did not diverge; before the divergence
    # of one that did (the state up to the last finite one, the other series up to the step before).
    rows_x, rows = (T + 1, T) if dv is None else (dv, dv - 1)
    for name in ("x_ref", "u_ref", "step_us"):
        if not np.isfinite(arrays[name]).all():
            raise bad(f"{name} holds values that are not finite")
    if (arrays["step_us"] < 0).any():
        raise bad("step_us holds negative times")
    if not (np.isfinite(x[:rows_x]).all() and (np.abs(x[:rows_x]) < _STATE_LIMIT).all()):
        raise bad("x holds values that are not finite (or beyond the divergence limit) in a run that "
                  + ("did not diverge" if dv is None else f"diverged only at step {dv}"))
    series = ("u", "u_a", "u_m", "h", "h_det", "K_norms", "mpc_inputs", "phi")
    series += ("V", "predicted_next", "terminal") if dv is None else ()
    for name in series:
        if not np.isfinite(arrays[name][:rows]).all():
            raise bad(f"{name} holds values that are not finite in a run that "
                      + ("did not diverge" if dv is None else f"diverged only at step {dv}"))
    if (arrays["K_norms"][:rows] < 0).any():
        raise bad("K_norms holds negative norms")
    episodes = info["episodes"]
    most = shape.episodes if shape is not None else None
    if not (_is_int(episodes) and episodes >= 1 and (most is None or episodes <= most)):
        raise bad(f"episodes is {_shown(repr(episodes))[:40]}, not an episode count" + (f" from 1 to {most}" if most else ""))
    if dv is None and most is not None and episodes != most:
        raise bad(f"episodes is {episodes} in a run that did not diverge, the config has {most}")
    rms = info["episode_rms_tracking"]
    if not (isinstance(rms, list) and len(rms) == episodes):
        raise bad(f"episode_rms_tracking is not a list of {episodes} value{'s' if episodes != 1 else ''}")
    for i, v in enumerate(rms):
        last_diverged = dv is not None and i == episodes - 1
        if last_diverged and v is not None:
            raise bad("episode_rms_tracking has a value for the episode that diverged")
        if not last_diverged and not (_is_number(v) and v >= 0):
            raise bad(f"episode_rms_tracking[{i}] is {_shown(repr(v))[:40]}, not a finite RMS")
    if not (_is_int(info["qp_fallbacks"]) and info["qp_fallbacks"] >= 0):
        raise bad(f"qp_fallbacks is {_shown(repr(info['qp_fallbacks']))[:40]}, not a count")
    for name in ("run_s", "diagnostics_s"):
        v = info[name]
        if v is not None and not (_is_number(v) and v >= 0):
            raise bad(f"{name} is {_shown(repr(v))[:40]}, not null or a finite number of seconds")
    _check_events(info["events"], episodes, bad)
    return Trajectory(**arrays, events=info["events"], qp_fallbacks=info["qp_fallbacks"], diverged_at=dv,
                      run_s=info["run_s"], episodes=episodes,
                      episode_rms_tracking=[float("inf") if v is None else float(v) for v in rms],
                      diagnostics_s=info["diagnostics_s"])


def _check_events(events, episodes: int, bad) -> None:
    """The retraining events: a list of dicts with the fields of ``TrainingEvent.to_dict`` (and ``episode``)."""
    from controller.trainer import TrainingEvent

    counts = {"t_start", "t_applied", "epochs", "n_train", "n_held", "episode"}
    allowed = set(TrainingEvent.FIELDS) | {"episode"}
    if not isinstance(events, list):
        raise bad(f"events is a {type(events).__name__}, not a list")
    for i, e in enumerate(events):
        if not isinstance(e, dict):
            raise bad(f"events[{i}] is a {type(e).__name__}, not an object")
        extra = sorted(set(e) - allowed)
        if extra or "t_start" not in e or "status" not in e:
            raise bad(f"events[{i}] has the fields {_shown(sorted(e))[:120]}, not those of a retraining")
        if not isinstance(e["status"], str):
            raise bad(f"events[{i}].status is not a string")
        for name, v in e.items():
            if name == "status" or (v is None and name != "t_start"):
                continue
            if name in counts:
                if not (_is_int(v) and v >= 0):
                    raise bad(f"events[{i}].{name} is {_shown(repr(v))[:40]}, not a count")
            elif not _is_number(v):
                raise bad(f"events[{i}].{name} is {_shown(repr(v))[:40]}, not null or a finite number")
        if e.get("episode") is not None and e["episode"] >= episodes:
            raise bad(f"events[{i}].episode is {e['episode']}, the run has {episodes} episodes")


class RunCache:
    """Finished runs (and the proof) saved in ``folder`` for a resume, keyed by the job; never trusted unchecked.

    A run is two files, ``<key>-<controller>-<run>.npz`` (its arrays, no
    pickle) and ``.json``, written in that order (each atomically): an
    envelope ``{"schema", "key", "config_sha256", "controllers", "code",
    "controller", "run", "npz_sha256", "sha256", "payload"}`` whose
    ``payload`` is the run's metadata, ``sha256`` the SHA-256 of the
    payload's canonical JSON (:func:`canonical_json`) and ``npz_sha256`` the
    SHA-256 of the ``.npz`` bytes. The proof is ``<key>.proof.json``, the
    same envelope around ``Proof.to_dict()`` (without ``controller``, ``run``,
    ``npz_sha256``).

    Before an entry is reused it is read by
    :func:`~deepmpc_verify.output.read_guarded` (regular files only, never
    blocking, size-capped: a FIFO or ``/dev/zero`` is refused, not read);
    the envelope's config hash, controllers and code fingerprint are
    compared each with this job's (the notice says which differs), then the
    key, the checksums, and for a run every field against the config's
    shape (:func:`_validated_run`). Anything that does not pass gets one
    line through ``note`` (``note: PATH: saved run deep 3 does not match
    this job (content checksum differs): recomputed``), is deleted, and is
    recomputed; it is never used and never fails a later rerun.

    The checksums catch damage and edits; they are no signature: someone
    who rewrites an entry and its checksums is not detected.
    """

    def __init__(self, folder: Path, key: str, identity: CacheIdentity | None = None, shape: RunShape | None = None,
                 note: Callable[[str], None] | None = None) -> None:
        self.folder = Path(folder)
        self.identity = identity if identity is not None else CacheIdentity(None, (), None)
        self.full_key = identity.key if identity is not None else key
        self.key = key[:16]
        self.shape = shape
        self.note = note or (lambda text: None)
        self._loaded: dict[Task, Trajectory] = {}
        self._put_failed = False

    def _identity(self, path: Path, env: dict) -> None:
        if self.identity.controllers or self.identity.config_sha256 is not None or self.identity.code is not None:
            _check_identity(env, self.identity, path)
        elif env.get("key") != self.full_key:
            raise _Unusable("cache key differs", path, mismatch=True)

    def _envelope(self) -> dict:
        return {"key": self.full_key, "config_sha256": self.identity.config_sha256,
                "controllers": list(self.identity.controllers), "code": self.identity.code}

    # ----------------------------------------------------------------- runs

    def _stem(self, task: Task) -> Path:
        return self.folder / f"{self.key}-{task.controller}-{task.run}"

    def _paths(self, task: Task) -> tuple[Path, Path]:
        stem = self._stem(task)
        return stem.with_suffix(".json"), stem.with_suffix(".npz")

    def get(self, task: Task) -> Trajectory | None:
        """The saved run of ``task`` if it passes every check, else None (a bad entry noted and deleted)."""
        if task in self._loaded:
            return self._loaded.pop(task)
        return self._load(task)

    def _load(self, task: Task) -> Trajectory | None:
        meta, npz = self._paths(task)
        has_meta, has_npz = os.path.lexists(meta), os.path.lexists(npz)
        if not has_meta:
            if has_npz:
                _remove(npz)  # an interrupted save (the .npz is written first, the .json last): nothing to say
            return None
        try:
            return self._checked(task, meta, npz, has_npz)
        except _Unusable as bad:
            what = "does not match this job" if bad.mismatch else "is damaged"
            self.note(f"note: {_shown(bad.path or meta)}: saved run {_shown(task.controller)} {task.run} {what} "
                      f"({_shown(bad.reason)}): recomputed")
            _remove(meta)
            _remove(npz)
            return None

    def _checked(self, task: Task, meta: Path, npz: Path, has_npz: bool) -> Trajectory:
        from .output import MAX_JSON_BYTES, MAX_NPZ_BYTES

        env = _read_envelope(meta, RUN_SCHEMA, MAX_JSON_BYTES)
        self._identity(meta, env)
        if env.get("controller") != task.controller or env.get("run") != task.run:
            raise _Unusable(f"it holds run {_shown(env.get('controller'))[:40]} {_shown(env.get('run'))[:20]}", meta,
                            mismatch=True)
        payload = env["payload"]
        try:
            digest = sha256_hex(canonical_json(payload))
        except (TypeError, ValueError):
            digest = None
        if digest is None or env.get("sha256") != digest:
            raise _Unusable("content checksum differs", meta, mismatch=True)
        if not has_npz:
            raise _Unusable("its arrays are missing", npz)
        limit = MAX_NPZ_BYTES if self.shape is None else min(MAX_NPZ_BYTES, 2 * self.shape.npz_bytes(task.controller))
        data = _read_cache_file(npz, limit)
        if env.get("npz_sha256") != sha256_hex(data):
            raise _Unusable("content checksum of the arrays differs", npz, mismatch=True)
        inflated = MAX_NPZ_BYTES if self.shape is None else self.shape.npz_bytes(task.controller)
        arrays = _load_arrays(data, npz, inflated)
        return _validated_run(payload, arrays, self.shape, task.controller, npz)

    def put(self, task: Task, tr: Trajectory) -> None:
        """Save a finished run (the ``.npz``, then the ``.json`` envelope); a failure to save is noted once, not fatal."""
        from certificates.jsonable import jsonable

        meta, npz = self._paths(task)
        buf = io.BytesIO()
        # Stored, not deflated: the float64 arrays of a run shrink by 15 % for 5x the time of the whole save.
        np.savez(buf, **{f: np.asarray(getattr(tr, f), dtype=np.float64) for f in _ARRAY_FIELDS})
        data = buf.getvalue()
        payload = jsonable({"events": tr.events, "qp_fallbacks": tr.qp_fallbacks, "diverged_at": tr.diverged_at,
                            "run_s": tr.run_s, "episodes": tr.episodes,
                            "episode_rms_tracking": tr.episode_rms_tracking, "diagnostics_s": tr.diagnostics_s})
        env = {"schema": RUN_SCHEMA, **self._envelope(), "controller": task.controller, "run": task.run,
               "npz_sha256": sha256_hex(data), "sha256": sha256_hex(canonical_json(payload)), "payload": payload}
        try:
            from .output import file_mode

            self.folder.mkdir(parents=True, exist_ok=True)
            mode = file_mode()  # read from /proc once a run
            _write_arrays(npz, data, mode)
            _write_envelope(meta, canonical_json(env), mode)  # compact: the C encoder (an indented dump took 5 ms)
        except OSError as exc:
            if not self._put_failed:
                self._put_failed = True
                self.note(f"note: {_shown(self.folder)}: cannot save finished runs ({exc.strerror or type(exc).__name__}); "
                          "the job goes on, but an interruption would lose them")

    def saved(self, controllers: list[str], runs: int) -> int:
        """How many of these runs are saved and pass every check (each is loaded now; a bad one is noted and deleted)."""
        n = 0
        for c in controllers:
            for r in range(runs):
                task = Task(c, r)
                if task in self._loaded:
                    n += 1
                    continue
                tr = self._load(task)
                if tr is not None:
                    self._loaded[task] = tr
                    n += 1
        return n

    def count(self) -> int:
        """Saved runs of this key in the folder (``.json`` files)."""
        try:
            return len(list(self.folder.glob(f"{self.key}-*.json"))) if self.folder.is_dir() else 0
        except OSError:
            return 0

    # ----------------------------------------------------------------- the proof

    @property
    def proof_path(self) -> Path:
        return self.folder / f"{self.key}.proof.json"

    def get_proof(self, header: dict | None = None) -> dict | None:
        """The saved proof's payload (``Proof.to_dict()``) if it passes every check, else None (noted and deleted).

        ``header``: fields the payload's own ``header`` must have (the config's
        hash, the certified controller).
        """
        from .output import MAX_JSON_BYTES

        path = self.proof_path
        if not os.path.lexists(path):
            return None
        try:
            env = _read_envelope(path, PROOF_SCHEMA, MAX_JSON_BYTES)
            self._identity(path, env)
            payload = env["payload"]
            try:
                digest = sha256_hex(canonical_json(payload, allow_nan=True))
            except (TypeError, ValueError):
                digest = None
            if digest is None or env.get("sha256") != digest:
                raise _Unusable("content checksum differs", path, mismatch=True)
            saved = payload.get("header") if isinstance(payload, dict) else None
            if not isinstance(saved, dict):
                raise _Unusable("not a proof (no header)", path)
            for name, want in (header or {}).items():
                if saved.get(name) != want:
                    what = {"config_sha256": "config: its header's config hash differs",
                            "controller": f"controller: its header names {_shown(saved.get(name))[:40]}"}.get(name, name)
                    raise _Unusable(f"a proof of another {what}", path, mismatch=True)
            return payload
        except _Unusable as bad:
            self.reject_proof(bad.reason, bad.mismatch)
            return None

    def reject_proof(self, reason: str, mismatch: bool = False) -> None:
        """Note that the saved proof is not used, and delete it."""
        what = "does not match this job" if mismatch else "is damaged"
        self.note(f"note: {_shown(self.proof_path)}: the saved proof {what} ({_shown(reason)}): proved again")
        _remove(self.proof_path)

    def put_proof(self, payload: dict) -> None:
        """Save the proof (``Proof.to_dict()``) in its envelope; a failure to save is noted, not fatal."""
        from .output import write_bytes

        env = {"schema": PROOF_SCHEMA, **self._envelope(), "sha256": sha256_hex(canonical_json(payload, allow_nan=True)),
               "payload": payload}
        try:
            write_bytes(self.proof_path, json.dumps(env, sort_keys=True, allow_nan=True).encode())
        except OSError as exc:
            self.note(f"note: {_shown(self.folder)}: cannot save the proof ({exc.strerror or type(exc).__name__}); "
                      "the job goes on, but a rerun would prove again")

    def clear(self) -> None:
        """Remove this job's runs, its proof and any temporary file of an interrupted save; the folder if empty."""
        if self.folder.is_dir():
            for p in [*self.folder.glob(f"{self.key}-*"), *self.folder.glob(f".{self.key}*.tmp"), self.proof_path]:
                _remove(p)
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
    plan = _PLANS.get((text, tuple(controllers)))
    batches = batches_of(todo, runs_per_task(plan.cfg if plan is not None else load_config_text(text), trainer_mode))

    def cb(k, res):
        batch = batches[k]
        for run, tr in zip(batch.runs, res):
            t = Task(batch.controller, run)
            if cache is not None:
                cache.put(t, tr)
            if on_done:
                on_done(t, tr)

    results = executor.run(runner, batches, cb) if batches else []
    for batch, res in zip(batches, results):
        for run, tr in zip(batch.runs, res):
            out[batch.controller][run] = tr
    return out
