"""report.html as a person sees it: opened in headless Chromium, for a certified and a not certified design.

The page is loaded with a probe script appended (test-only): once the page
has loaded it records, in the DOM, the rendered text and every image's
natural size, and Chromium's ``--dump-dom`` returns that DOM. A screenshot
of each report is saved as a test artefact in ``$DEEPMPC_ARTIFACTS`` (default
``test-artifacts/`` at the repository root). Without Chromium the tests are
skipped with the reason (``apt install chromium``; ``.ci/run`` installs it
when it can).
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

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium on this machine (apt install chromium): "
                                                         "the report is not checked in a browser")

#: The paper's cross-reference labels (``prop:main_tube``, ``lem:stability``, ``e:MPC``, ...): never in the text.
PAPER_LABEL = re.compile(r"\b(?:as|lem|prop|th|thm|e|eq|sec|fig):[A-Za-z_]+")

PROBE = """
<script>
window.addEventListener('load', () => {
  const images = Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth, i.naturalHeight]);
  const out = document.createElement('pre');
  out.id = 'probe';
  out.textContent = JSON.stringify({text: document.body.innerText, images: images});
  document.body.appendChild(out);
});
</script>
"""

CASES = {"certified": ("wing-rock-direct", "**CERTIFIED (safety)**", "CERTIFIED (safety)"),
         "not_certified": ("wing-rock", "**NOT CERTIFIED (safety)**", "NOT CERTIFIED (safety)")}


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


@pytest.fixture(scope="module", params=sorted(CASES))
def rendered(request, tmp_path_factory):
    """``(case, report folder, probe result, screenshot path)`` of one shipped example."""
    example, _, _ = CASES[request.param]
    tmp = tmp_path_factory.mktemp(request.param)
    cfg = yaml.safe_load((EXAMPLES / f"{example}.yaml").read_text())
    cfg["simulation"]["steps"] = 150
    path = tmp / f"{example}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp / "out"
    main(["certify", str(path), "--out", str(out), "--runs", "2", "--workers", "1", "--quiet"])
    page = tmp / "probed.html"
    page.write_text((out / "report.html").read_text().replace("</body>", PROBE + "</body>"))
    dom = _chromium(["--virtual-time-budget=10000", "--dump-dom", page.as_uri()], tmp / "profile-dom")
    assert dom.returncode == 0, dom.stderr
    found = re.search(r"<pre id=\"probe\">(.*?)</pre>", dom.stdout, re.DOTALL)
    assert found, "the probe did not run: the page did not finish loading"
    probe = json.loads(html.unescape(found.group(1)))
    shot = _artefacts() / f"report-{example}.png"
    taken = _chromium(["--window-size=1280,4000", "--hide-scrollbars", f"--screenshot={shot}",
                       (out / "report.html").as_uri()], tmp / "profile-shot")
    assert taken.returncode == 0, taken.stderr
    return request.param, out, probe, shot


def test_the_headline_comes_first_and_says_the_verdict(rendered):
    case, out, probe, _ = rendered
    _, md_headline, text_headline = CASES[case]
    lines = [ln.strip() for ln in probe["text"].splitlines() if ln.strip()]
    # The title, then the headline, before anything else.
    assert lines[1].startswith(text_headline), lines[:3]
    assert ("exit 0" if case == "certified" else "exit 1") in lines[1]
    md = (out / "report.md").read_text()
    assert md.splitlines()[2].startswith(md_headline)


def test_every_figure_is_a_non_empty_image(rendered):
    _, out, probe, _ = rendered
    images = probe["images"]
    assert len(images) >= 4, images
    for alt, complete, width, height in images:
        assert complete and width > 100 and height > 100, (alt, width, height)
    figures = sorted(p.name for p in out.glob("fig_*.png"))
    assert len(figures) == len(images)


def test_no_paper_label_appears_in_the_text(rendered):
    _, out, probe, _ = rendered
    for where, text in (("report.html (rendered)", probe["text"]), ("report.md", (out / "report.md").read_text())):
        leaked = sorted(set(PAPER_LABEL.findall(text)))
        assert not leaked, f"{where}: paper labels {leaked}"


def test_the_screenshot_is_a_rendered_page(rendered):
    _, _, _, shot = rendered
    from PIL import Image

    img = Image.open(shot)
    assert img.size == (1280, 4000)
    px = np.asarray(img.convert("L"), float)
    assert px.std() > 10  # text and figures, not a blank page
