"""robrel_torch: robust audits of rewards learned from feedback (Rob-ReL, Lazzati & Metelli).

Data flows one way: MDPs and feedback -> :class:`FeasibleSet` (stacked constraint tensors)
-> the solver table (the exact LP, the paper's PDSM, PDHG for large problems; ``method="auto"``
picks by size) -> :func:`audit`, the one audit pipeline -> :class:`AuditReport` (and, for
bundles, ``robrel-report/1`` entries).  Importing the package has no side effects.
"""

from .auditing.pipeline import AuditReport, Certificate, RewardEstimate, audit, worst_case_loss
from .solvers.table import solve_bounds
from .errors import ConvergenceWarning, InfeasibleFeedbackError, InputDataError, RobrelError, SlaterWarning
from .model.btl import BTLPolicyComparison, BTLTrajectoryComparison
from .model.feasible_set import FeasibleSet
from .model.feedback import (
    Demonstration, LinearFeedback, PolicyComparison, Trajectory, TrajectoryComparison, TrajectoryComparisons,
)
from .solvers.lp import lp_bound, slater_slack
from .model.mdp import (
    TabularMDP,
    backward_induction,
    deterministic_occupancy,
    evaluate_policy,
    occupancy,
    optimal_return,
)
from .solvers.pdsm import PDSMConfig, pdsm_bound, pdsm_bounds, theorem_parameters
from .solvers.lp import LPConfig
from .solvers.pdhg import PDHGConfig
from .solvers.result import BoundResult, SolverHistory
from .model.rewards import RewardSpace, state_features, stationary_features
from .training.auditor import RobustAuditor

__version__ = "0.1.0"

__all__ = [
    "AuditReport", "BTLPolicyComparison", "BTLTrajectoryComparison", "BoundResult", "Certificate", "SlaterWarning", "ConvergenceWarning", "Demonstration", "FeasibleSet", "InfeasibleFeedbackError",
    "InputDataError", "LinearFeedback", "LPConfig", "PDHGConfig", "PDSMConfig", "PolicyComparison", "RewardEstimate", "RewardSpace", "RobrelError",
    "SolverHistory", "TabularMDP", "Trajectory", "TrajectoryComparison", "TrajectoryComparisons", "audit",
    "backward_induction", "deterministic_occupancy", "evaluate_policy", "lp_bound", "occupancy", "optimal_return",
    "pdsm_bound", "pdsm_bounds", "slater_slack", "solve_bounds", "state_features", "stationary_features",
    "theorem_parameters", "worst_case_loss", "RobustAuditor", "read_bundle",
]


def __getattr__(name: str):
    """``read_bundle`` is imported on first use: the bundle readers need pandas, the core does not."""
    if name == "read_bundle":
        from .io import read_bundle

        return read_bundle
    raise AttributeError(f"module 'robrel_torch' has no attribute {name!r}")
