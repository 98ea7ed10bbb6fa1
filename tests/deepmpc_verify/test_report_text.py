"""The report's text as a reviewer of the control design reads it (issue 14).

One short ``certify`` run of the paper's design (not certified) gives the
files; each test renders ``report.md`` / ``report.html`` from them (figures
aside) or from a copy with one thing changed: a ``frontier.json`` added, the
requirement met, a claim within its tolerance, an older certificate without
the optional keys. The paper-label test also renders the prove-only report of
every shipped example.
"""

from __future__ import annotations

import copy
import json
import re
import shutil
from pathlib import Path

import pytest
import yaml

import deepmpc_verify as dv
from deepmpc_verify import reporting
from deepmpc_verify.cli import main
from deepmpc_verify.config import ConfigError
from tests.conftest import EXAMPLES

#: The paper's cross-reference labels, as the issue states them, and as the browser test does.
LABEL = re.compile(r"\b(as|lem|prop|th|e):[a-z_]+")
ANY_LABEL = re.compile(r"\b(?:as|lem|prop|th|thm|e|eq|sec|fig):[A-Za-z_]+")


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """The results folder of a short certify run of wing-rock.yaml (2 runs of 100 steps)."""
    tmp = tmp_path_factory.mktemp("report-text")
    cfg = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    cfg["simulation"]["steps"] = 100
    path = tmp / "wing-rock.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp / "out"
    assert main(["certify", str(path), "--out", str(out), "--runs", "2", "--workers", "1", "--quiet"]) == 1
    return out


@pytest.fixture(scope="module")
def res(folder) -> dict:
    return reporting.load_results(folder)


def _text(res: dict) -> tuple[str, str]:
    """``report.md`` and ``report.html`` of ``res``, without figures."""
    return reporting.markdown(res, {}), reporting.html_report(res, {})


def _with_cert(res: dict, change) -> dict:
    out = {**res, "cert": copy.deepcopy(res["cert"])}
    change(out["cert"])
    return out


def _section(md: str, title: str) -> str:
    return md.split(f"\n## {title}", 1)[1].split("\n## ", 1)[0]


def _row(md: str, name: str) -> list[str]:
    """The cells of the verdicts table's row of condition ``name``."""
    table = _section(md, "Verdicts")
    line = next(ln for ln in table.splitlines() if ln.startswith((f"| {name}: ", f"| {name} |")))
    return [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]


# --------------------------------------------------------------------------- 1. the headline


def test_the_headline_comes_first_with_the_reason_from_the_numbers_and_the_knobs(res):
    md, _ = _text(res)
    lines = md.splitlines()
    assert lines[2].startswith("**NOT CERTIFIED (safety)**: unmet: ") and lines[2].endswith("(exit 1).")
    why, knobs = lines[4], lines[6]
    p1 = res["cert"]["conditions"]["proposition1"]["sound"]
    ratio = f"{p1['lhs'] / p1['rhs']:.3g}x too large"
    assert why.startswith("**Why**: ")
    assert (f"w'_max = delta_g u^a_max + w_max = {reporting._fmt(p1['lhs'])} must be below c1 c / (c2 c3) = "
            f"{reporting._fmt(p1['rhs'])}: {ratio}") in why
    margin = res["cert"]["conditions"]["tightening"]["margin"]
    assert f"needs {1 - margin:.3g}x its room (relative margin {reporting._fmt(margin)})" in why
    assert knobs.startswith("**What would move it**: ") and "adaptive.W_bar" in knobs
    assert "`deepmpc-verify frontier CONFIG`" in knobs  # no frontier.json here: how to measure it
    # "Controller certified: deep" read as "deep is certified" on a refuted design.
    assert "Controller certified" not in md and "Certificate for controller: **deep**" in md


