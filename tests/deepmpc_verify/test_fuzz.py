"""Fuzzing: mutated configs end with exit 0, 1 or 2, one line on error, never a traceback."""

from __future__ import annotations

import time

import pytest
import yaml
from hypothesis import HealthCheck, given, settings, strategies as st

from deepmpc_verify.cli import main
from tests.conftest import EXAMPLES


def _base() -> dict:
    cfg = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    cfg["simulation"].update(steps=15, controllers=["tube", "deep"])
    cfg["monte_carlo"]["runs"] = 1
    return cfg


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


values = st.one_of(
    st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True), st.booleans(), st.none(),
    st.sampled_from(["pi/6", "1/0", "__import__('os')", "x.y", "sin(", "", "1e400", "-3", "[1]", "relu", "tanh", "e**e**e**e"]),
    st.text(max_size=12), st.lists(st.integers(-3, 3), max_size=4), st.lists(st.lists(st.floats(-2, 2), max_size=3), max_size=3),
    st.dictionaries(st.sampled_from(["a", "horizon", "kind"]), st.integers(0, 3), max_size=2),
)


@st.composite
def mutated(draw):
    cfg = _base()
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(cfg) if p]
        path = draw(st.sampled_from(paths))
        parent = cfg
        for k in path[:-1]:
            parent = parent[k]
        action = draw(st.sampled_from(["replace", "replace", "replace", "delete", "add_key"]))
        if action == "replace":
            parent[path[-1]] = draw(values)
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.sampled_from(["extra", "horizn", "Q", "seed"]))] = draw(values)
        if not isinstance(cfg, dict):
            break
    return cfg


def _check(cfg, tmp_path, capsys):
    path = tmp_path / "fuzz.yaml"
    try:
        path.write_text(yaml.safe_dump(cfg))
    except (yaml.YAMLError, ValueError):
        return
    t0 = time.perf_counter()
    code = main(["certify", str(path), "--out", str(tmp_path / "out"), "--workers", "1", "--quiet"])
    err = capsys.readouterr().err
    assert code in (0, 1, 2), err
    assert "Traceback" not in err
    if code == 2:
        assert len(err.strip().splitlines()) == 1, err
    assert time.perf_counter() - t0 < 120


# The CI subset is derandomized (the same 25 mutations every run, so CI is deterministic); the slow study
# below explores new ones each time and its finds become cases here.
@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(cfg=mutated())
def test_mutated_configs_never_crash(cfg, tmp_path, capsys):
    _check(cfg, tmp_path, capsys)


@pytest.mark.parametrize("path, value", [
    (("constraints", "u_max"), 2.0323680895491576e157),  # its square overflows: Clarabel panicked, cvxpy refused inf data
    (("system", "A", 0, 1), 1e150),
])
def test_numbers_whose_squares_overflow_end_in_a_verdict_or_a_one_line_error(path, value, tmp_path, capsys):
    """Found by the fuzz: huge numbers made a solver panic (a BaseException) or cvxpy refuse the data (exit 3)."""
    cfg = _base()
    parent = cfg
    for k in path[:-1]:
        parent = parent[k]
    parent[path[-1]] = value
    _check(cfg, tmp_path, capsys)


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(cfg=mutated())
def test_mutated_configs_never_crash_long(cfg, tmp_path, capsys):
    _check(cfg, tmp_path, capsys)
