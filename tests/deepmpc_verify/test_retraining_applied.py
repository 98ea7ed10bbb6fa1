"""An applied retraining changes the features phi, and deep MPC with retraining differs from deep_frozen.

Issue 16: a mutant that dropped the new weights when a training event was marked ``applied`` survived every
test. Here the features the loop used are recomputed with the initial network: equal before the first weights
arrive, different from then on; and deep (retrained) and deep_frozen (the same initial network, never
retrained) share their trajectory exactly until then and part after.
"""

from __future__ import annotations

import numpy as np
import pytest

import deepmpc_verify as dv
from deepmpc_verify.build import make_controller
from tests.conftest import EXAMPLES


@pytest.fixture(scope="module")
def runs():
    plan = dv.design(EXAMPLES / "wing-rock-small.yaml", controllers=["deep", "deep_frozen"])
    sim = dv.simulate(plan, runs=1, workers=1)
    return plan, sim


def _initial_features(plan, name, x):
    net = make_controller(plan, name, 0).learning.network
    return np.array([net.features(xt) for xt in x])


def test_an_applied_retraining_changes_phi_from_the_step_it_arrives(runs):
    plan, sim = runs
    arr, events = sim.arrays["deep"], sim.trajectories["deep"][0].events
    applied = [e for e in events if e["status"] == "applied"]
    assert applied, "the example retrains"
    first = applied[0]
    assert first["loss_after"] < first["loss_before"]  # its weights are new, not the initial ones kept
    ta = first["t_applied"]
    T = arr["phi"].shape[1]
    phi0 = _initial_features(plan, "deep", arr["x"][0, :T])
    used = arr["phi"][0]
    # Before the weights arrive the loop uses the initial network (to rounding: the loop's in-place path).
    np.testing.assert_allclose(used[:ta], phi0[:ta], rtol=1e-13, atol=1e-15)
    # From t_applied on it uses the new network: at every later step phi differs from the initial network's.
    gap = np.abs(used[ta:] - phi0[ta:]).max(axis=1)
    assert gap.min() > 1e-9, f"phi unchanged at t = {ta + int(gap.argmin())} after a retraining applied at {ta}"


def test_deep_with_retraining_parts_from_deep_frozen_when_the_first_weights_arrive(runs):
    plan, sim = runs
    deep, frozen = sim.arrays["deep"], sim.arrays["deep_frozen"]
    assert not sim.trajectories["deep_frozen"][0].events  # deep_frozen never trains
    ta = next(e["t_applied"] for e in sim.trajectories["deep"][0].events if e["status"] == "applied")
    # Same initial network, reference and noise: identical up to the first applied retraining ...
    np.testing.assert_array_equal(deep["phi"][0, :ta], frozen["phi"][0, :ta])
    np.testing.assert_array_equal(deep["x"][0, : ta + 1], frozen["x"][0, : ta + 1])
    np.testing.assert_array_equal(deep["u_a"][0, :ta], frozen["u_a"][0, :ta])
    # ... and different from then on: the adaptive input at t_applied already uses the new features.
    assert np.abs(deep["u_a"][0, ta] - frozen["u_a"][0, ta]).max() > 0
    assert np.abs(deep["x"][0, ta + 2:] - frozen["x"][0, ta + 2:]).max(axis=1).min() > 0
