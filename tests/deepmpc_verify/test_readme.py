"""The README's Python API example runs as written (from a folder laid out like the repository root)."""

from __future__ import annotations

import re
from pathlib import Path

import deepmpc_verify

README = Path(__file__).resolve().parents[2] / "README.md"


def python_api_example() -> str:
    text = README.read_text(encoding="utf-8")
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the Python API section has one python block"
    return blocks[0]


def test_the_readme_python_api_example_runs(tmp_path, monkeypatch, capsys):
    examples = Path(deepmpc_verify.__file__).parent / "examples"
    (tmp_path / "deepmpc_verify").mkdir()
    (tmp_path / "deepmpc_verify" / "examples").symlink_to(examples)
    monkeypatch.chdir(tmp_path)
    code = python_api_example()
    namespace: dict = {}
    exec(compile(code, str(README), "exec"), namespace)  # noqa: S102 - our own README
    printed = capsys.readouterr().out.split()
    cert = namespace["cert"]
    assert printed[0] == cert.verdicts["proposition1"] == "certified"  # the small-disturbance example
    assert float(printed[1]) == cert.constants["c2"].sound
    assert int(printed[2]) == cert.exit_code
    written = tmp_path / "results" / "wing-rock-small-api"
    assert (written / "certificate.json").read_text() == cert.to_json()
    assert (written / "report.html").exists()


def test_the_readme_names_every_shipped_example_in_its_commands():
    from deepmpc_verify.cli import EXAMPLES

    text = README.read_text(encoding="utf-8")
    commands = text.split("## Commands", 1)[1].split("\n## ", 1)[0]
    line = commands.split("deepmpc-verify example [NAME]", 1)[1].split("deepmpc-verify schema", 1)[0]
    named = re.findall(r"[a-z][a-z-]+[a-z]", line.split("(", 1)[1].split(")", 1)[0])
    assert sorted(named) == sorted(EXAMPLES)
