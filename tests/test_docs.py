"""The runnable examples of the user docs: every ```python block of each page, in order, in one namespace."""

import re
import warnings
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
PAGES = ["feedback.md"]


def _blocks(page):
    return re.findall(r"```python\n(.*?)```", (DOCS / page).read_text(), flags=re.S)


@pytest.mark.parametrize("page", PAGES)
def test_the_examples_run(page, capsys):
    blocks = _blocks(page)
    assert blocks
    namespace = {"__name__": f"docs_{page}"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for code in blocks:
            exec(compile(code, f"docs/{page}", "exec"), namespace)
    assert capsys.readouterr().out.count("\n") >= len(blocks)
