"""What an audit bundle (format ``robrel-bundle/1``) is: its fixed names, size limits and the
:class:`Bundle` it is read into.

A bundle is a directory holding ``bundle.toml`` and CSV files; see ``docs/bundle-format.md``.
:func:`~robrel_torch.io.bundle_read.read_bundle` reads one, :func:`~robrel_torch.io.bundle_write.write_bundle`
writes one (both are exported by :mod:`robrel_torch.io`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torch import Tensor

from ..model.feasible_set import FeasibleSet
from ..model.feedback import Demonstration, LinearFeedback, PolicyComparison
from ..model.mdp import TabularMDP
from ..model.rewards import RewardSpace

__all__ = ["FORMAT", "MANIFEST", "TRAJECTORIES", "POLICIES", "PREFERENCES", "DEFAULT_AUDIT",
           "MAX_REWARD_ENTRIES", "MAX_TRANSITION_ENTRIES", "Bundle"]

FORMAT = "robrel-bundle/1"
MANIFEST = "bundle.toml"
TRAJECTORIES = "trajectories.csv"
POLICIES = "policies.csv"
PREFERENCES = "preferences.csv"
#: The audit's name when no row of ``preferences.csv`` names one.
DEFAULT_AUDIT = "default"
#: Size limits (dense float64 tensors): reward entries H*S*A and transition entries H*S*A*S per environment.
MAX_REWARD_ENTRIES = 2 ** 26
MAX_TRANSITION_ENTRIES = 2 ** 28


@dataclass(frozen=True, eq=False)
class Bundle:
    """A bundle read from disk, resolved to tensors.

    Attributes:
        path: the bundle directory (as given).
        H, S, A: horizon, states, actions.
        space: the reward space (tabular box, or features with a box on theta).
        environments: name -> :class:`TabularMDP`.
        datasets: name -> ``(states (n, H), actions (n, H))`` int64 trajectories.
        trajectory_ids: name -> the ids of its trajectories, in file order.
        policies: name -> stochastic policy ``(H, S, A)``.
        audits: audit name -> single :class:`FeasibleSet` (labels name each constraint), in
            order of first appearance.
        d1, d2: application occupancies ``(H, S, A)``: of ``policy1`` and ``policy2``, of the trajectories
            ``trajectory1`` and ``trajectory2`` (indicator occupancies), or zeros (``kind = "reward"``).
        estimates: the manifest's numbers ``x``.
        reward_models: ``(path as written, theta (k,))`` in manifest order.
        solver: the manifest's ``[solver]`` table (validated).
        demonstrations, policy_comparisons, linear_feedback: the feedback every audit shares, with
            their labels (a BTL ``[[policy_comparison]]`` is two rows, ``policy comparison N (BTL lower)``
            and ``(BTL upper)``; ``linear_feedback`` is ``None`` without ``[[linear_feedback]]``).
        temperature: the BTL temperature ``beta`` (``[feedback] temperature``, default 1).
        manifest: the raw manifest.
        application: ``[application] kind``: ``"policy"`` (default), ``"trajectory"`` or ``"reward"``.
        loss: ``[application] loss`` of ``kind = "reward"`` (``"linf"``), else ``None``.
    """

    path: Path
    H: int
    S: int
    A: int
    space: RewardSpace
    environments: dict[str, TabularMDP]
    datasets: dict[str, tuple[Tensor, Tensor]]
    trajectory_ids: dict[str, tuple[str, ...]]
    policies: dict[str, Tensor]
    audits: dict[str, FeasibleSet]
    d1: Tensor
    d2: Tensor
    estimates: tuple[float, ...]
    reward_models: tuple[tuple[str, Tensor], ...]
    solver: dict[str, Any]
    demonstrations: tuple[Demonstration, ...] = ()
    demonstration_labels: tuple[str, ...] = ()
    policy_comparisons: tuple[PolicyComparison, ...] = ()
    policy_comparison_labels: tuple[str, ...] = ()
    trajectory_index: dict[str, tuple[str, int]] = field(default_factory=dict, repr=False)
    has_trajectories: bool = False
    manifest: dict[str, Any] = field(default_factory=dict, repr=False)
    linear_feedback: LinearFeedback | None = None
    linear_feedback_labels: tuple[str, ...] = ()
    temperature: float = 1.0
    application: str = "policy"
    loss: str | None = None

    @property
    def c(self) -> Tensor:
        """``d1 - d2 (H, S, A)``, the application's objective in reward space."""
        return self.d1 - self.d2

    def digest(self) -> str:
        """SHA-256 over the bundle's files (:func:`~robrel_torch.io.bundle_paths.bundle_digest`)."""
        from .bundle_paths import bundle_digest

        return bundle_digest(self.path)
