"""robrel_torch: robust audits of rewards learned from feedback (Rob-ReL, Lazzati & Metelli).

Data flows one way: MDPs and feedback -> :class:`FeasibleSet` (stacked constraint tensors)
-> the solver table (the exact LP, the paper's PDSM, PDHG and cutting planes for large problems;
``method="auto"`` picks by size) -> :func:`audit`, the one audit pipeline -> :class:`AuditReport`
(and, for bundles, ``robrel-report/1`` entries).  Importing the package has no side effects.

The top level holds what an audit needs and nothing more; everything else stays importable
from its module (``robrel_torch.solvers.lp.lp_bound``, ``robrel_torch.model.mdp.occupancy``,
``robrel_torch.solvers.table.solve_bounds``, ...).
"""

from .auditing.pipeline import AuditReport, Certificate, RewardEstimate, audit, worst_case_loss
from .errors import ConvergenceWarning, InfeasibleFeedbackError, InputDataError, RobrelError, SlaterWarning
from .model.btl import BTLPolicyComparison, BTLTrajectoryComparison
from .model.feasible_set import FeasibleSet
from .model.feedback import (
    Demonstration, LinearFeedback, PolicyComparison, Trajectory, TrajectoryComparison, TrajectoryComparisons,
)
from .model.mdp import TabularMDP
from .model.rewards import RewardSpace
from .solvers.lp import LPConfig
from .solvers.pdhg import PDHGConfig
from .solvers.pdsm import PDSMConfig
from .solvers.result import BoundResult
from .training.auditor import RobustAuditor

__version__ = "0.1.0"

__all__ = [
    # data types
    "TabularMDP", "RewardSpace", "Trajectory", "Demonstration", "TrajectoryComparison", "TrajectoryComparisons",
    "PolicyComparison", "LinearFeedback", "BTLTrajectoryComparison", "BTLPolicyComparison", "FeasibleSet",
    # the audit
    "audit", "AuditReport", "RewardEstimate", "Certificate", "worst_case_loss", "BoundResult",
    # solver configurations
    "LPConfig", "PDSMConfig", "PDHGConfig",
    # errors and warnings
    "RobrelError", "InputDataError", "InfeasibleFeedbackError", "SlaterWarning", "ConvergenceWarning",
    # training loops and bundles
    "RobustAuditor", "read_bundle",
]


def __getattr__(name: str):
    """``read_bundle`` is imported on first use: the bundle readers need pandas, the core does not."""
    if name == "read_bundle":
        from .io import read_bundle

        return read_bundle
    raise AttributeError(f"module 'robrel_torch' has no attribute {name!r}")
