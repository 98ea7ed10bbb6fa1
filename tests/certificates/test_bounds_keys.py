"""``bounds.W_bar_sq_sum`` (the paper's ``W_bar = sum_i W_bar_i^2``) and its deprecated alias ``bounds.W_bar``.

The config's ``adaptive.W_bar`` is the list of radii ``W_bar_i``; the certificate's number is the sum of their
squares, so it has its own name. ``bounds.W_bar`` stays for one release with the same value, and the section says it
is deprecated.
"""

from __future__ import annotations

import json
import math
from fractions import Fraction

import numpy as np
import pytest
import yaml

from certificates.bounds import DEPRECATED_W_BAR, disturbance_bounds
from deepmpc_verify.build import make_plan
from deepmpc_verify.config import load_config_text
from deepmpc_verify.pipeline import prove
from tests.conftest import EXAMPLES
from tests.deepmpc_verify.test_experiment import multi_input_config


def _sum_of_squares(values) -> float:
    """sum_i W_bar_i^2 from the config's numbers, computed here on its own (exact, then the nearest double)."""
    return float(sum((Fraction(float(v)) ** 2 for v in values), Fraction(0)))


@pytest.mark.parametrize("W_bar", [[0.25], [0.2, 1.2], [0.1, 0.2, 0.3]])
def test_the_section_holds_the_sum_of_squares_under_its_name_and_the_alias(W_bar):
    m = len(W_bar)
    b = disturbance_bounds(np.eye(m), np.ones(m), np.array(W_bar), 2.0, np.full(m, 0.1)).to_dict()
    assert b["W_bar_sq_sum"] == b["W_bar"]
    assert b["W_bar_sq_sum"] == pytest.approx(_sum_of_squares(W_bar), rel=1e-15)
    assert b["W_bar_sq_sum"] >= _sum_of_squares(W_bar)  # rounded up: a sound upper bound
    assert b["deprecated"] == {"W_bar": DEPRECATED_W_BAR}
    assert "W_bar_sq_sum" in DEPRECATED_W_BAR and "deprecated" in DEPRECATED_W_BAR


def test_the_paper_example_says_0_0625_for_a_radius_of_0_25():
    b = disturbance_bounds(np.array([[0.0], [0.05]]), np.array([math.pi / 4]), np.array([0.25]), 2.0,
                           np.array([0.2])).to_dict()
    assert b["W_bar_sq_sum"] == b["W_bar"] == 0.0625
    assert b["ua_max"] == 0.5  # sqrt(W_bar_sq_sum) sigma


def test_tube_mpc_has_no_adaptive_input():
    b = disturbance_bounds(np.eye(1), np.ones(1), None, None, np.full(1, 0.1))
    assert b.W_bar_sq_sum == b.W_bar == 0.0 and b.to_dict()["W_bar_sq_sum"] == 0.0


def test_the_dataclass_keeps_the_old_attribute_as_an_alias():
    b = disturbance_bounds(np.eye(2), np.ones(2), np.array([0.2, 0.3]), 2.0, np.full(2, 0.1))
    assert b.W_bar == b.W_bar_sq_sum == pytest.approx(0.13)


@pytest.fixture(scope="module")
def two_input_certificate(tmp_path_factory):
    """A certificate of a 2-input design with W_bar = [0.2, 0.3] and uncertainty.scale = 0.5, through JSON."""
    cfg = yaml.safe_load(multi_input_config(EXAMPLES / "wing-rock.yaml", 3))
    cfg["adaptive"]["W_bar"] = [0.2, 0.3]
    cfg["uncertainty"]["scale"] = 0.5
    text = yaml.safe_dump(cfg)
    data = json.loads(json.dumps(prove(make_plan(load_config_text(text))).data))
    return yaml.safe_load(text), data


def test_the_certificate_holds_both_keys_equal_to_the_sum_of_squares_of_the_config(two_input_certificate):
    cfg, cert = two_input_certificate
    scale = cfg["uncertainty"].get("scale", 1.0)
    expected = _sum_of_squares([scale * w for w in cfg["adaptive"]["W_bar"]])  # 0.5^2 (0.2^2 + 0.3^2) = 0.0325
    assert expected == pytest.approx(0.0325)
    bounds = cert["bounds"]
    assert bounds["W_bar_sq_sum"] == bounds["W_bar"]
    assert bounds["W_bar_sq_sum"] == pytest.approx(expected, rel=1e-15) and bounds["W_bar_sq_sum"] >= expected
    assert bounds["deprecated"]["W_bar"] == DEPRECATED_W_BAR
    # u^a_max = sqrt(W_bar_sq_sum) sigma, the paper's definition
    assert bounds["ua_max"] == pytest.approx(math.sqrt(bounds["W_bar_sq_sum"]) * bounds["sigma"], rel=1e-12)
