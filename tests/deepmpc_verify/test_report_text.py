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

#: The report's own figures are drawn here (the other tests run with DEEPMPC_FIGURES=0: tests/conftest.py).
DRAWS_FIGURES = True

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


# --------------------------------------------------------------------------- 1. the first page


def _above(md: str) -> str:
    """report.md above its appendix."""
    assert "\n# Appendix\n" in md
    return md.split("\n# Appendix\n", 1)[0]


def test_the_banner_comes_first_then_the_guarantee_why_not_and_the_knobs(res):
    md, html = _text(res)
    lines = md.splitlines()
    assert lines[2] == "**NOT CERTIFIED (safety)**: not met: tightening; proposition1 or direct_invariance; transient (exit 1)."
    # In HTML the banner is the first element after the title, coloured by its class (red: a refuted item).
    body = html.split("<body>", 1)[1]
    assert re.match(r"\s*<h1>.*?</h1>\s*<div class='banner banner-refuted' role='status'><b>NOT CERTIFIED", body)
    assert ".banner-refuted{background:#cf222e}" in html
    assert lines[4] == f"**Guarantee**: {res['cert']['guarantee']['text']}"
    above = _above(md)
    why = above.split("**Why not**:\n\n", 1)[1].split("\n\n", 1)[0].splitlines()
    cond = res["cert"]["conditions"]
    p1 = cond["proposition1"]
    assert (f"- Proposition 1: w'_max = delta_g u^a_max + w_max must be below c1 c / (c2 c3): "
            f"{p1['sound']['lhs'] / p1['sound']['rhs']:.3g}x too large on the sound side, "
            f"{p1['empirical']['lhs'] / p1['empirical']['rhs']:.3g}x too large on the empirical side") in why
    margin = cond["tightening"]["margin"]
    assert (f"- the tube (tightening): Z (and K Z) must fit in X (and U'); it needs {1 - margin:.3g}x its room "
            "(sound side: the proven sets)") in why
    # The transient's reason is the guarantee's: said once, there.
    assert above.count(cond["transient"]["reason"]) == 1
    knobs = above.split("**What would raise it**", 1)[1].split("\n\n", 2)
    assert "the knobs whose direction is certain; `deepmpc-verify frontier CONFIG` measures" in knobs[0]
    items = knobs[1].splitlines()
    assert any(i.startswith("- Proposition 1: a smaller uncertainty h (it lowers w'_max and cannot raise c3)")
               for i in items), items
    for route in ("the tube (tightening)", "the direct route"):
        assert any(i.startswith(f"- {route}: a smaller uncertainty h or adaptive.W_bar") for i in items), items
    assert not any("horizon" in i and "longer" in i for i in items)  # no direction that is not certain
    assert "Certificate for controller: **deep**" in md and "Controller certified" not in md


def test_the_banner_is_green_when_met_amber_when_only_inconclusive_blocks_it_red_otherwise(res):
    from deepmpc_verify.requirements import evaluate

    cert = copy.deepcopy(res["cert"])
    assert reporting.banner_state(cert) == "refuted"
    for name in ("tightening", "proposition1", "direct_invariance"):
        cert["conditions"][name]["verdict"] = "inconclusive"
    cert["require"] = evaluate(cert, "safety")
    assert reporting.banner_state(cert) == "inconclusive"
    assert "Only inconclusive verdicts block it" in reporting._headline(cert)
    cert["conditions"]["proposition1"]["verdict"] = "refuted"  # the other alternative of "proposition1 or direct" is open
    cert["require"] = evaluate(cert, "safety")
    assert reporting.banner_state(cert) == "inconclusive"
    cert["conditions"]["direct_invariance"]["verdict"] = "refuted"
    cert["require"] = evaluate(cert, "safety")
    assert reporting.banner_state(cert) == "refuted"
    assert reporting.banner_state({**cert, "require": {**cert["require"], "unmet": ["no defect: ua_bound"]}}) == "refuted"
    assert reporting.banner_state({**cert, "require": None}) == "not-judged"
    for state, colour in reporting.BANNER_COLORS.items():
        assert f".banner-{state}{{background:{colour}}}" in reporting.CSS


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
    assert "**Why not**" not in md and "**What would raise it**" not in md
    assert "<div class='banner banner-certified' role='status'><b>CERTIFIED (safety)</b>" in html


