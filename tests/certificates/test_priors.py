"""The Prior interface: the stages use nothing else, and its answers match direct computations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import deepmpc_verify
from certificates import priors
from certificates.priors import ControlAffinePrior, LinearPrior, Prior, prior_for
from deepmpc_verify.config import Design, load_config

EXAMPLES = Path(deepmpc_verify.__file__).parent / "examples"


class ThirdKind(Prior):
    """A prior of another kind that answers every question through the interface only (by delegation).

    If a stage asked its prior anything outside the interface, or told the
    kinds apart by type, a design with this prior would fail or differ.
    """

    kind = "identified"

    def __init__(self, inner: Prior) -> None:
        super().__init__(inner.model)
        self._inner = inner

    A = property(lambda self: self._inner.A)
    B = property(lambda self: self._inner.B)
    constant_g = property(lambda self: self._inner.constant_g)

    def lipschitz_constants(self, x_min, x_max):
        return self._inner.lipschitz_constants(x_min, x_max)

    def ingredients(self, *args, **kwargs):
        return self._inner.ingredients(*args, **kwargs)

    def governor(self, *args):
        return self._inner.governor(*args)

    def tracking_mpc(self, *args, **kwargs):
        return self._inner.tracking_mpc(*args, **kwargs)

    def value_ellipsoid(self, *args):
        return self._inner.value_ellipsoid(*args)

    def value_constants(self, *args):
        return self._inner.value_constants(*args)

    def direct_route(self, *args):
        return self._inner.direct_route(*args)

    def transient_law(self, *args):
        return self._inner.transient_law(*args)


def test_a_third_kind_of_prior_goes_through_every_stage_unchanged(monkeypatch):
    path = EXAMPLES / "wing-rock-small.yaml"
    reference = deepmpc_verify.certify(path, runs=1, workers=1)
    made = []
    original = priors.prior_for

    def third(model):
        made.append(ThirdKind(original(model)))
        return made[-1]

    monkeypatch.setattr(priors, "prior_for", third)
    cert = deepmpc_verify.certify(path, runs=1, workers=1)  # in-process runs: the patched prior is used
    assert made and cert.plan.prior is made[-1] and cert.plan.prior.kind == "identified"
    assert cert.to_json() == reference.to_json()


def test_matched_norms_are_g_of_x_times_v_at_each_state():
    dz = Design(load_config(EXAMPLES / "wing-rock-nonlinear-g.yaml"))
    prior = dz.prior
    assert isinstance(prior, ControlAffinePrior) and not prior.constant_g
    rng = np.random.default_rng(3)
    x = rng.uniform(dz.x_min, dz.x_max, size=(2, 6, dz.d))  # (runs, steps + 1, d)
    v = rng.uniform(-1, 1, size=(2, 5, dz.m))
    x[1, 2] = np.nan
    got = prior.matched_norms(x, v)
    for r in range(2):
        for t in range(5):
            want = np.linalg.norm(prior.model.g(x[r, t]) @ v[r, t]) if np.all(np.isfinite(x[r, t])) else np.nan
            np.testing.assert_allclose(got[r, t], want, rtol=1e-14, equal_nan=True)
    lin = Design(load_config(EXAMPLES / "wing-rock.yaml")).prior
    assert isinstance(lin, LinearPrior)
    np.testing.assert_allclose(lin.matched_norms(x, v), np.linalg.norm(v @ lin.B.T, axis=-1), rtol=0)


def test_the_disturbance_witness_is_attained_and_below_the_sound_bound():
    dz = Design(load_config(EXAMPLES / "wing-rock-nonlinear-g.yaml"))
    prior = dz.prior
    radius = np.full(dz.m, 0.3)
    witness = prior.disturbance_witness(dz.x_min, dz.x_max, radius)
    delta_g = prior.lipschitz_constants(dz.x_min, dz.x_max)["delta_g"].sound
    assert 0 < witness <= delta_g * np.linalg.norm(radius) * (1 + 1e-12)
    # attained: some grid state and box corner reach it
    g0 = np.linalg.norm(prior.model.g(np.zeros(dz.d)) @ radius)
    assert witness >= g0 * (1 - 1e-12)


def test_an_unknown_model_has_no_prior():
    with pytest.raises(TypeError, match="no certificate interface"):
        prior_for(object())
