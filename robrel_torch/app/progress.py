"""The progress bar of ``robrel audit`` (tqdm on stderr), fed by the solvers' progress callback."""

from __future__ import annotations

import sys

__all__ = ["ProgressBar"]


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