#: A verdict said beside a condition's name ("tightening: refuted", "proposition1 (refuted)", "x: **certified**").
_SAID = r"\b{name}\b(?::\s*|\s*\()(?:\*\*)?(?:certified|refuted|inconclusive)\b"


def test_each_verdict_is_stated_once_above_the_appendix_in_the_verdicts_table(res):
    md, _ = _text(res)
    above = _above(md)
    table = _section(md, "Verdicts")
    rows = [ln for ln in table.splitlines() if ln.startswith("| ") and not ln.startswith("| condition |")]
    names = list(res["cert"]["conditions"])
    for name in names:
        assert sum(r.startswith((f"| {name}: ", f"| {name} |")) for r in rows) == 1, name
    # Outside the table: no condition named with its verdict, and no verdict word but the certificate's own sentence
    # of guarantee and the key under the table that defines the words.
    rest = "\n".join(ln for ln in above.splitlines() if not ln.startswith("| ") and not ln.startswith("**Guarantee**")
                     and not ln.startswith("**sound**"))
    for name in names:
        assert not re.search(_SAID.format(name=name), rest), name
    assert not re.findall(r"\b(?:refuted|inconclusive)\b", rest)
    assert "rms reduction" not in above and "deep vs tube" not in above
    # The old summary lists are gone.
    assert "**Proven**" not in md and "**Not proven**" not in md and "What is proven and what is only observed" not in md


def test_the_paper_report_is_at_most_about_1500_words_above_the_appendix(res):
    md, html = _text(res)
    words = len(_above(md).split())
    outside = re.sub(r"<details.*?</details>", " ", html.split("<body>", 1)[1], flags=re.DOTALL)
    outside = html_text(outside.split("<h1 class='appendix'", 1)[0])
    assert words <= 1500, words
    assert len(outside.split()) <= 1500
    assert len(md.split()) > 3 * words  # the detail is still there, in the appendix


def html_text(fragment: str) -> str:
    import html as _html

    return _html.unescape(re.sub(r"<[^>]+>", " ", fragment))


def test_the_appendix_is_collapsible_in_html_and_headed_in_markdown(res):
    md, html = _text(res)
    after = md.split("\n# Appendix\n", 1)[1]
    for title in ("Required for exit 0", "Constants", "Sets", "Claims along the trajectories", reporting.STAT_TITLE,
                  "Observed against certified", "Closed loop", reporting.ABLATION_TITLE, reporting.TRAINING_TITLE,
                  reporting.LEGEND_TITLE, "Choices made where the paper is silent", reporting.LEDGER_TITLE):
        assert f"\n## {title}\n" in f"\n{after}", title
        assert f"<summary><h2>{reporting._h(title)}</h2></summary>" in html, title
    tail = html.split("<h1 class='appendix' id='appendix'>Appendix</h1>", 1)[1].split("</body>", 1)[0]
    outside = re.sub(r"<details.*?</details>", "", tail, flags=re.DOTALL)
    assert outside.strip() == ""  # every block of the appendix is in a collapsible section


def test_every_number_on_the_first_page_says_its_side(res):
    md, _ = _text(res)
    table = _section(md, "Verdicts")
    header = table.split("\n| ", 2)[1]
    assert "sound side (proven constants)" in header and "empirical side (witnessed constants)" in header
    assert "margin" not in header  # the sides, not a margin of unnamed side
    assert "**certified** when the sound side holds, **refuted** when even the empirical side fails" in table
    p1 = res["cert"]["conditions"]["proposition1"]
    row = _row(md, "proposition1")
    fmt = reporting._fmt
    assert row[3] == f"{fmt(p1['sound']['lhs'])} < {fmt(p1['sound']['rhs'])}: fails"
    assert row[4] == f"{fmt(p1['empirical']['lhs'])} < {fmt(p1['empirical']['rhs'])}: fails"
    comparison = _above(md).split("**Does the network help?**", 1)[1]
    assert "(empirical, mean over 2 runs)" in comparison.split("\n| ", 2)[1]
    assert "**Only observed** (empirical:" in _above(md)


