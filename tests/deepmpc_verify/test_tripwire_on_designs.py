"""On the shipped examples and on plants no other test uses, no sound side is beaten by its witness.

The certificate's own tripwire reports breaches; here the sides are also
compared directly, and the verdicts of the shipped examples are pinned
(issue 10: unchanged, except where they were wrong).
"""

from __future__ import annotations

import pytest
import yaml

from deepmpc_verify.build import make_plan
from deepmpc_verify.pipeline import prove
from deepmpc_verify.config import load_config, load_config_text
from tests.conftest import EXAMPLES

PAPER = {"assumption1": "certified", "assumption2": "certified", "assumption3": "refuted", "theorem1": "refuted",
         "theorem1_strengthened": "refuted"}
#: ``transient`` is judged at the design's start x0 here (no simulation): proven where the direct route is certified.
SHIPPED = {
    "wing-rock": {**PAPER, "proposition1": "refuted", "direct_invariance": "refuted", "tightening": "refuted",
                  "transient": "inconclusive"},
    "wing-rock-small": {**PAPER, "proposition1": "certified", "direct_invariance": "certified", "tightening": "certified",
                        "transient": "certified"},
    "wing-rock-direct": {**PAPER, "proposition1": "refuted", "direct_invariance": "certified", "tightening": "certified",
                         "transient": "certified"},
    "wing-rock-episodes": {**PAPER, "proposition1": "refuted", "direct_invariance": "refuted", "tightening": "refuted",
                           "transient": "inconclusive"},
    "pendulum": {**PAPER, "proposition1": "refuted", "direct_invariance": "inconclusive", "tightening": "inconclusive",
                 "transient": "inconclusive"},
    "wing-rock-nonlinear-g": {**PAPER, "proposition1": "refuted", "direct_invariance": "inconclusive",
                              "tightening": "inconclusive", "transient": "inconclusive"},
}

DUFFING = """
name: Duffing oscillator with a softening spring (unseen by other tests)
system:
  dt: 0.05
  time: continuous
  states: [q, p]
  inputs: [force]
  f: ["p", "-q + 0.3*q**3 - 0.2*p"]
  g: [["0"], ["1 + 0.2*cos(q)"]]
constraints: {x_min: [-0.8, -1.2], x_max: [0.8, 1.2], u_max: 1.5}
uncertainty:
  bound: auto
  model: {kind: expression, h: ["0.05*sin(2*q) + 0.02*p"], noise_bound: 0.01}
mpc: {horizon: 15, Q: [1, 0.5], R: [1], governor: {horizon: 60}}
adaptive: {theta: 0.4, W_bar: [0.05]}
network: {layers: [2, 4, 3], activations: [tanh, tanh]}
simulation: {x0: [0.3, 0.0], steps: 100}
"""

CHAIN = """
name: three-state chain with two inputs (unseen by other tests)
system:
  states: [a, b, c]
  inputs: [u1, u2]
  A: [[1.0, 0.1, 0.0], [0.0, 0.98, 0.1], [0.05, 0.0, 0.97]]
  B: [[0.0, 0.0], [0.1, 0.0], [0.0, 0.08]]
constraints: {x_min: [-1, -1, -1], x_max: [1, 1, 1], u_max: [1, 0.8]}
uncertainty:
  bound: auto
  model: {kind: expression, h: ["0.05*tanh(a + b)", "0.03*c*c - 0.01"], noise_bound: 0.005}
mpc: {horizon: 12, Q: [1, 1, 2], R: [1, 0.5], governor: {horizon: 50}}
adaptive: {theta: 0.3, W_bar: [0.05, 0.05]}
network: {layers: [3, 5, 3], activations: [relu, tanh], shallow_layers: [3, 3]}
simulation: {x0: [0.2, -0.1, 0.1], steps: 100}
"""


def _assert_no_breach(cert):
    assert cert["tripwire"]["breaches"] == {}
    for name, k in cert["constants"].items():
        if k["sound"] is None or k["empirical"] is None:
            continue
        if k["role"] == "upper":
            assert k["sound"] >= k["empirical"] * (1 - 1e-12), name
        else:
            assert k["sound"] <= k["empirical"] * (1 + 1e-12), name
    hb = cert["bounds"]["h_bound"]
    assert all(s >= e for s, e in zip(hb["sound"], hb["empirical"]))


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_examples_have_no_breach_and_keep_their_verdicts(name):
    cfg = load_config(EXAMPLES / f"{name}.yaml")
    cert = prove(make_plan(cfg)).data
    _assert_no_breach(cert)
    assert cert["verdicts"] == SHIPPED[name]


@pytest.mark.parametrize("text", [DUFFING, CHAIN], ids=["duffing", "chain"])
def test_unseen_plants_have_no_breach(text):
    cfg = load_config_text(yaml.safe_dump(yaml.safe_load(text)))
    cert = prove(make_plan(cfg)).data
    _assert_no_breach(cert)
    assert cert["verdicts"]["assumption1"] == "certified"
