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


def _blocks(path: Path, lang: str = "python") -> list[str]:
    """The blocks of ``path`` fenced as ``lang``."""
    return re.findall(rf"^```{lang}\n(.*?)^```", path.read_text(encoding="utf-8"), re.S | re.M)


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


# ------------------------------------------------------------------ the outputs the README shows
NUMBER = r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?"


def _shown_outputs() -> list[str]:
    """The README's output blocks of the commands it shows (plain fences opening with ``audit default``)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return re.findall(r"^```\n(audit default\n.*?)^```", text, re.S | re.M)  # anchored: a bare ``` also closes blocks


def _readme_command(prefix: str) -> list[str]:
    """The first command line of the README's bash blocks that starts with ``prefix`` (comment dropped)."""
    for block in _blocks(ROOT / "README.md", "bash"):
        for line in block.splitlines():
            if line.startswith(prefix):
                return line.split("#")[0].split()[1:]
    raise AssertionError(f"README.md shows no command starting with {prefix!r}")


def _assert_shown(shown: str, printed: str) -> None:
    """Every line shown (but an elided ``...`` one and the timing line) is printed, its figures equal to the
    printed ones within 1.5 units of the shown last digit (the rounding of a printed figure, no more)."""
    out = [ln.rstrip() for ln in printed.splitlines()]
    for line in shown.rstrip("\n").splitlines():
        if "..." in line or line.lstrip().startswith("solver:"):
            continue
        words = re.sub(NUMBER, "#", line).split()
        match = [o for o in out if re.sub(NUMBER, "#", o).split() == words]
        assert match, f"README.md shows {line.strip()!r}; the command printed no such line:\n{printed}"
        for want, got in zip(re.findall(NUMBER, line), re.findall(NUMBER, match[0])):
            digits = len(want.split(".")[1].split("e")[0]) if "." in want else 0
            assert abs(float(want) - float(got)) <= 1.5 * 10.0 ** -digits, f"README.md shows {line.strip()!r}, printed {match[0]!r}"


def test_the_readme_shows_what_robrel_audit_prints(tmp_path, monkeypatch, capsys):
    """``robrel audit`` (no argument: the bundled road example) prints the figures the README shows."""
    from robrel_torch.app.cli import main

    monkeypatch.chdir(tmp_path)
    argv = _readme_command("robrel audit")
    assert argv == ["audit"], argv
    assert main(argv) == 0
    _assert_shown(_shown_outputs()[0], capsys.readouterr().out)


def test_the_readme_shows_what_robrel_audit_prefs_prints(tmp_path, monkeypatch, capsys):
    """The RLHF toy log's ``robrel audit-prefs`` (MiniLM features, offline) prints the figures the README shows."""
    pytest.importorskip("sentence_transformers")
    from robrel_torch.app.cli import main

    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("HOME", str(tmp_path))  # the featurizer's on-disk cache: a fresh one
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    argv = _readme_command("robrel audit-prefs")
    assert main(argv) == 0
    _assert_shown(_shown_outputs()[1], capsys.readouterr().out)


def test_a_drifted_readme_figure_is_caught():
    """The comparison fails on a figure two units off in its last digit, and on a missing line."""
    printed = "audit default\n  m = -0.620717   M = 1.02089   x_robust = 0.200087\n"
    _assert_shown("audit default\n  m = -0.620717   M = 1.02088   x_robust = 0.200087\n", printed)
    with pytest.raises(AssertionError):
        _assert_shown("audit default\n  m = -0.620717   M = 1.02087   x_robust = 0.200087\n", printed)
    with pytest.raises(AssertionError):
        _assert_shown("audit default\n  source  x\n", printed)


PATH_MENTION = re.compile(r"\b((?:tests|benchmarks|robrel_torch)/[A-Za-z0-9_/]+\.py)\b")


def test_every_source_file_the_docs_and_benchmarks_name_exists():
    """A module, test or benchmark named by path in the README, docs/*.md, the benchmarks or the package's docstrings
    exists: moving a file (as the layout change of the solver-contract issue did) must not leave a stale name (a
    benchmark that runs ``tests/test_fuzz_bundle.py`` after it moved to ``tests/io/`` fails without a word)."""
    texts = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "benchmarks").glob("*.py")),
             *sorted((ROOT / "robrel_torch").rglob("*.py"))]
    missing = sorted({f"{t.relative_to(ROOT)}: {m}" for t in texts for m in PATH_MENTION.findall(t.read_text(encoding="utf-8"))
                      if not (ROOT / m).exists()})
    assert not missing, missing