def _frontier(cert: dict, sha: str | None = None) -> dict:
    entry = {"largest_certified": 0.4728, "bracket": [0.4728, 0.4752], "verdict_at_1": "refuted",
             "margin_at_1": -3.05, "status": "bracketed", "non_monotone": []}
    knobs = {"constraints.u_max": {"change": "u_max x 1.1", "direct_invariance": {"ratio": 1.089},
                                   "proposition1": {"ratio": 0.9469}},
             "adaptive.W_bar": {"change": "W_bar x 0.9", "direct_invariance": {"ratio": 1.065},
                                "proposition1": {"ratio": 1.051}},
             "mpc.R": {"change": "R x 0.5", "direct_invariance": {"ratio": 1.2}, "proposition1": {"ratio": 0.8505}},
             "mpc.horizon": {"change": "N + 25 % (rounded)", "direct_invariance": {"ratio": 1.0},
                             "proposition1": {"ratio": 0.7047}}}
    return {"schema": "deepmpc-verify/frontier/v1", "config_sha256": sha or cert["config_sha256"],
            "headline": "this design is certified up to 47.2 % of its disturbance by the direct route",
            "scale": {"meaning": "s multiplies the whole uncertainty",
                      "conditions": {"direct_invariance": entry,
                                     "proposition1": {**entry, "largest_certified": 0.008996,
                                                      "bracket": [0.008996, 0.009018]}}},
            "evaluations": [{"scale": s, "conditions": {"direct_invariance": {"verdict": v, "margin": m},
                                                        "proposition1": {"verdict": "refuted", "margin": -m}}}
                            for s, v, m in ((0.25, "certified", 0.5), (0.4728, "certified", 0.01), (1.0, "refuted", -3.05))],
            "sensitivity": {"rel_tol": 0.05, "knobs": knobs,
                            "most_sensitive": {"direct_invariance": {"knob": "mpc.R", "change": "R x 0.5", "ratio": 1.2},
                                               "proposition1": {"knob": "mpc.horizon", "change": "N + 25 % (rounded)",
                                                                "ratio": 0.7047}}}}


def test_a_frontier_json_gives_only_the_knobs_that_raise_each_frontier_and_its_figure(folder, res, tmp_path):
    from deepmpc_verify.frontier import plot_frontier

    d = tmp_path / "res"
    shutil.copytree(folder, d)
    data = _frontier(res["cert"])
    (d / "frontier.json").write_text(json.dumps(data))
    # Without frontier.png the report draws the figure from frontier.json.
    loaded = reporting.load_results(d)
    figs = reporting.make_report_figures(loaded, tmp_path / "figs")
    assert figs["fig_frontier"].exists()
    md, html = reporting.markdown(loaded, figs), reporting.html_report(loaded, figs)
    above = _above(md)
    knobs = above.split("**What would raise it**", 1)[1].split("\n\n", 2)
    assert "frontier.json" in knobs[0] and "each factor within about 5 %" in knobs[0]
    items = knobs[1].splitlines()
    direct = next(i for i in items if i.startswith("- the direct route"))
    assert direct == ("- the direct route: certified up to 47.2 % of this disturbance; mpc.R × 0.5 raises it ×1.2, "
                      "constraints.u_max × 1.1 raises it ×1.089, adaptive.W_bar × 0.9 raises it ×1.065")
    prop = next(i for i in items if i.startswith("- Proposition 1"))
    assert prop == "- Proposition 1: certified up to 0.899 % of this disturbance; adaptive.W_bar × 0.9 raises it ×1.051"
    assert "mpc.horizon" not in above and "×0.7047" not in above  # a knob that lowers a frontier is not advice
    assert "![Frontier: the margin of each condition against the disturbance scale s](fig_frontier.png)" in above
    first_page = html.split("<h2>Verdicts</h2>", 1)[0]
    assert "alt='Frontier: the margin" in first_page and "data:image/png;base64," in first_page
    section = _section(md, reporting.FRONTIER_TITLE)
    assert "| direct_invariance | 0.4728 | [0.4728, 0.4752] | refuted | -3.05 | bracketed |" in section
    assert "| mpc.horizon | N + 25 % (rounded) | 1 | 0.7047 |" in section  # every knob in the appendix
    # With frontier.png (as deepmpc-verify frontier writes it): that image, embedded as read.
    png = plot_frontier(data, d / "frontier.png").read_bytes()
    loaded = reporting.load_results(d)
    assert loaded["frontier_png"] == png
    md, html = reporting.markdown(loaded, {}), reporting.html_report(loaded, {})
    assert "![Frontier: the margin of each condition against the disturbance scale s](frontier.png)" in md
    import base64

    assert base64.b64encode(png).decode() in html.split("<h2>Verdicts</h2>", 1)[0]
    # Of another config: said, and neither its numbers nor its figure used.
    (d / "frontier.json").write_text(json.dumps(_frontier(res["cert"], sha="0" * 64)))
    md, _ = _text(reporting.load_results(d))
    assert "47.2 %" not in _above(md) and "of another config" in _above(md) and "frontier.png)" not in _above(md)
    # Damaged: a ConfigError naming the file, as for every file the report reads; a FIFO is refused without waiting.
    import os

    (d / "frontier.png").unlink()
    os.mkfifo(d / "frontier.png")
    with pytest.raises(ConfigError, match="frontier.png: not a file"):
        reporting.load_results(d)
    (d / "frontier.png").unlink()
    (d / "frontier.png").write_bytes(b"not a png")
    (d / "frontier.json").write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="frontier.png: not a PNG image"):
        reporting.load_results(d)
    (d / "frontier.json").write_text(json.dumps({"scale": {"conditions": {"x": {"largest_certified": "big"}}}}))
    with pytest.raises(ConfigError, match="frontier.json"):
        reporting.load_results(d)


