"""robrel_torch.app.progress: the tqdm bar follows the solver's progress records."""

import io
from types import SimpleNamespace

import pytest

from robrel_torch.app import progress as progress_module
from robrel_torch.app.progress import AuditsDone, ProgressBar


def test_disabled_bar_does_nothing():
    bar = ProgressBar(False, "audit")
    assert bar.bar is None
    bar(SimpleNamespace(iteration=3, max_iterations=10))
    bar.close()


def test_enabled_bar_tracks_iterations_of_the_budget(monkeypatch):
    pytest.importorskip("tqdm")
    err = io.StringIO()
    monkeypatch.setattr(progress_module.sys, "stderr", err)
    bar = ProgressBar(True, "audit")
    bar(SimpleNamespace(iteration=3, max_iterations=10))
    assert (bar.bar.n, bar.bar.total) == (3, 10)
    bar(SimpleNamespace(iteration=10, max_iterations=10))
    assert bar.bar.n == 10
    assert "audit" in err.getvalue() and "10/10" in err.getvalue()
    bar.close()


def test_audits_done_counts():
    d = AuditsDone(4)
    assert (d.iteration, d.max_iterations) == (0, 4)
    assert d.add(1) is d and d.add(2).iteration == 3
    assert AuditsDone(0).max_iterations == 1  # never a zero budget