def test_a_met_requirement_says_certified_by_what_and_exit_0(res):
    def met(cert):
        """A design that meets safety: the verdicts themselves (the report recomputes the rest from them)."""
        from deepmpc_verify.requirements import evaluate

        for name in ("assumption1", "assumption2", "tightening", "direct_invariance", "transient"):
            c = cert["conditions"][name]
            c.update(verdict="certified", reason=None)
            for key in ("sound", "sub_conditions", "defect", "observed_outside_X"):
                c.pop(key, None)
        for run in cert["transient"]["runs"]:
            run["proven"] = True
        cert["transient"]["unproven_runs"] = []
        cert["verdicts"] = {n: c["verdict"] for n, c in cert["conditions"].items() if n in cert["verdicts"]}
        cert["require"] = evaluate(cert, "safety")
        cert["guarantee"]["holds"] = True

    md, html = _text(_with_cert(res, met))
    head = md.splitlines()[2]
    assert head.startswith("**CERTIFIED (safety)**") and "(exit 0)" in head and "direct_invariance" in head
    assert "**Why**" not in md and "<b>CERTIFIED (safety)</b>" in html


def test_what_is_proven_and_what_is_only_observed_comes_before_the_tables(res):
    md, _ = _text(res)
    summary = _section(md, reporting.SUMMARY_TITLE)
    assert md.index(reporting.SUMMARY_TITLE) < md.index("## Verdicts")
    for item in ("**Proven**", "**Not proven**", "**Direct invariance route**", "**Tube**", "**Frontier**: not computed",
                 "**Only observed**"):
        assert item in summary, item
    assert "x_in_X" in summary.split("**Only observed**", 1)[1] and "statistical bounds, not proven" in summary
    assert f"## {reporting.STAT_TITLE}" in md and "Not proofs:" in _section(md, reporting.STAT_TITLE)


def _frontier(cert: dict, sha: str | None = None) -> dict:
    entry = {"largest_certified": 0.4728, "bracket": [0.4728, 0.4752], "verdict_at_1": "refuted",
             "margin_at_1": -3.05, "status": "bracketed", "non_monotone": []}
    return {"schema": "deepmpc-verify/frontier/v1", "config_sha256": sha or cert["config_sha256"],
            "headline": "this design is certified up to 47.2 % of its disturbance by the direct route",
            "scale": {"meaning": "s multiplies the whole uncertainty",
                      "conditions": {"direct_invariance": entry,
                                     "proposition1": {**entry, "largest_certified": 0.008996,
                                                      "bracket": [0.008996, 0.009018]}}},
            "sensitivity": {"most_sensitive": {"direct_invariance": {"knob": "constraints.u_max",
                                                                     "change": "u_max x 1.1", "ratio": 1.23}}}}


def test_a_frontier_json_in_the_folder_gives_the_knobs_by_how_much_and_its_own_section(folder, res, tmp_path):
    d = tmp_path / "res"
    shutil.copytree(folder, d)
    (d / "frontier.json").write_text(json.dumps(_frontier(res["cert"])))
    md, _ = _text(reporting.load_results(d))
    knobs = md.splitlines()[6]
    assert "certified up to 47.2 % of this disturbance by the direct route" in knobs and "(frontier.json)" in knobs
    assert "up to 0.899 % by Proposition 1" in knobs and "u_max x 1.1 (x1.23)" in knobs
    assert f"## {reporting.FRONTIER_TITLE}" in md
    assert "| direct_invariance | 0.4728 | [0.4728, 0.4752] | refuted | -3.05 | bracketed |" in md
    # Of another config: said, and not used in the headline.
    (d / "frontier.json").write_text(json.dumps(_frontier(res["cert"], sha="0" * 64)))
    md, _ = _text(reporting.load_results(d))
    assert "47.2 %" not in md.splitlines()[6] and "of another config" in md
    # Damaged: a ConfigError naming the file, as for every file the report reads.
    (d / "frontier.json").write_text(json.dumps({"scale": {"conditions": {"x": {"largest_certified": "big"}}}}))
    with pytest.raises(ConfigError, match="frontier.json"):
        reporting.load_results(d)


# --------------------------------------------------------------------------- 2. the verdicts table