def test_a_certified_design_with_a_frontier_says_how_far_from_the_edge(res, folder, tmp_path):
    d = tmp_path / "res"
    shutil.copytree(folder, d)
    (d / "frontier.json").write_text(json.dumps(_frontier(res["cert"])))
    loaded = reporting.load_results(d)
    cert = copy.deepcopy(loaded["cert"])
    cert["require"] = {**cert["require"], "spec": "assumption1", "conditions": ["assumption1"]}
    from deepmpc_verify.requirements import evaluate

    cert["require"] = evaluate(cert, "assumption1")
    md = reporting.markdown({**loaded, "cert": cert}, {})
    assert md.splitlines()[2].startswith("**CERTIFIED (assumption1)**")
    assert ("**Frontier** (frontier.json; s = 1 is this design's disturbance): certified up to 47.2 % of this "
            "disturbance by the direct route, up to 0.899 % by Proposition 1.") in md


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


def test_a_long_statement_is_shortened_in_the_table_and_whole_in_the_appendix(res):
    md, _ = _text(res)
    full = res["cert"]["conditions"]["direct_invariance"]["condition"]
    assert len(full) > reporting.STATEMENT_CHARS
    assert full not in _above(md) and "(in full in the appendix)" in _row(md, "direct_invariance")[2]
    assert f"| direct_invariance | {full.replace('|', chr(92) + '|')} |" in _section(md, reporting.CONDITIONS_TITLE)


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
    key = _section(md, "Verdicts")  # the terms of the verdicts table, under it
    for term in ("sound", "empirical", "certified", "inconclusive", "refuted"):
        assert f"**{term}**" in key, term
    for term in ("gap", "margin", "—", "defect", "tolerance", "claim", "statistical bound"):
        assert f"**{term}**" in legend, term
    assert md.index("## Verdicts") < md.index("\n# Appendix") < md.index(reporting.LEGEND_TITLE)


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
    assert md.splitlines()[2].startswith("**NOT CERTIFIED (safety)**") and "**Why not**" in md
    assert "— (not recorded)" in _section(md, "Claims along the trajectories") and "</html>" in html


def test_every_markdown_table_row_has_the_columns_of_its_header(res):
    md, _ = _text(res)
    cells = lambda line: len(re.split(r"(?<!\\)\|", line)) - 2
    for table in re.findall(r"(?:^\|.*\n)+", md, re.MULTILINE):
        lines = table.splitlines()
        assert {cells(ln) for ln in lines[2:]} <= {cells(lines[0])}, lines[0]


