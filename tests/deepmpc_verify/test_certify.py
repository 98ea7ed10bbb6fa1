"""certify end to end: claims along trajectories, defects, report."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from deepmpc_verify.cli import main
from tests.conftest import EXAMPLES, figures_drawn


def short_config(tmp_path: Path, example: str = "wing-rock", steps: int = 130) -> Path:
    cfg = yaml.safe_load((EXAMPLES / f"{example}.yaml").read_text())
    cfg["simulation"]["steps"] = steps
    path = tmp_path / f"{example}-short.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("certify")
    out = tmp / "out"
    with figures_drawn():  # the report's figures are checked below
        code = main(["certify", str(short_config(tmp)), "--out", str(out), "--runs", "2", "--workers", "1", "--quiet"])
    return code, out


def test_every_claim_is_checked_and_nothing_certified_is_violated(paper_run):
    code, out = paper_run
    cert = json.loads((out / "certificate.json").read_text())
    claims = cert["simulation"]["claims"]
    assert len(claims) >= 14
    for name, c in claims.items():
        assert c["checked"] > 0, name
        assert set(c) >= {"checked", "violated", "min_slack"}
    assert cert["simulation"]["defects"] == []
    # The paper's design is not safety-certified (no tube, Proposition 1 refuted): exit 1 without any defect.
    assert cert["require"]["spec"] == "safety" and not cert["require"]["satisfied"]
    assert any(u.startswith("proposition1 or direct_invariance: ") for u in cert["require"]["unmet"])
    assert code == 1
    assert cert["simulation"]["observed"]["beta"]["value"] > 0
    assert cert["constants"]["beta"]["empirical"] == cert["simulation"]["observed"]["beta"]["value"]


def test_report_files_are_complete(paper_run):
    _, out = paper_run
    md = (out / "report.md").read_text()
    for heading in ("## Verdicts", "## Constants", "## Claims along the trajectories", "## Observed against certified",
                    "## The paper's figure", "## Phase plane", "## Value function", "## Choices made where the paper is silent"):
        assert heading in md
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 5 and "<img" in html
    assert "src='fig_" not in html  # self-contained: no external files


def test_report_re_renders_from_saved_results(paper_run, tmp_path, figures_on):
    _, out = paper_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    for name in ("report.md", "report.html", "fig_phase.png", "fig_states.png"):
        (copy / name).unlink()
    assert main(["report", str(copy)]) == 0
    assert (copy / "report.md").read_text() == (out / "report.md").read_text()
    assert (copy / "fig_phase.png").exists() and (copy / "fig_states.png").exists()


def test_small_disturbance_example_certifies_proposition1(tmp_path):
    out = tmp_path / "out"
    code = main(["certify", str(short_config(tmp_path, "wing-rock-small")), "--out", str(out), "--runs", "1", "--workers", "1",
                 "--quiet"])
    cert = json.loads((out / "certificate.json").read_text())
    assert cert["conditions"]["assumption1"]["verdict"] == "certified"
    assert cert["conditions"]["proposition1"]["verdict"] == "certified"
    assert cert["sets"]["tightening"]["feasible"]
    # Safety-certified (the default --require) though not all-certified (Theorem 1 is not): exit 0.
    assert not cert["all_certified"] and cert["require"]["satisfied"]
    assert code == 0
    claims = cert["simulation"]["claims"]
    assert claims["proposition1_ii"]["certified"] and claims["proposition1_ii"]["checked"] > 0
    assert claims["x_in_X"]["certified"] and claims["x_in_X"]["violated"] == 0


def test_the_direct_route_example_is_safety_certified_and_exits_0(tmp_path):
    """The paper's plant at 40 % of its disturbance: inside the direct frontier (47 %), far outside Proposition 1's."""
    out = tmp_path / "out"
    code = main(["certify", str(short_config(tmp_path, "wing-rock-direct", steps=200)), "--out", str(out), "--runs", "2",
                 "--workers", "1", "--quiet"])
    cert = json.loads((out / "certificate.json").read_text())
    cond = cert["conditions"]
    assert cond["direct_invariance"]["verdict"] == "certified" and cond["tightening"]["verdict"] == "certified"
    assert cond["proposition1"]["verdict"] == "refuted" and cond["theorem1"]["verdict"] == "refuted"
    assert cert["require"]["spec"] == "safety" and cert["require"]["satisfied"] and code == 0
    # Every run enters S at N_g and the route's claims hold at every certified step.
    entries = cert["simulation"]["direct_invariance"]
    assert entries["entered_runs"] == 2
    for name in ("direct_in_S", "direct_ultimate_bound", "direct_linear_law"):
        c = cert["simulation"]["claims"][name]
        assert c["certified"] and c["certified_steps"] > 0 and c["violated"] == 0
    report = (out / "report.md").read_text()
    assert report.splitlines()[2].startswith("**CERTIFIED (safety)**") and "(exit 0)" in report.splitlines()[2]
    assert "## Direct invariance route" in report and "2 of 2 runs of deep entered S" in report
    assert main(["certify", str(short_config(tmp_path, "wing-rock-direct", steps=200)), "--out", str(tmp_path / "all"),
                 "--runs", "1", "--workers", "1", "--quiet", "--require", "all"]) == 1
    headline = (tmp_path / "all" / "report.md").read_text().splitlines()[2]
    assert headline.startswith("**NOT CERTIFIED (all)**") and "assumption3" in headline and "(exit 1)" in headline


def test_a_broken_controller_is_reported_as_a_defect(tmp_path, monkeypatch, capsys):
    """Inflate u^a beyond its bound on purpose: the certified claim is violated, certify exits 1."""
    from controller.adaptive import AdaptiveLaw

    original = AdaptiveLaw.control
    monkeypatch.setattr(AdaptiveLaw, "control", lambda self, phi: original(self, phi) + 0.6)
    out = tmp_path / "out"
    code = main(["certify", str(short_config(tmp_path, steps=90)), "--out", str(out), "--runs", "1", "--workers", "1", "--quiet"])
    assert code == 1
    cert = json.loads((out / "certificate.json").read_text())
    assert "ua_bound" in cert["simulation"]["defects"]
    assert cert["simulation"]["claims"]["ua_bound"]["violated"] > 0
    err = capsys.readouterr().err
    assert err.startswith("DEFECT:") and "ua_bound" in err
    md = (out / "report.md").read_text()
    assert md.index("DEFECTS") < md.index("## Verdicts")


@pytest.mark.parametrize("mode", ["X_r", "tube"])
def test_two_input_plant_with_sampled_initial_states(tmp_path, wing_rock_path, mode):
    """certify on a 3-state, 2-input plant whose runs start at sampled states: every claim checked."""
    from tests.deepmpc_verify.test_experiment import multi_input_config

    cfg = yaml.safe_load(multi_input_config(wing_rock_path, 3))
    cfg["simulation"]["steps"] = 100
    cfg["monte_carlo"] = {"runs": 3, "initial_state": mode}
    path = tmp_path / "chain.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    main(["certify", str(path), "--out", str(out), "--workers", "1", "--quiet"])
    cert = json.loads((out / "certificate.json").read_text())
    claims = cert["simulation"]["claims"]
    assert cert["simulation"]["defects"] == []
    for name, c in claims.items():
        assert c["checked"] > 0, name
    with np.load(out / "trajectories.npz") as npz:
        x0s = npz["deep/x"][:, 0]
        assert np.allclose(x0s[0], cfg["simulation"]["x0"])
        assert not np.allclose(x0s[1], x0s[2])
        assert np.array_equal(npz["tube/x"][:, 0], x0s)  # every controller starts where the others do
    if mode == "tube":
        from controller.governor import Reference
        from controller.tracking_mpc import TrackingMPC

        # Sampled starts lie in the invariant tube X_c(0) = {V_m <= c} (zero reference; run 0 is x0).
        c = cert["constants"]["c"]["sound"]
        A, B = np.array(cfg["system"]["A"]), np.array(cfg["system"]["B"])
        mpc = TrackingMPC(A, B, np.diag(cfg["mpc"]["Q"]), np.diag(cfg["mpc"]["R"]), np.array(cert["terminal"]["Q_f"]),
                          cfg["mpc"]["horizon"], np.array(cfg["constraints"]["u_max"]), np.array(cert["sets"]["U_prime"]["u_max"]),
                          Reference.zero(3, 2))
        for x in x0s[1:]:
            assert mpc.solve(0, x, np.zeros(2)).value <= c * (1 + 1e-9)
