"""Exception and warning types raised by robrel_torch.

Every error a user can trigger with bad data is an :class:`InputDataError` whose message
names what was wrong and where (file, row, column, index).  An empty feasible set is an
:class:`InfeasibleFeedbackError`.  Both derive from ``ValueError`` so that generic
handlers still catch them.
"""

from __future__ import annotations

__all__ = ["RobrelError", "InputDataError", "InfeasibleFeedbackError", "ConvergenceWarning", "SlaterWarning",
           "DataWarning"]


class RobrelError(Exception):
    """Base class of every error raised on purpose by robrel_torch."""


class InputDataError(RobrelError, ValueError):
    """Input data (tensors, files, options) is malformed; the message says where."""


class InfeasibleFeedbackError(RobrelError, ValueError):
    """The feedback admits no reward in the reward box: the feasible set is empty.

    ``conflicting`` holds labels of a conflicting subset of the constraints when it could
    be found (e.g. ``("preferences.csv row 7", "demonstration 1")``), else an empty tuple.
    ``elements``: for a batch of feasible sets, the indices of its empty elements (``()`` for
    a single set, or when the solver found the emptiness).
    """

    def __init__(self, message: str, conflicting: tuple[str, ...] = (), elements: tuple[int, ...] = ()) -> None:
        super().__init__(message)
        self.conflicting = tuple(conflicting)
        self.elements = tuple(int(i) for i in elements)


class ConvergenceWarning(UserWarning):
    """An iterative solver stopped before meeting its tolerances."""


class SlaterWarning(UserWarning):
    """The feasible set has no strictly feasible reward (Slater slack ~ 0): the theorem's guarantees do not apply."""


class DataWarning(UserWarning):
    """Input data was read, with a caveat the message states and counts (e.g. episodes that an upstream
    fragmenter discarded, so that no label speaks of them)."""
