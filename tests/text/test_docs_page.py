"""The python blocks of docs/rlhf-logs.md run as written."""

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[2] / "docs" / "rlhf-logs.md"


def test_python_blocks_run(monkeypatch, capsys):
    monkeypatch.chdir(DOC.parents[1])
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S)
    assert blocks
    for block in blocks:
        exec(compile(block, str(DOC), "exec"), {})
    assert capsys.readouterr().out.strip() == "True uniform"
