"""The soundness ledger (docs/SOUNDNESS.md) names tests that exist and covers every constant; the report embeds the
entries it cites, so its links work wherever it is moved."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from deepmpc_verify import reporting
from deepmpc_verify.reporting import LEDGER, ledger_anchor, ledger_entries, ledger_link

ROOT = Path(__file__).resolve().parents[2]
TEXT = LEDGER.read_text()


def _tests_in(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {n.name for n in tree.body if isinstance(n, ast.FunctionDef) and n.name.startswith("test_")}


FILE = r"(?:tests/[\w/]+/)?test_\w+\.py"


def _resolve(path: str) -> Path:
    if path.startswith("tests/"):
        return ROOT / path
    found = list((ROOT / "tests").rglob(path))
    assert len(found) == 1, f"{path}: {found}"
    return found[0]


def test_every_test_the_ledger_names_exists():
    refs = re.findall(rf"({FILE})((?:::\w+)?)", TEXT)
    assert len(refs) > 25
    for path, name in refs:
        file = _resolve(path)
        assert file.exists(), path
        if name:
            assert name[2:] in _tests_in(file), f"{path}{name}"
    # References written as `::name` refer to the file named last before them.
    for match in re.finditer(r"`::(\w+)`", TEXT):
        preceding = list(re.finditer(FILE, TEXT[: match.start()]))
        assert preceding, match.group(0)
        file = _resolve(preceding[-1].group(0))
        assert match.group(1) in _tests_in(file), f"{preceding[-1].group(0)}::{match.group(1)}"


CONSTANTS = ["L_f", "L_g", "delta_g", "delta_g_hat", "sigma", "sigma_initial_network", "m", "L_phi", "w_prime_max",
             "theta", "c", "c1", "c2", "c3", "c3_hat", "gamma", "c_bar", "beta", "h_bound"]


@pytest.mark.parametrize("name", CONSTANTS)
def test_every_constant_has_an_anchor_and_the_report_links_to_its_copy_in_the_page(name):
    anchor = ledger_anchor(name)
    assert f'<a id="{anchor}"></a>' in TEXT
    assert ledger_link(name) == f"#ledger-{anchor}"  # in the page: no path that breaks when the folder moves
    [(anchors, text)] = ledger_entries([name])
    assert anchors == [anchor]
    paragraph = next(p for p in re.split(r"\n[ \t]*\n", TEXT) if f'<a id="{anchor}"></a>' in p)
    assert text == " ".join(re.sub(r'<a id="[\w-]+"></a>', "", paragraph).split()) and len(text.split()) >= 3


def test_entries_that_share_a_paragraph_are_embedded_once_with_every_anchor():
    entries = ledger_entries(CONSTANTS)
    texts = [t for _, t in entries]
    assert len(texts) == len(set(texts))
    anchors = [a for group, _ in entries for a in group]
    assert sorted(anchors) == sorted({ledger_anchor(n) for n in CONSTANTS})
    shared = next(group for group, t in entries if "L_f = |A|_2" in t)
    assert {"l-f", "l-g", "delta-g", "delta-g-hat"} <= set(shared)


def test_without_the_ledger_there_is_no_link(monkeypatch, tmp_path):
    monkeypatch.setattr(reporting, "LEDGER", tmp_path / "SOUNDNESS.md")
    assert ledger_link("c1") is None and ledger_entries(["c1"]) == []