def test_each_sub_condition_once_and_theorem1_shows_its_own_sound_and_empirical_sides(res):
    md, _ = _text(res)
    table = _section(md, "Verdicts")
    assert "| — assumption" not in table and "| — proposition1_condition" not in table
    conds = res["cert"]["conditions"]
    for name in ("theorem1", "theorem1_strengthened"):
        row = _row(md, name)
        assert "and Proposition 1's condition and Assumptions 1-3 (above)" in row[2]
        head = conds[name]["sub_conditions"][conds[name]["headline"]]
        fmt = reporting._fmt
        assert row[3].startswith(f"{fmt(head['sound']['lhs'])} < {fmt(head['sound']['rhs'])}")
        assert row[4].startswith(f"{fmt(head['empirical']['lhs'])} < {fmt(head['empirical']['rhs'])}")
        assert head["sound"]["lhs"] != head["empirical"]["lhs"]  # else the test could not tell them apart


def test_missing_sides_of_beta_are_explained_in_the_cell(res):
    md, _ = _text(res)
    table = _section(md, "Verdicts")
    assert "— < —" not in table and "< —" not in table and "| -inf |" not in table
    beta = next(ln for ln in table.splitlines() if ln.startswith("| — beta | refuted | beta < c1 m / (sqrt(2)"))
    assert "no sound beta exists (nothing proves Assumption 3)" in beta
    assert re.search(r"-inf \(gamma\^2 = [0-9.]+ >= 1/2, no beta > 0 satisfies it\)", beta)


def test_the_tightening_inequality_is_printed_once(res):
    md, _ = _text(res)
    reason = res["cert"]["sets"]["tightening"]["reason"]
    assert reason and md.count(reason) == 1
    assert reporting.TIGHTENING_REF in _section(md, "Sets")


# --------------------------------------------------------------------------- 3. numbers


def test_numbers_never_wrap_inside_in_html(res):
    _, html = _text(res)
    assert ".num{white-space:nowrap}" in html
    outside = re.sub(r'<span class="num">[^<]*</span>', "", html.split("</style>", 1)[1])
    text = re.sub(r"<[^>]*>", " ", outside)
    assert re.findall(r"\d(?:\.\d+)?e[-+]\d", text) == []
    assert '<span class="num">1.000e-06</span>' in html or '<span class="num">-1.000e-06</span>' in html


# --------------------------------------------------------------------------- 4. claims


def test_claims_state_their_tolerance_and_why_one_is_not_certified(res):
    def within(cert):
        cert["simulation"]["claims"]["later_inputs"]["min_slack"] = -4.4e-16

    md, _ = _text(_with_cert(res, within))
    table = _section(md, "Claims along the trajectories")
    header = table.split("\n| ", 2)[1]
    assert "tolerance" in header and "certified (why not)" in header
    later = next(ln for ln in table.splitlines() if ln.startswith("| later_inputs |"))
    tol = res["cert"]["simulation"]["claims"]["later_inputs"]["tolerance"]
    assert f"| {tol.split(' (')[0]} |" in later and "ok: within tolerance (min slack -4.400e-16" in later
    assert f"is {tol}" in table.split("\n| ", 1)[0]  # spelled out once, above the table
    x = next(ln for ln in table.splitlines() if ln.startswith("| x_in_X |"))
    failing = [p["premise"] for p in res["cert"]["simulation"]["claims"]["x_in_X"]["premises"] if not p["holds"]]
    assert failing and f"no: premise not proven: {failing[0]}" in x


# --------------------------------------------------------------------------- 5. paper labels


