"""The shipped examples: found in the installed package data first, then in the source checkout's datasets/."""

from pathlib import Path

import pytest

from robrel_torch import InputDataError
from robrel_torch.io import examples, read_bundle

ROOT = Path(__file__).resolve().parents[2]


def test_the_checkout_reads_datasets():
    assert examples.example_bundle() == ROOT / "datasets" / "road"
    assert "road" in examples.example_names()
    assert read_bundle(examples.example_bundle("road")).audits


def _bundle(folder: Path, name: str) -> Path:
    (folder / name).mkdir(parents=True)
    (folder / name / "bundle.toml").write_text("")
    return folder / name


def test_search_order_and_errors(tmp_path, monkeypatch):
    shipped, checkout = tmp_path / "_datasets", tmp_path / "datasets"
    monkeypatch.setattr(examples, "example_folders", lambda: [shipped, checkout])
    with pytest.raises(InputDataError) as info:
        examples.example_bundle()
    assert str(info.value).startswith(f"bundled example not found at {shipped / 'road'} or {checkout / 'road'}")
    a = _bundle(shipped, "road")
    _bundle(checkout, "road")
    b = _bundle(checkout, "grid")
    (checkout / "notes").mkdir()  # a folder without bundle.toml is no example
    assert examples.example_bundle() == a and examples.example_bundle("grid") == b  # the package data first
    assert examples.example_names() == ("road", "grid")
    with pytest.raises(InputDataError, match=r"no example bundle named 'nope' \(examples: road, grid\)"):
        examples.example_bundle("nope")


def test_the_installed_layout_comes_first():
    import robrel_torch

    folders = examples.example_folders()
    assert folders[-1] == ROOT / "datasets"
    assert all(f.name in ("_datasets", "datasets") for f in folders)
    assert len(folders) == 1 or folders[0] == Path(robrel_torch.__file__).parent / "_datasets"
