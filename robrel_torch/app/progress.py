"""The progress bar of ``robrel audit`` (tqdm on stderr), fed by the solvers' progress callback."""

from __future__ import annotations

import sys

__all__ = ["ProgressBar", "AuditsDone"]


class ProgressBar:
    """A :class:`~robrel_torch.solvers.result.ProgressCallback` drawing iterations done of the budget.

    ``enabled=False``: does nothing (``--quiet``, no terminal, nothing to solve).
    """

    def __init__(self, enabled: bool, desc: str) -> None:
        self.bar = None
        if enabled:
            from tqdm import tqdm
            self.bar = tqdm(total=1, file=sys.stderr, desc=desc, leave=False, dynamic_ncols=True)

    def __call__(self, progress) -> None:
        """A :class:`~robrel_torch.solvers.result.SolverProgress`: iterations done of the budget."""
        if self.bar is not None:
            self.bar.total = progress.max_iterations
            self.bar.n = progress.iteration
            self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class AuditsDone:
    """A progress record of audits done of ``total`` (``--scheduler``: the bar counts audits, not iterations)."""

    def __init__(self, total: int) -> None:
        self.iteration, self.max_iterations = 0, max(int(total), 1)

    def add(self, n: int) -> "AuditsDone":
        """Count ``n`` more audits done; returns itself (to pass to :class:`ProgressBar`)."""
        self.iteration += int(n)
        return self
