"""Round callbacks for training loops: a CSV logger of the audit after each round of feedback.

The numbers are those of :meth:`RobustAuditor.report` (an
:class:`~robrel_torch.auditing.audit_report.AuditReport`), so the logged worst-case loss is the
pipeline's :func:`~robrel_torch.auditing.audit_report.worst_case_loss`.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Callable

from ..errors import InputDataError
from ..model.path_input import as_path
from ..model.scalar_input import check_int
from .auditor import RobustAuditor

__all__ = ["CSVRoundLogger"]


class CSVRoundLogger:
    """Writes ``round, labels, m, M, x, worst_case_loss, uninformativeness, iterations`` per round.

    Args:
        path: the CSV file (created with a header; an existing file is replaced).
        estimate: returns the model's current ``x`` (e.g. ``lambda: float(auditor.implied_estimate(theta))``).
        labels: returns the number of labels so far, as the loop counts them (a graded label may add
            several constraints); default: the auditor's number of constraints.
    """

    columns = ("round", "labels", "m", "M", "x", "worst_case_loss", "uninformativeness", "iterations")

    def __init__(self, path: str | Path, estimate: Callable[[], float],
                 labels: Callable[[], int] | None = None) -> None:
        self.path = as_path(path, "CSVRoundLogger: path")
        for name, fn, optional in (("estimate", estimate, False), ("labels", labels, True)):
            if not (callable(fn) or (optional and fn is None)):
                raise InputDataError(f"CSVRoundLogger: {name} must be a function of no arguments"
                                     f"{' or None' if optional else ''}, got {type(fn).__name__}")
        self.estimate = estimate
        self.labels = labels
        self._write("w", self.columns)

    def on_round(self, auditor: RobustAuditor, round: int) -> None:
        rep = auditor.report(x=[self.estimate()])  # checks the estimate (a finite number)
        x = float(rep.estimates[0])
        n = auditor.feasible_set.n_constraints if self.labels is None else \
            check_int(self.labels(), "CSVRoundLogger: labels()", low=0)
        row = (round, n, repr(float(rep.m)), repr(float(rep.M)), repr(x),
               repr(float(rep.estimate_losses[0])), repr(float(rep.uninformativeness)), rep.min_result.iterations)
        self._write("a", row)

    def _write(self, mode: str, row: tuple) -> None:
        """Write one CSV row (``mode`` ``"w"``: replace the file); an :class:`OSError` (a missing folder, no
        permission) becomes an :class:`InputDataError` naming the file."""
        try:
            with self.path.open(mode, newline="") as f:
                csv.writer(f).writerow(row)
        except OSError as exc:
            reason = exc.strerror or str(exc) or type(exc).__name__
            raise InputDataError(f"CSVRoundLogger: cannot write {self.path}: {reason}") from exc
