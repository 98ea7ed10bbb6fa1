"""Monte Carlo executors: local processes and a Dask cluster give the in-process results exactly."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from deepmpc_verify.montecarlo import DaskExecutor, InProcess, LocalProcesses, run_monte_carlo
from tests.conftest import EXAMPLES

FIELDS = ("x", "u", "u_a", "u_m", "h", "V", "K_norms", "phi", "mpc_inputs")


@pytest.fixture(scope="module")
def short_text():
    cfg = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    cfg["simulation"]["steps"] = 70
    return yaml.safe_dump(cfg)


@pytest.fixture(scope="module")
def reference(short_text):
    return run_monte_carlo(short_text, ["tube", "deep"], 2, InProcess())


def _same(a, b):
    for name in a:
        for ra, rb in zip(a[name], b[name]):
            for f in FIELDS:
                assert np.array_equal(getattr(ra, f), getattr(rb, f)), (name, f)
            assert ra.events == [{**e, "seconds": ra_e["seconds"]} for e, ra_e in zip(rb.events, ra.events)]


def test_local_processes_equal_in_process(short_text, reference):
    _same(reference, run_monte_carlo(short_text, ["tube", "deep"], 2, LocalProcesses(2)))


def test_dask_local_cluster_equals_in_process(short_text, reference):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        with DaskExecutor(client.scheduler.address) as executor:  # by address, as --scheduler does
            result = run_monte_carlo(short_text, ["tube", "deep"], 2, executor)
            assert executor.workers == 2
    _same(reference, result)


# --------------------------------------------------------------------------- runs side by side (run_batch)

TRAJECTORY_ARRAYS = ("x", "u", "u_a", "u_m", "h", "h_det", "x_ref", "u_ref", "V", "K_norms", "predicted_next",
                     "terminal", "mpc_inputs", "phi")


def _same_bits(a, b):
    """Every array byte for byte, every event and count equal (timings aside: step_us, run_s, seconds)."""
    for f in TRAJECTORY_ARRAYS:
        assert getattr(a, f).tobytes() == getattr(b, f).tobytes(), f
    untimed = [[{k: v for k, v in e.items() if k != "seconds"} for e in tr.events] for tr in (a, b)]
    assert untimed[0] == untimed[1]
    for f in ("qp_fallbacks", "diverged_at", "episodes", "episode_rms_tracking"):
        assert getattr(a, f) == getattr(b, f), f


def _text(example, **simulation):
    cfg = yaml.safe_load((EXAMPLES / example).read_text())
    cfg["simulation"].update(simulation)
    return yaml.safe_dump(cfg)


@pytest.mark.parametrize("example,steps", [("wing-rock.yaml", 120), ("wing-rock-episodes.yaml", 60)],
                         ids=["paper", "episodes"])
def test_runs_side_by_side_are_the_runs_alone(example, steps):
    """run_batch (closed loops stepped together, trainings in lockstep, floors at once) gives each run's
    trajectory of run_task bit for bit, for every controller; several episodes included."""
    from deepmpc_verify.montecarlo import Batch, Task, run_batch, run_task

    text = _text(example, steps=steps)
    names = tuple(yaml.safe_load(text)["simulation"]["controllers"])
    for name in names:
        together = run_batch(text, names, Batch(name, (0, 1, 2, 3)))
        for run, tr in zip((0, 1, 2, 3), together, strict=True):
            _same_bits(tr, run_task(text, names, Task(name, run)))
            assert tr.run_s > 0 and tr.step_us.min() >= 0
        if name in ("shallow", "deep"):
            assert all(e["status"] == "applied" and e["loss_floor"] is not None for tr in together for e in tr.events)


def test_runs_that_diverge_side_by_side_stop_alone(monkeypatch):
    """With a divergence limit that some runs cross (sampled starts) and others do not, each run stops where
    it would alone, and the others go on."""
    import controller.closed_loop as cl
    from deepmpc_verify.montecarlo import Batch, Task, run_batch, run_task

    cfg = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    cfg["simulation"]["steps"] = 80
    cfg["monte_carlo"]["initial_state"] = "X_r"
    text, names, runs = yaml.safe_dump(cfg), ("tube", "deep"), (0, 1, 2, 3, 4)
    for name in names:
        peaks = [float(np.abs(run_task(text, names, Task(name, r)).x[1:]).max()) for r in runs]
        monkeypatch.setattr(cl, "DIVERGENCE_LIMIT", float(np.median(peaks)))
        together = run_batch(text, names, Batch(name, runs))
        alone = [run_task(text, names, Task(name, r)) for r in runs]
        monkeypatch.setattr(cl, "DIVERGENCE_LIMIT", 1e9)
        for a, b in zip(together, alone, strict=True):
            _same_bits(a, b)
        stops = {tr.diverged_at for tr in alone}
        assert None in stops and len(stops) > 1, stops


def test_batches_are_a_fixed_assignment_of_runs():
    from deepmpc_verify.montecarlo import Batch, Task, batches_of

    tasks = [Task(c, r) for r in range(7) for c in ("tube", "deep")]
    assert batches_of(tasks, 3) == [Batch("deep", (0, 1, 2)), Batch("deep", (3, 4, 5)), Batch("deep", (6,)),
                                    Batch("tube", (0, 1, 2)), Batch("tube", (3, 4, 5)), Batch("tube", (6,))]
    # A resumed job leaves the saved runs out of their batches; the others keep theirs.
    left = [t for t in tasks if t.run not in (1, 3)]
    assert batches_of(left, 3)[:3] == [Batch("deep", (0, 2)), Batch("deep", (4, 5)), Batch("deep", (6,))]


def test_results_do_not_depend_on_the_runs_per_task(short_text, reference, monkeypatch):
    """Tasks of one run each on 2 workers give the in-process results of the default grouping (2 runs a task)."""
    import deepmpc_verify.montecarlo as mc

    monkeypatch.setattr(mc, "RUNS_PER_TASK", 1)
    _same(reference, run_monte_carlo(short_text, ["tube", "deep"], 2, LocalProcesses(2)))
