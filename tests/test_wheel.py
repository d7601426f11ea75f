"""The distribution a newcomer installs: the wheel carries the example bundles of ``datasets/``, and
``robrel audit`` finds them through ``importlib.resources`` from any folder, with no source tree.

(.ci/run also installs the wheel into a fresh virtual environment and runs ``robrel audit`` and
``robrel plot`` from an empty folder.)
"""

import json
import os
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "setup.py", "README.md", "robrel_torch", "datasets")
JUNK = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build", "dist")


def _example_files() -> dict[str, bytes]:
    """Every file of ``datasets/`` by its path relative to it."""
    return {p.relative_to(ROOT / "datasets").as_posix(): p.read_bytes()
            for p in sorted((ROOT / "datasets").rglob("*"))
            if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"}


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """A copy of the checkout's packaged files (the build writes build/ and *.egg-info beside them)."""
    setuptools = pytest.importorskip("setuptools")
    if tuple(int(x) for x in setuptools.__version__.split(".")[:2]) < (70, 1):
        pytest.skip(f"building a wheel offline needs setuptools >= 70.1 (bdist_wheel), found {setuptools.__version__}")
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        s = ROOT / name
        (shutil.copytree(s, src / name, ignore=JUNK) if s.is_dir() else shutil.copy2(s, src / name))
    return src


@pytest.fixture(scope="module")
def wheel(source, tmp_path_factory) -> Path:
    """The wheel built from the copy (the build backend of this environment, offline)."""
    src = source
    out = tmp_path_factory.mktemp("dist")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                        "-q", "-w", str(out), str(src)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    (whl,) = out.glob("robrel_torch-*.whl")
    return whl


def test_the_wheel_carries_every_example_file(wheel):
    files = _example_files()
    assert "road/bundle.toml" in files and len(files) >= 10
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for rel, data in files.items():
            assert f"robrel_torch/_datasets/{rel}" in names, rel
            assert z.read(f"robrel_torch/_datasets/{rel}") == data, rel
        assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
        assert not [n for n in names if n.startswith("datasets/")], "the examples belong inside the package"


def test_the_sdist_carries_the_examples_folder(source, tmp_path):
    code = f"from setuptools import build_meta; print(build_meta.build_sdist({str(tmp_path)!r}))"
    r = subprocess.run([sys.executable, "-c", code], cwd=source, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    with tarfile.open(tmp_path / r.stdout.strip().splitlines()[-1]) as t:
        names = {n.split("/", 1)[1] for n in t.getnames() if "/" in n}
    assert {"setup.py", "pyproject.toml"} <= names
    assert {f"datasets/{rel}" for rel in _example_files()} <= names  # the wheel built from it maps them


def test_the_installed_command_audits_the_example_from_an_empty_folder(wheel, tmp_path):
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    empty = tmp_path / "empty"
    empty.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}  # the unpacked wheel, not this checkout
    r = subprocess.run([sys.executable, "-m", "robrel_torch", "audit", "--quiet", "--json", "report.json"],
                       cwd=empty, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    report = json.loads((empty / "report.json").read_text())
    assert Path(report["bundle"]) == site / "robrel_torch" / "_datasets" / "road"
    assert [a["audit"] for a in report["audits"]] == ["default"] and "error" not in report["audits"][0]
    assert sorted(p.name for p in empty.iterdir()) == ["report.json"]
