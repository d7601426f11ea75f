"""The user docs: docs/install.md's Python blocks run as written, and the docs speak of the project, not of
its issue tracker."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _blocks(name: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "docs" / name).read_text(encoding="utf-8"), re.S)


def test_install_page_examples_run(capsys):
    blocks = _blocks("install.md")
    assert len(blocks) == 4
    for i, code in enumerate(blocks):
        exec(compile(code, f"docs/install.md block {i + 1}", "exec"), {})
    out = capsys.readouterr().out
    assert "('road',)" in out and "['default']" in out
    assert "{'preferences.csv row 2': 2.7}" in out  # only the contradicting comparison is relaxed


@pytest.mark.parametrize("path", sorted([*(ROOT / "docs").glob("*.md"), ROOT / "README.md",
                                         *(ROOT / "datasets").glob("*/README.md")]), ids=lambda p: p.name)
def test_docs_do_not_refer_to_issues(path):
    text = path.read_text(encoding="utf-8")
    hits = [m.group(0) for m in re.finditer(r"\bissues?\b[^.\n]{0,20}", text, re.I)]
    assert not hits, f"{path.relative_to(ROOT)}: {hits}"
