"""The example bundles shipped with the package (``robrel audit`` without a bundle audits ``road``).

The one source of the examples is the top-level ``datasets/`` folder of the repository (one
bundle per sub-folder, e.g. ``datasets/road``).  The sdist and the wheel carry it as the package
data folder ``robrel_torch/_datasets`` (``setup.py``), found here through ``importlib.resources``;
in a source checkout or an editable install, ``datasets/`` beside the package is read instead.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

from ..errors import InputDataError

__all__ = ["DEFAULT_EXAMPLE", "example_folders", "example_names", "example_bundle"]

#: The example ``robrel audit`` and ``robrel plot`` run without a bundle.
DEFAULT_EXAMPLE = "road"
#: The package data folder of the examples in an installed distribution.
PACKAGE_FOLDER = "_datasets"


def example_folders() -> list[Path]:
    """Where the examples may lie, in search order: the installed package data, then the source checkout."""
    places = []
    shipped = importlib.resources.files("robrel_torch").joinpath(PACKAGE_FOLDER)
    if isinstance(shipped, Path):  # a package unpacked on disk (not imported from a zip)
        places.append(shipped)
    import robrel_torch

    places.append(Path(robrel_torch.__file__).resolve().parent.parent / "datasets")
    return places


def _found() -> dict[str, Path]:
    """``{name: bundle folder}`` of every example, the first place holding a name winning."""
    out: dict[str, Path] = {}
    for folder in example_folders():
        if folder.is_dir():
            for sub in sorted(folder.iterdir()):
                if (sub / "bundle.toml").is_file():
                    out.setdefault(sub.name, sub)
    return out


def example_names() -> tuple[str, ...]:
    """The names of the shipped examples (``("road",)``)."""
    return tuple(_found())


def example_bundle(name: str = DEFAULT_EXAMPLE) -> Path:
    """The folder of the example bundle ``name`` (default ``"road"``).

    Raises:
        InputDataError: no such example (the message lists the examples found), or none is installed
            (the message names the folders searched).
    """
    found = _found()
    if name in found:
        return found[name]
    if found:
        raise InputDataError(f"no example bundle named {name!r} (examples: {', '.join(found)})")
    places = " or ".join(str(p / name) for p in example_folders())
    raise InputDataError(f"bundled example not found at {places}: the package was installed without its "
                         "examples (reinstall it from the wheel or the sdist)")
