"""The Python API refuses what the CLI refuses, before any work, with one-line ``ConfigError`` messages."""

from __future__ import annotations

import pytest

import deepmpc_verify as dv
from deepmpc_verify import pipeline
from tests.conftest import EXAMPLES

SMALL = EXAMPLES / "wing-rock-small.yaml"


@pytest.fixture
def no_work(monkeypatch):
    """Any design is work: the refusals must come first."""
    def fail(*args, **kwargs):
        raise AssertionError("work started before the arguments were checked")

    monkeypatch.setattr(pipeline, "make_plan", fail)


@pytest.mark.parametrize("workers", [0, -3, 257, 1.5, True, "2"])
def test_certify_refuses_a_bad_number_of_workers(no_work, workers):
    with pytest.raises(dv.ConfigError) as exc:
        dv.certify(SMALL, runs=1, workers=workers)
    assert str(exc.value) == f"workers: must be an integer from 1 to 256, got {workers!r}"


def test_certify_refuses_an_out_that_is_a_file_or_under_one(no_work, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(dv.ConfigError, match=r"^out: .*file exists and is not a folder$"):
        dv.certify(SMALL, runs=1, out=f)
    with pytest.raises(dv.ConfigError, match=r"^out: .*is a file, not a folder$"):
        dv.certify(SMALL, runs=1, out=f / "below")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    with pytest.raises(dv.ConfigError, match="dangling"):
        dv.certify(SMALL, runs=1, out=tmp_path / "dangling")


@pytest.mark.parametrize("names", [["bogus"], [], "deep", ["deep", 3]])
def test_design_refuses_unknown_controllers(no_work, names):
    with pytest.raises(dv.ConfigError, match=r"^controllers: "):
        dv.design(SMALL, names)


def test_simulate_refuses_workers_and_controllers_the_plan_does_not_have():
    plan = dv.design(SMALL, ["deep"])
    with pytest.raises(dv.ConfigError, match=r"^workers: must be an integer"):
        dv.simulate(plan, runs=1, workers=0)
    with pytest.raises(dv.ConfigError, match=r"^controllers: \['tube'\] not designed in this plan"):
        dv.simulate(plan, runs=1, controllers=["tube"])
    with pytest.raises(dv.ConfigError, match=r"^controllers: unknown"):
        dv.simulate(plan, runs=1, controllers=["bogus"])


def test_report_refuses_an_out_that_is_a_file(tmp_path):
    plan = dv.design(SMALL, ["deep"])
    cert = dv.prove(plan)
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(dv.ConfigError, match=r"^out: .*exists and is not a folder$"):
        dv.report(cert, f)


def test_a_missing_config_named_like_a_shipped_example_names_the_example(no_work, tmp_path, monkeypatch):
    """As the CLI: the API reads the config through the same loader, so its error names the example too."""
    from deepmpc_verify.config import example_path

    monkeypatch.chdir(tmp_path)
    with pytest.raises(dv.ConfigError) as exc:
        dv.certify("wing-rock-small", runs=1)
    assert str(exc.value) == (f"wing-rock-small: no such file; 'wing-rock-small' is a shipped example: write it with "
                              f"deepmpc-verify example wing-rock-small > wing-rock-small.yaml (installed at "
                              f"{example_path('wing-rock-small')})")
