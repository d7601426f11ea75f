"""Packaging hook: the examples ship inside the package.

Everything else is declared in pyproject.toml.  The top-level ``datasets/`` folder (the one source of
the example bundles, e.g. ``datasets/road``) is installed as the package data folder
``robrel_torch/_datasets`` of the sdist and the wheel, where :mod:`robrel_torch.io.examples` finds it
through ``importlib.resources``; a source checkout (or an editable install) reads ``datasets/`` itself.
"""

from setuptools import find_namespace_packages, setup

NOT_CODE = ["*__pycache__*"]
EXAMPLES = ["robrel_torch._datasets"] + [f"robrel_torch._datasets.{p}"
                                        for p in find_namespace_packages(where="datasets", exclude=NOT_CODE)]

setup(
    packages=find_namespace_packages(include=["robrel_torch", "robrel_torch.*"], exclude=NOT_CODE) + EXAMPLES,
    package_dir={"robrel_torch._datasets": "datasets"},
    package_data={p: ["*"] for p in EXAMPLES},
    exclude_package_data={p: ["*.pyc"] for p in EXAMPLES},
)