def test_paper_names_replace_every_label_of_the_paper():
    for label in reporting.PAPER_NAMES:
        assert not ANY_LABEL.search(reporting.paper_names(f"see {label} here")), label
    cases = {"nothing proves Assumption as:notation_small_gain (eps_j)": "nothing proves Assumption 3 (small "
                                                                        "reconstruction error) (eps_j)",
             "gamma = 1 - c1/c2 (Lemma lem:stability, iv)": "gamma = 1 - c1/c2 (Lemma 3 (iv))",
             "(proof of lem:stability, iii)": "(proof of Lemma 3 (iii))",
             "(Proposition prop:main_tube)": "(Proposition 1 (invariant and attractive tubes))",
             "(before Theorem th:asymptotic)": "(before Theorem 1)",
             "the controller (projection e:projection)": "the controller (the projection of the adaptive law)",
             "(the projection e:projection of the adaptive law)": "(the projection of the adaptive law)",
             "u_max (the first-input constraint of e:MPC)": "u_max (the first-input constraint of the tracking MPC "
                                                           "(eq. MPC))",
             "the bounds as:bounds_uncertainty": "the bounds Assumption 2 (bounded uncertainty)",
             "a file:///x and u_max: 3": "a file:///x and u_max: 3"}
    for text, want in cases.items():
        assert reporting.paper_names(text) == want
    assert not ANY_LABEL.search(reporting.paper_names("an unknown e:some_label and lem:other"))


def test_no_paper_label_in_the_report_of_the_run(folder):
    for name in ("report.md", "report.html"):
        text = (folder / name).read_text()
        assert not LABEL.search(text) and not ANY_LABEL.search(text), (name, ANY_LABEL.findall(text))


@pytest.mark.parametrize("example", sorted(p.stem for p in EXAMPLES.glob("*.yaml") if p.stem != "wing-rock"))
def test_no_paper_label_in_the_report_of_a_shipped_example(example, tmp_path):
    """The design and proof of every other shipped example (no simulation: its claims are those of the run above)."""
    cert = dv.prove(dv.design(dv.load_config(EXAMPLES / f"{example}.yaml")))
    dv.report(cert, tmp_path)
    for name in ("report.md", "report.html"):
        text = (tmp_path / name).read_text()
        assert not ANY_LABEL.search(text), (name, sorted(set(ANY_LABEL.findall(text))))


# --------------------------------------------------------------------------- 6. legend, old folders


def test_a_legend_names_every_term_the_tables_use(res):
    md, _ = _text(res)
    legend = _section(md, reporting.LEGEND_TITLE)
    for term in ("sound", "empirical", "gap", "margin", "—", "certified", "inconclusive", "refuted", "defect",
                 "tolerance"):
        assert f"**{term}**" in legend, term
    assert md.index(reporting.LEGEND_TITLE) < md.index("## Verdicts")


def test_a_certificate_without_the_newer_optional_keys_still_renders(res):
    def older(cert):
        cert["require"].pop("status", None)
        for c in cert["simulation"]["claims"].values():
            c.pop("tolerance", None)
        for name in ("theorem1", "theorem1_strengthened"):
            cert["conditions"][name].pop("headline", None)
        for c in cert["conditions"].values():
            for part in c.get("sub_conditions", {}).values():
                part.pop("sound", None)
                part.pop("empirical", None)

    md, html = _text(_with_cert(res, older))
    assert md.splitlines()[2].startswith("**NOT CERTIFIED (safety)**") and "**Why**" in md
    assert "— (not recorded)" in _section(md, "Claims along the trajectories") and "</html>" in html


def test_every_markdown_table_row_has_the_columns_of_its_header(res):
    md, _ = _text(res)
    cells = lambda line: len(re.split(r"(?<!\\)\|", line)) - 2
    for table in re.findall(r"(?:^\|.*\n)+", md, re.MULTILINE):
        lines = table.splitlines()
        assert {cells(ln) for ln in lines[2:]} <= {cells(lines[0])}, lines[0]


def test_the_closed_loop_table_has_the_tracking_error_when_the_simulation_recorded_it(res):
    md, _ = _text(res)
    assert "RMS \\|x - x^r\\|" in _section(md, "Closed loop")
    older = {**res, "sim": copy.deepcopy(res["sim"])}
    for c in older["sim"]["controllers"].values():
        c.pop("rms_tracking", None)
    assert "x^r" not in _section(reporting.markdown(older, {}), "Closed loop")


