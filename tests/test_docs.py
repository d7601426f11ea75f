"""Every Python block of README.md and docs/*.md runs as written.

The blocks of one page run in order in one fresh interpreter (a later block may use what an earlier
one built), from the repository root, with one thread and no network.
"""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
PRELUDE = "import torch\ntorch.set_num_threads(1)\n"


def _blocks(path: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", path.read_text(encoding="utf-8"), re.S | re.M)


@pytest.mark.parametrize("page", [p for p in PAGES if _blocks(p)], ids=lambda p: str(p.relative_to(ROOT)))
def test_the_python_blocks_of_a_page_run(page, tmp_path):
    code = PRELUDE + "\n".join(_blocks(page))
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "MPLBACKEND": "Agg",
           "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1"}
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, f"{page.name}: a block failed\n--- stderr ---\n{res.stderr[-3000:]}"
    assert res.stdout.count("\n") >= len(_blocks(page))  # every block prints what it shows


def test_the_readme_and_the_docs_have_blocks():
    assert len(_blocks(ROOT / "README.md")) >= 2 and len([p for p in PAGES if _blocks(p)]) >= 3


@pytest.mark.parametrize("path", sorted([*(ROOT / "docs").glob("*.md"), ROOT / "README.md",
                                         *(ROOT / "datasets").glob("*/README.md")]), ids=lambda p: p.name)
def test_docs_do_not_refer_to_issues(path):
    """The docs speak of the project, not of its issue tracker."""
    text = path.read_text(encoding="utf-8")
    hits = [m.group(0) for m in re.finditer(r"\bissues?\b[^.\n]{0,20}", text, re.I)]
    assert not hits, f"{path.relative_to(ROOT)}: {hits}"