def test_the_closed_loop_table_gives_the_tracking_error_only_when_the_first_page_does_not(res):
    md, _ = _text(res)
    assert "**Does the network help?**" in _above(md)
    loop = _section(md, "Closed loop")
    assert "RMS \\|x - x^r\\|" not in loop and "compared on the first page" in loop
    assert "RMS \\|x\\| (empirical)" in loop and "Every number here is empirical" in loop
    # The comparison of RMS |x| against tube MPC, mostly the governor's transient: here, said as such.
    for key, v in res["sim"]["comparison"].items():
        a, b = key.removesuffix("_rms_reduction").split("_vs_")
        assert f"{a.replace('_', ' ')} against {b} {100 * v:.1f} % lower" in loop
    # No comparison on the first page (no ablation, no reference saved): the tracking error stays in the table.
    older = {**res, "sim": {k: v for k, v in res["sim"].items() if k != "ablation"},
             "arrays": {n: {k: v for k, v in a.items() if k != "x_ref"} for n, a in res["arrays"].items()}}
    md = reporting.markdown(older, {})
    assert "**Does the network help?**" not in md and "RMS \\|x - x^r\\| (empirical)" in _section(md, "Closed loop")
    older["sim"] = copy.deepcopy(older["sim"])
    for c in older["sim"]["controllers"].values():
        c.pop("rms_tracking", None)
    assert "x^r" not in _section(reporting.markdown(older, {}), "Closed loop").split("(x^r starts", 1)[1][20:]


def test_results_older_than_the_ablation_get_the_comparison_from_the_trajectories(res):
    import numpy as np
    from scipy import stats

    res = {**res, "sim": {k: v for k, v in res["sim"].items() if k != "ablation"}}  # results older than the ablation
    md, _ = _text(res)
    comparison = _above(md).split("**Does the network help?**", 1)[1].split("\n## ", 1)[0]
    arrays = res["arrays"]

    def rms_tracking(name):
        x, xr = arrays[name]["x"], arrays[name]["x_ref"]
        return np.sqrt(np.mean(np.sum((x[:, : xr.shape[1]] - xr) ** 2, axis=2), axis=1))

    diff = rms_tracking("deep") - rms_tracking("shallow")
    n = diff.size
    half = stats.t.ppf(0.975, n - 1) * diff.std(ddof=1) / np.sqrt(n)
    row = next(ln for ln in comparison.splitlines() if ln.startswith("| deep MPC − shallow MPC |"))
    cells = [c.strip() for c in re.split(r"(?<!\\)\|", row)[1:-1]]
    assert float(cells[1]) == pytest.approx(diff.mean(), rel=1e-3)
    lo, hi = (float(v) for v in cells[2].strip("[]").split(","))
    assert lo == pytest.approx(diff.mean() - half, rel=1e-3) and hi == pytest.approx(diff.mean() + half, rel=1e-3)
    assert cells[3] == f"{100 * diff.mean() / rms_tracking('shallow').mean():+.1f} %"
    deep = next(ln for ln in comparison.splitlines() if ln.startswith("| deep MPC |"))
    assert float(re.split(r"(?<!\\)\|", deep)[2]) == pytest.approx(rms_tracking("deep").mean(), rel=1e-3)
    assert "paired difference (run by run)" in comparison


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


def test_the_ablation_gives_the_first_page_its_comparison_and_the_appendix_the_rest(res):
    md, html = _text(_with_sim(res, ablation=copy.deepcopy(ABLATION)))
    first = _above(md).split("**Does the network help?**", 1)[1].split("\n## ", 1)[0]
    for row in ("| shallow MPC | 0.0127 | — |  |", "| deep MPC, frozen features | 0.0131 | [0.011, 0.0152] |  |",
                "| deep MPC | 0.0123 | [0.0102, 0.0144] |  |",
                "| deep MPC − shallow MPC | -4.000e-04 | [-0.0014, 6.000e-04] | -3.1 % |",
                "| deep MPC − deep MPC, frozen features | -8.000e-04 | [-0.0013, -3.000e-04] | -6.1 % |"):
        assert row in first, row
    assert first.index("| shallow MPC |") < first.index("| deep MPC |")  # the baselines first
    assert ("Deep MPC tracks the reference better than deep MPC with frozen features (each paired 95 % CI excludes "
            "0); no difference from shallow MPC is shown (the 95 % CI contains 0).") in first
    assert "deep lower than deep_frozen" not in md  # no bullets repeating the table
    section = _section(md, "Ablation: does the learned network help?")
    assert "over 6 runs, paired by run" in section and "95 % confidence intervals" in section
    assert "`switch_tracking`: per run: RMS of" in section and "window 50 steps" in section
    assert "Hidden layers retrained: deep, shallow; never retrained: deep_frozen." in section
    assert "| shallow MPC | 0.021 | [0.017, 0.025] |  |" in section  # after the switches
    assert "| deep MPC, frozen features | 5 | 3 | no |" in section  # runs used, diverged, retrained
    assert "0.0131" not in section  # the first page has it
    assert "| controller | episode 1 (empirical) | episode 2 (empirical) | episode 3 (empirical) |" in section
    assert "| deep MPC, frozen features | 0.015 | 0.013 | — |" in section  # a missing episode
    assert "<summary><h2>Ablation: does the learned network help?</h2></summary>" in html