def test_deep_against_shallow_has_its_own_section_with_the_paired_interval(res):
    import numpy as np
    from scipy import stats

    res = {**res, "sim": {k: v for k, v in res["sim"].items() if k != "ablation"}}  # results older than the ablation
    md, _ = _text(res)
    section = _section(md, "Deep against shallow MPC")
    arrays = res["arrays"]

    def rms_tracking(name):
        x, xr = arrays[name]["x"], arrays[name]["x_ref"]
        return np.sqrt(np.mean(np.sum((x[:, : xr.shape[1]] - xr) ** 2, axis=2), axis=1))

    diff = rms_tracking("deep") - rms_tracking("shallow")
    n = diff.size
    half = stats.t.ppf(0.975, n - 1) * diff.std(ddof=1) / np.sqrt(n)
    row = next(ln for ln in section.splitlines() if ln.startswith("| deep - shallow"))
    cells = [c.strip() for c in re.split(r"(?<!\\)\|", row)[1:-1]]
    assert float(cells[1]) == pytest.approx(diff.mean(), rel=1e-3)
    lo, hi = (float(v) for v in cells[2].strip("[]").split(","))
    assert lo == pytest.approx(diff.mean() - half, rel=1e-3) and hi == pytest.approx(diff.mean() + half, rel=1e-3)
    assert "paired by run" in section


# --------------------------------------------------------------------------- the ablation and the training

#: ``simulation.json: ablation`` as ``deepmpc_verify.ablation`` writes it, by hand.
ABLATION = {
    "available": True, "level": 0.95, "runs": 6, "paired": True, "switches": [200, 400], "window": 50,
    "metrics": {"rms_tracking": "per run: RMS over t of |x_t - x^r_t|_2",
                "switch_tracking": "per run: RMS of |x_t - x^r_t|_2 over the 50 steps after each switch"},
    "controllers": {
        "deep": {"rms_tracking": {"mean": 0.0123, "std": 0.002, "ci": [0.0102, 0.0144]},
                 "switch_tracking": {"mean": 0.02, "std": 0.004, "ci": [0.016, 0.024]},
                 "runs_used": 6, "diverged_runs": [], "retraining": True},
        "deep_frozen": {"rms_tracking": {"mean": 0.0131, "std": 0.002, "ci": [0.011, 0.0152]},
                        "switch_tracking": None, "runs_used": 5, "diverged_runs": [3], "retraining": False},
        "shallow": {"rms_tracking": {"mean": 0.0127, "std": 0.002, "ci": None},
                    "switch_tracking": {"mean": 0.021, "std": 0.004, "ci": [0.017, 0.025]},
                    "runs_used": 6, "diverged_runs": [], "retraining": True}},
    "differences": [
        {"a": "deep", "b": "shallow", "metric": "rms_tracking", "mean": -4e-4, "std": 1e-3, "ci": [-1.4e-3, 6e-4],
         "relative": -0.031, "runs_used": 6, "excludes_zero": False,
         "verdict": "deep - shallow: no difference shown (95 % CI [-0.0014, 0.0006] contains 0)"},
        {"a": "deep", "b": "deep_frozen", "metric": "rms_tracking", "mean": -8e-4, "std": 5e-4,
         "ci": [-1.3e-3, -3e-4], "relative": -0.061, "runs_used": 5, "excludes_zero": True,
         "verdict": "deep lower than deep_frozen: -0.0008 (95 % CI [-0.0013, -0.0003])"}],
    "episodes": {"count": 3, "rms_tracking": {"deep": [0.015, 0.011, 0.010], "deep_frozen": [0.015, 0.013],
                                              "shallow": [0.015, 0.012, 0.011]}},
    "table": {"header": ["controller", "RMS |x - x^r|", "95 % CI", "runs"],
              "rows": [["deep MPC", "0.0123", "[0.0102, 0.0144]", "6"],
                       ["deep MPC, frozen features", "0.0131", "[0.011, 0.0152]", "5"],
                       ["shallow MPC", "0.0127", "—", "6"]]},
}


