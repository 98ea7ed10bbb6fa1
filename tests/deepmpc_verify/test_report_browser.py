"""report.html as a person sees it: opened in headless Chromium, for a certified and a not certified design.

The page is loaded with a probe script appended (test-only): once the page
has loaded it records, in the DOM, the text of the first page (the appendix
closed), the banner under the title and its computed colour, then opens every
collapsible section and records every image's natural and drawn size, the
width of every table against the viewport, and every link with whether its
target exists; Chromium's ``--dump-dom`` returns that DOM. Every report is
probed after its folder was **moved** (the links must not point back to where
it was written), and the certified design's folder also holds a
``frontier.json`` and ``frontier.png`` (the frontier's own search and plot,
with a fast stand-in for the proofs at each scale: ``test_frontier.fake_evaluator``).

Screenshots (the first screen and the whole page, appendix closed) are saved
in ``$DEEPMPC_ARTIFACTS`` (default ``test-artifacts/`` at the repository root)
as ``report-browser-test-EXAMPLE*.png``. With ``DEEPMPC_SCREENSHOTS=1`` one
more test certifies every shipped example at its shipped size and saves its
screenshots there as ``report-EXAMPLE*.png`` (slow: minutes; the committed
ones). Without
Chromium the tests are skipped with the reason (``apt install chromium``;
``.ci/run`` installs it when it can).
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from deepmpc_verify.cli import main
from tests.conftest import EXAMPLES

#: The report's own figures are drawn here (the other tests run with DEEPMPC_FIGURES=0: tests/conftest.py).
DRAWS_FIGURES = True

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium on this machine (apt install chromium): "
                                                         "the report is not checked in a browser")

#: The paper's cross-reference labels (``prop:main_tube``, ``lem:stability``, ``e:MPC``, ...): never in the text.
PAPER_LABEL = re.compile(r"\b(?:as|lem|prop|th|thm|e|eq|sec|fig):[A-Za-z_]+")
#: The viewports the layout is measured at (CSS pixels).
WIDTHS = (1280, 800)
#: The first screen's height in the screenshots.
FIRST_SCREEN = 900

PROBE = """
<script>
window.addEventListener('load', () => {
  const h1 = document.querySelector('h1');
  const banner = h1 ? h1.nextElementSibling : null;
  const appendix = document.getElementById('appendix');
  let first = '';
  for (let n = document.body.firstElementChild; n && n !== appendix; n = n.nextElementSibling) {
    if (n.id !== 'probe') first += n.innerText + '\\n';
  }
  const closedHeight = document.documentElement.scrollHeight;
  document.querySelectorAll('details').forEach(d => { d.open = true; });
  const box = e => { const r = e.getBoundingClientRect(); return [r.left, r.right, r.width, r.height]; };
  const out = document.createElement('pre');
  out.id = 'probe';
  out.textContent = JSON.stringify({
    first: first,
    text: document.body.innerText,
    firstChild: document.body.firstElementChild.tagName,
    banner: banner ? {tag: banner.tagName, cls: banner.className, text: banner.innerText,
                      background: getComputedStyle(banner).backgroundColor} : null,
    images: Array.from(document.images).map(i => ({alt: i.alt, complete: i.complete, naturalWidth: i.naturalWidth,
      naturalHeight: i.naturalHeight, box: box(i), inAppendix: !!i.closest('details')})),
    tables: Array.from(document.querySelectorAll('table')).map(t => ({scrollWidth: t.scrollWidth,
      clientWidth: t.clientWidth, box: box(t)})),
    links: Array.from(document.querySelectorAll('a[href]')).map(a => {
      const href = a.getAttribute('href');
      return {href: href, resolved: a.href,
              target: href.startsWith('#') ? !!document.getElementById(decodeURIComponent(href.slice(1))) : null};
    }),
    viewport: window.innerWidth,
    scrollWidth: document.documentElement.scrollWidth,
    closedHeight: closedHeight,
  });
  document.body.appendChild(out);
});
</script>
"""

#: Opened at ``probed.html#ledger-...``: is the target found, and was its collapsed section opened by the browser?
FOLLOW = """
<script>
window.addEventListener('load', () => setTimeout(() => {
  const el = document.getElementById(decodeURIComponent(location.hash.slice(1)));
  const d = el ? el.closest('details') : null;
  const out = document.createElement('pre');
  out.id = 'probe';
  out.textContent = JSON.stringify({found: !!el, open: d ? d.open : null,
                                    top: el ? el.getBoundingClientRect().top : null, height: window.innerHeight});
  document.body.appendChild(out);
}, 300));
</script>
"""

CASES = {"certified": ("wing-rock-direct", "**CERTIFIED (safety)**", "CERTIFIED (safety)", "rgb(26, 127, 55)"),
         "not_certified": ("wing-rock", "**NOT CERTIFIED (safety)**", "NOT CERTIFIED (safety)", "rgb(207, 34, 46)")}


def _artefacts() -> Path:
    path = Path(os.environ.get("DEEPMPC_ARTIFACTS", ROOT / "test-artifacts"))
    path.mkdir(parents=True, exist_ok=True)
    return path


def _chromium(args: list[str], profile: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={profile}", *args],
        capture_output=True, text=True, timeout=120, check=False)


def probe(report: Path, script: str, profile: Path, width: int = 1280, fragment: str = "") -> dict:
    """Open a copy of ``report`` with ``script`` appended, in its own folder, and return what the script recorded."""
    page = report.with_name(f"probed-{width}.html")
    page.write_text(report.read_text().replace("</body>", script + "</body>"))
    dom = _chromium([f"--window-size={width},{FIRST_SCREEN}", "--virtual-time-budget=10000", "--dump-dom",
                     page.as_uri() + fragment], profile)
    page.unlink()
    assert dom.returncode == 0, dom.stderr
    found = re.search(r"<pre id=\"probe\">(.*?)</pre>", dom.stdout, re.DOTALL)
    assert found, "the probe did not run: the page did not finish loading"
    return json.loads(html.unescape(found.group(1)))


def screenshots(report: Path, name: str, profile: Path, height: int | None = None) -> list[Path]:
    """``report-NAME-first-screen.png`` (1280 x 900) and ``report-NAME.png`` (the whole page, appendix closed) in
    the artefacts folder, reduced to a palette of 256 colours (text and figures stay legible, the files small)."""
    from PIL import Image

    if height is None:
        height = probe(report, PROBE, profile)["closedHeight"]
    shots = []
    for path, size in ((_artefacts() / f"report-{name}-first-screen.png", (1280, FIRST_SCREEN)),
                       (_artefacts() / f"report-{name}.png", (1280, min(int(height) + 20, 16000)))):
        raw = profile.with_name(f"{profile.name}-{path.name}")
        taken = _chromium([f"--window-size={size[0]},{size[1]}", "--hide-scrollbars", f"--screenshot={raw}",
                           report.as_uri()], profile)
        assert taken.returncode == 0, taken.stderr
        img = Image.open(raw).convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE)
        part = path.with_name(f".{path.name}.{os.getpid()}.part")
        img.save(part, format="PNG", optimize=True)
        os.replace(part, path)  # whole, even with another test process saving the same screenshot
        shots.append(path)
    return shots


def _certify(tmp: Path, example: str, steps: int | None = 150, runs: str = "2") -> tuple[Path, Path]:
    cfg = yaml.safe_load((EXAMPLES / f"{example}.yaml").read_text())
    if steps is not None:
        cfg["simulation"]["steps"] = steps
    path = tmp / f"{example}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp / "out"
    args = ["certify", str(path), "--out", str(out), "--workers", "1" if runs == "2" else "2", "--quiet"]
    main(args + (["--runs", runs] if runs else []))
    return path, out


def _fast_frontier(config: Path, out: Path, monkeypatch) -> None:
    """frontier.json and frontier.png of ``config`` by the frontier's own search, plot and writer, with a fast
    stand-in for the proof at each scale; then the report redrawn with them."""
    import deepmpc_verify.frontier as fr
    from tests.deepmpc_verify.test_frontier import fake_evaluator

    monkeypatch.setattr(fr, "evaluate_scale", fake_evaluator)
    assert main(["frontier", str(config), "--out", str(out), "--quiet"]) == 0
    assert main(["report", str(out)]) == 0


@pytest.fixture(scope="module", params=sorted(CASES))
def rendered(request, tmp_path_factory):
    """``(case, moved report folder, old folder, probes per width, screenshots)`` of one shipped example."""
    example = CASES[request.param][0]
    tmp = tmp_path_factory.mktemp(request.param)
    config, out = _certify(tmp, example)
    if request.param == "certified":
        with pytest.MonkeyPatch.context() as mp:
            _fast_frontier(config, out, mp)
    moved = tmp / "sent" / "elsewhere"
    moved.parent.mkdir()
    shutil.move(out, moved)
    probes = {w: probe(moved / "report.html", PROBE, tmp / f"profile-{w}", w) for w in WIDTHS}
    # Named apart from the shipped examples' screenshots (committed, of full runs): this run is a short one.
    shots = screenshots(moved / "report.html", f"browser-test-{example}", tmp / "profile-shot", probes[1280]["closedHeight"])
    return request.param, moved, out, probes, shots


def test_the_banner_comes_first_after_the_title_and_is_coloured_by_the_verdict(rendered):
    case, folder, _, probes, _ = rendered
    _, md_headline, text_headline, colour = CASES[case]
    p = probes[1280]
    assert p["firstChild"] == "H1" and p["banner"]["tag"] == "DIV" and "banner" in p["banner"]["cls"].split()
    assert p["banner"]["background"] == colour, p["banner"]
    assert p["banner"]["text"].startswith(text_headline)
    assert ("exit 0" if case == "certified" else "exit 1") in p["banner"]["text"]
    lines = [ln.strip() for ln in p["first"].splitlines() if ln.strip()]
    assert lines[1].startswith(text_headline), lines[:3]
    md = (folder / "report.md").read_text()
    assert md.splitlines()[2].startswith(md_headline)


def test_the_first_page_is_short_and_says_each_verdict_once(rendered):
    _, _, _, probes, _ = rendered
    first = probes[1280]["first"]
    assert len(first.split()) <= 1500, len(first.split())
    assert first.count("Verdicts") == 1 and "Appendix" not in first


def test_every_figure_is_a_non_empty_image_drawn_whole(rendered):
    case, folder, _, probes, _ = rendered
    for width, p in probes.items():
        images = p["images"]
        assert len(images) >= 4, images
        for im in images:
            assert im["complete"] and im["naturalWidth"] > 100 and im["naturalHeight"] > 100, im
            left, right, w, h = im["box"]
            # Drawn whole: inside the viewport, never cropped or stretched, and not shrunk past legibility.
            assert left >= 0 and right <= p["viewport"] + 0.5, (width, im["alt"], im["box"])
            assert w / h == pytest.approx(im["naturalWidth"] / im["naturalHeight"], rel=0.02), (width, im)
            assert w >= 0.5 * min(im["naturalWidth"], p["viewport"]), (width, im)
    figures = sorted(p.name for p in folder.glob("fig_*.png")) + (["frontier.png"] if (folder / "frontier.png").exists() else [])
    assert len(figures) == len(probes[1280]["images"])


def test_no_table_or_figure_runs_past_the_viewport(rendered):
    _, _, _, probes, _ = rendered
    for width, p in probes.items():
        assert p["scrollWidth"] <= p["viewport"], (width, p["scrollWidth"])
        for t in p["tables"]:
            assert t["scrollWidth"] <= t["clientWidth"] + 1 and t["box"][1] <= p["viewport"] + 0.5, (width, t)


def test_the_frontier_figure_is_on_the_first_page_when_the_folder_has_a_frontier(rendered):
    case, folder, _, probes, _ = rendered
    frontier = [im for im in probes[1280]["images"] if im["alt"].startswith("Frontier")]
    if case == "certified":
        assert (folder / "frontier.json").exists() and (folder / "frontier.png").exists()
        assert len(frontier) == 1 and not frontier[0]["inAppendix"]
        assert "Frontier (frontier.json" in probes[1280]["first"]
    else:
        assert not (folder / "frontier.json").exists() and frontier == []


def test_the_ledger_links_resolve_after_the_folder_is_moved(rendered, tmp_path):
    _, folder, old, probes, _ = rendered
    report = (folder / "report.html").read_text()
    assert str(old) not in report and "file:" not in report and not old.exists()
    links = probes[1280]["links"]
    ledger = [ln for ln in links if ln["href"].startswith("#ledger-")]
    assert len(ledger) >= 10, links
    for ln in links:
        # Inside the page only: a relative path would also break when report.html is sent alone.
        assert ln["href"].startswith("#") and ln["target"], ln
        assert ln["resolved"].startswith((folder / "probed-1280.html").as_uri()), ln
    # Followed: the browser opens the collapsed ledger section and shows the entry.
    followed = probe(folder / "report.html", FOLLOW, tmp_path / "profile-follow", fragment=ledger[0]["href"])
    assert followed["found"] and followed["open"] is True and -1 <= followed["top"] < followed["height"], followed


def test_no_paper_label_appears_in_the_text(rendered):
    _, folder, _, probes, _ = rendered
    for where, text in (("report.html (rendered)", probes[1280]["text"]), ("report.md", (folder / "report.md").read_text())):
        leaked = sorted(set(PAPER_LABEL.findall(text)))
        assert not leaked, f"{where}: paper labels {leaked}"


def test_the_screenshots_are_rendered_pages(rendered):
    from PIL import Image

    _, _, _, probes, shots = rendered
    first, whole = (Image.open(p) for p in shots)
    assert first.size == (1280, FIRST_SCREEN) and whole.size[0] == 1280 and whole.size[1] > FIRST_SCREEN
    for img in (first, whole):
        px = np.asarray(img.convert("L"), float)
        assert px.std() > 10  # text and figures, not a blank page
    assert all(p.stat().st_size < 2_500_000 for p in shots)


@pytest.mark.skipif(not os.environ.get("DEEPMPC_SCREENSHOTS"), reason="DEEPMPC_SCREENSHOTS=1 saves the screenshots "
                                                                      "of every shipped example (minutes)")
@pytest.mark.parametrize("example", sorted(p.stem for p in EXAMPLES.glob("*.yaml")))
def test_screenshots_of_every_shipped_example(example, tmp_path):
    """Each shipped example certified at its shipped size (its runs, its steps), its report's screenshots saved."""
    _, out = _certify(tmp_path, example, steps=None, runs="")
    first, whole = screenshots(out / "report.html", example, tmp_path / "profile")
    assert first.exists() and whole.exists()
