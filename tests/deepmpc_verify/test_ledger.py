"""The soundness ledger (docs/SOUNDNESS.md) names tests that exist and covers every constant."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from deepmpc_verify.reporting import LEDGER, ledger_link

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


@pytest.mark.parametrize("name", ["L_f", "L_g", "delta_g", "delta_g_hat", "sigma", "sigma_initial_network", "m", "L_phi",
                                  "w_prime_max", "theta", "c", "c1", "c2", "c3", "c3_hat", "gamma", "c_bar", "beta",
                                  "h_bound"])
def test_every_constant_has_an_anchor(name):
    anchor = ledger_link(name).split("#", 1)[1]
    assert f'<a id="{anchor}"></a>' in TEXT