def _with_sim(res: dict, **changes) -> dict:
    sim = copy.deepcopy(res["sim"])
    sim.update(changes)
    return {**res, "sim": sim}


def test_the_ablation_replaces_deep_against_shallow_with_its_table_verdicts_and_episodes(res):
    md, html = _text(_with_sim(res, ablation=copy.deepcopy(ABLATION)))
    assert "## Deep against shallow MPC" not in md
    section = _section(md, "Ablation: does the learned network help?")
    assert "over 6 runs, paired by run" in section and "95 % confidence intervals" in section
    assert "`switch_tracking`: per run: RMS of" in section and "window 50 steps" in section
    assert "Hidden layers retrained: deep, shallow; never retrained: deep_frozen." in section
    assert "| deep MPC, frozen features | 0.0131 | [0.011, 0.0152] | 5 |" in section
    assert "- deep lower than deep_frozen: -0.0008 (95 % CI [-0.0013, -0.0003])" in section
    assert "| controller | episode 1 | episode 2 | episode 3 |" in section
    assert "| deep MPC, frozen features | 0.015 | 0.013 | — |" in section  # a missing episode
    assert "<h2>Ablation: does the learned network help?</h2>" in html


def test_an_ablation_without_its_table_builds_one_and_an_unavailable_one_says_why(res):
    ab = copy.deepcopy(ABLATION)
    del ab["table"], ab["episodes"]
    section = _section(reporting.markdown(_with_sim(res, ablation=ab), {}), "Ablation: does the learned network help?")
    assert "| deep MPC, frozen features | 0.0131 ± 0.002 | [0.0131, 0.0152] |" not in section
    assert "| deep MPC, frozen features | 0.0131 ± 0.002 | [0.011, 0.0152] | — | — | 5 | 3 | no |" in section
    assert "| shallow MPC | 0.0127 ± 0.002 | — | 0.021 ± 0.004 | [0.017, 0.025] | 6 | none | yes |" in section
    assert "episode" not in section
    md = reporting.markdown(_with_sim(res, ablation={"available": False, "reason": "no deep_frozen controller"}), {})
    assert "Not available: no deep_frozen controller." in _section(md, "Ablation: does the learned network help?")
    assert "## Deep against shallow MPC" in md  # what the trajectories still give


def test_simulation_json_with_or_without_an_ablation_passes_the_structure_check(res):
    sim = {k: v for k, v in res["sim"].items() if k != "ablation"}
    assert reporting.structure_problem(sim, reporting.SIM_SPEC) is None
    assert reporting.structure_problem({**sim, "ablation": ABLATION}, reporting.SIM_SPEC) is None
    assert reporting.structure_problem({**sim, "ablation": {"available": False, "reason": "x"}}, reporting.SIM_SPEC) is None
    assert "ablation" in reporting.structure_problem({**sim, "ablation": [1]}, reporting.SIM_SPEC)


def test_the_report_of_the_run_shows_the_training_of_the_hidden_layers(folder, res):
    md, html = _text(res)
    section = _section(md, "Training of the hidden layers")
    assert "**deep MPC**: " in section and "**shallow MPC**: " in section
    assert "| median gap closed |" in section and "| median reachable floor (output layer frozen) |" in section
    assert "the median retraining closes" in section
    assert "<h2>Training of the hidden layers</h2>" in html
    figs = reporting.make_report_figures(res, folder / "figs")
    assert figs["fig_training"].exists()
    # older run.json: no training events; no run.json at all; losses all None
    for run in ({"choices": []}, None):
        assert "Training of the hidden layers" not in reporting.markdown({**res, "run": run}, {})
    blank = copy.deepcopy(res["run"])
    for runs in blank["training_events"].values():
        for events in runs:
            for e in events:
                e.update({k: None for k in e if "loss" in k})
    section = _section(reporting.markdown({**res, "run": blank}, {}), "Training of the hidden layers")
    assert "the gap closed is not known" in section
    assert "fig_training" not in reporting.make_report_figures({**res, "run": blank}, folder / "figs2")
