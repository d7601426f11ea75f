"""Round callbacks for training loops: a CSV logger of the audit after each round of feedback."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Callable

from .auditor import RobustAuditor

__all__ = ["CSVRoundLogger"]


class CSVRoundLogger:
    """Writes ``round, labels, m, M, x, worst_case_loss, uninformativeness, iterations`` per round.

    Args:
        path: the CSV file (created with a header; an existing file is replaced).
        estimate: returns the model's current ``x`` (e.g. ``lambda: float(auditor.implied_estimate(theta))``).
    """

    columns = ("round", "labels", "m", "M", "x", "worst_case_loss", "uninformativeness", "iterations")

    def __init__(self, path: str | Path, estimate: Callable[[], float]) -> None:
        self.path = Path(path)
        self.estimate = estimate
        with self.path.open("w", newline="") as f:
            csv.writer(f).writerow(self.columns)

    def on_round(self, auditor: RobustAuditor, round: int) -> None:
        m, M = (float(v) for v in auditor.bounds())
        x = float(self.estimate())
        row = (round, auditor.feasible_set.n_constraints, repr(m), repr(M), repr(x), repr(max(x - m, M - x)),
               repr((M - m) / 2), auditor.last_iterations)
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow(row)
