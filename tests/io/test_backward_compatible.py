"""A bundle valid before the framework's feedback (BTL rows, [feedback], [[linear_feedback]]) gives the same report.

``data/reports_before_feedback.json`` holds the LP report entries (without solver timings) that the code before
that change (commit 82d021d) gave for ``datasets/road`` and the test bundles of ``conftest.Problem`` (tabular,
feature rewards, and one audit with an empty feasible set); today's code must reproduce them to 1e-9.
"""

import json
import warnings
from pathlib import Path

import pytest

from robrel_torch.io import read_bundle
from robrel_torch.io.named_audits import solve_audits

from conftest import Problem

HERE = Path(__file__).resolve().parent
ROAD = HERE.parents[1] / "datasets" / "road"
BEFORE = json.loads((HERE / "data" / "reports_before_feedback.json").read_text())


def _report(path):
    b = read_bundle(path)
    entries = solve_audits(list(b.audits.items()), b.c, method="lp", estimates=b.estimates,
                           reward_models=b.reward_models)
    for e in entries:
        e.pop("solver", None)
    return entries


def _same(x, y, where=""):
    if isinstance(x, dict):
        assert set(x) == set(y), where
        for k in x:
            _same(x[k], y[k], f"{where}.{k}")
    elif isinstance(x, list):
        assert len(x) == len(y), where
        for i, (u, v) in enumerate(zip(x, y)):
            _same(u, v, f"{where}[{i}]")
    elif isinstance(x, float) and isinstance(y, float):
        assert x == pytest.approx(y, abs=1e-9), where
    else:
        assert x == y, where


@pytest.mark.parametrize("name, kwargs", [("road", None), ("problem", {}), ("features", {"features": True}),
                                          ("bad", {"bad_audit": "b"})])
def test_reports_are_unchanged(tmp_path, name, kwargs):
    path = ROAD if kwargs is None else Problem(tmp_path / name, **kwargs).path
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _same(_report(path), BEFORE[name], name)