def test_an_unavailable_ablation_says_why_and_gives_no_comparison(res):
    md = reporting.markdown(_with_sim(res, ablation={"available": False, "reason": "no deep_frozen controller"}), {})
    assert "Not available: no deep_frozen controller." in _section(md, "Ablation: does the learned network help?")
    assert "**Does the network help?**" not in md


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
    assert "<summary><h2>Training of the hidden layers</h2></summary>" in html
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


# --------------------------------------------------------------------------- links, words, choices


def test_every_link_is_inside_the_page_and_every_constant_links_to_its_ledger_entry(res):
    md, html = _text(res)
    hrefs = re.findall(r"href=\"([^\"]*)\"", html) + re.findall(r"href='([^']*)'", html)
    ids = set(re.findall(r"id=[\"']([^\"']+)[\"']", html))
    assert hrefs and all(h.startswith("#") and h[1:] in ids for h in hrefs), [h for h in hrefs if h[1:] not in ids]
    assert "file:" not in html and "file:" not in md
    md_links = re.findall(r"\]\(([^)]+)\)", md)
    md_ids = set(re.findall(r'<a id="([^"]+)"></a>', md))
    for link in md_links:
        assert link.startswith("#") and link[1:] in md_ids or not link.startswith(("/", "file:", "#")), link
    table = _section(md, "Constants")
    for name in res["cert"]["constants"]:
        row = next(ln for ln in table.splitlines() if ln.startswith(f"| {name} |"))
        link = reporting.ledger_link(name)
        assert link and f"[ledger]({link})" in row, name
    ledger = _section(md, reporting.LEDGER_TITLE)
    for name in res["cert"]["constants"]:
        assert f'<a id="ledger-{reporting.ledger_anchor(name)}"></a>' in ledger, name


def test_a_report_without_the_ledger_installed_has_no_dangling_link(res, monkeypatch, tmp_path):
    monkeypatch.setattr(reporting, "LEDGER", tmp_path / "missing.md")
    md, html = _text(res)
    assert "[ledger](" not in md and "href=" not in html and reporting.LEDGER_TITLE not in md


#: Words of the tool's own process, not the user's: never in a report.
PROCESS_WORDS = re.compile(r"\b(?:the target|the issue|an issue|our |we |ticket|TODO)\b", re.IGNORECASE)


def test_the_report_speaks_the_users_language(res):
    from deepmpc_verify.figures import training_summary

    md, _ = _text(res)
    # The training section's reading is figures.py's sentence (its owner's words): left out of this check.
    for c in training_summary(res["run"]["training_events"])["controllers"].values():
        md = md.replace(c.get("reading") or "\0", "")
    assert not PROCESS_WORDS.findall(md), PROCESS_WORDS.findall(md)


def test_choices_say_each_fact_once(res):
    md, _ = _text(res)
    lines = [ln[2:] for ln in _section(md, "Choices made where the paper is silent").splitlines() if ln.startswith("- ")]
    assert sum("P_DARE" in ln for ln in lines) == 1  # the run's choice and the certificate's note said once
    fits = [ln for ln in lines if "the tube does not fit" in ln]
    assert len(fits) == 1 and fits[0].startswith("deep, deep_frozen, shallow: "), fits
    assert len(lines) == len(set(lines))
    assert reporting._restates("terminal ingredients: dare with Q_f = (1 + 1e-6) P_DARE so that the decrease holds "
                               "strictly", "terminal cost Q_f = (1 + 1e-6) P_DARE, so that the decrease of "
                               "Assumption 1 holds strictly")
    assert not reporting._restates("MPC horizon N = 20; governor horizon N_g = 80", "run length 400 steps, 20 Monte "
                                   "Carlo runs (unless --runs), seed 0")
