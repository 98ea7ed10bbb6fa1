"""The tracking error |x_t - x^r_t| in simulation.json, against the saved trajectories."""

from __future__ import annotations

import numpy as np
import pytest

import deepmpc_verify as dv
from tests.conftest import EXAMPLES


def test_rms_tracking_is_computed_from_the_state_and_the_reference():
    plan = dv.design(EXAMPLES / "wing-rock-small.yaml", controllers=["tube", "deep"])
    sim = dv.simulate(plan, runs=2, workers=1)
    for name in ("tube", "deep"):
        arr, c = sim.arrays[name], sim.summary["controllers"][name]
        per_run = []
        for r in range(arr["x"].shape[0]):
            x, xr = arr["x"][r], arr["x_ref"][r]
            T = xr.shape[0]
            per_run.append(np.sqrt(np.mean([np.dot(x[t] - xr[t], x[t] - xr[t]) for t in range(T)])))
        assert c["rms_tracking_per_run"] == pytest.approx(per_run, rel=1e-12)
        assert c["rms_tracking"] == pytest.approx(np.mean(per_run), rel=1e-12)
        assert c["rms_tracking_std"] == pytest.approx(np.std(per_run, ddof=1), rel=1e-9)
        # The governor's transient is in |x_t| but not in the tracking error.
        assert c["rms_tracking"] < c["rms_state"]
