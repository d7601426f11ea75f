"""``RobustAuditor``: the audit as a ``torch.nn.Module`` for training loops.

It holds the feasible set's constraint tensors and the application's occupancies as buffers
(``.to(device)`` and ``state_dict()`` work), grows the feedback during training without
rebuilding, and keeps the PDSM state (primal iterate, multipliers, subgradient cuts, dual
bounds) so that :meth:`RobustAuditor.refresh` warm-starts from the previous solve.

    auditor = RobustAuditor(space, d_pi1, d_pi2)
    for round in rounds:
        auditor.add_trajectory_comparisons(pref_s, pref_a, rej_s, rej_a, t)
        m, M = auditor.refresh()
        loss = auditor(x_model)            # max(x - m, M - x), differentiable in x
        penalty = auditor.penalty(theta)   # relu(g(theta)).sum(): hard feedback as a penalty
        ask = auditor.suggest_queries(pool, k=4)   # the candidate queries of largest worst-case information gain

With ``certify=True`` every refresh also certifies the bounds (:attr:`RobustAuditor.certificate`;
the solve stops on the certified gap) and the losses are the certified ones.  The Slater point
is computed once and kept (a buffer): each refresh re-verifies it exactly on the grown feedback
and computes a new one only where the new rows make it infeasible or cut most of its slack
(:func:`~robrel_torch.auditing.slater_point.slater_point` with ``previous=``).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Protocol, Sequence

import torch
from torch import Tensor, nn

from ..auditing.active_queries import QueryPool, QueryRanking, rank_queries
from ..auditing.audit_report import (AuditReport, certified_estimates, read_estimates, report_from_bounds,
                                     worst_case_loss)
from ..auditing.certificate import Certificate, CertifiedBounds, certify_bounds
from ..auditing.certified_gap import CERTIFY_TOL, CertifiedGapRule, certified_config
from ..auditing.slater_point import SLATER_POINT_METHODS, SlaterPoint, slater_point
from ..errors import InputDataError
from ..model.constraint_tensors import ConstraintTensors, default_labels
from ..model.feasible_set import FeasibleSet
from ..model.feedback import (Demonstration, PolicyComparison, TrajectoryComparisons, check_occupancy,
                              feedback_label)
from ..solvers.pdsm import PDSMConfig, PDSMState, pdsm_solve
from ..solvers.result import BoundResult
from ..model.rewards import RewardSpace
from ..model.tensor_input import as_tensor, is_real
from ..model.scalar_input import check_choice, check_flag, check_int
from ..model.unsatisfiable import raise_if_unsatisfiable

__all__ = ["RobustAuditor", "RoundCallback"]

#: The feasible set's constraint tensors, one buffer each (named as the fields of ConstraintTensors).
_FS_BUFFERS = ConstraintTensors.field_names()
#: The reward space's buffers.
_SPACE_BUFFERS = ("lower", "upper", "features")
_STATE_TENSORS = ("theta", "lam", "omega", "cuts", "cut_t", "cut_demo", "cut_norm", "objective", "dual_best")


class RoundCallback(Protocol):
    """What a user's training loop calls after each round of feedback."""

    def on_round(self, auditor: "RobustAuditor", round: int) -> None: ...


def _listed(items: object, name: str) -> list:
    """Feedback to append, as a list (a single item, a tensor or a string is refused)."""
    if not isinstance(items, (list, tuple)):
        raise InputDataError(f"{name}: expected a list, got {type(items).__name__}")
    return list(items)


def _labels(labels: object, default: list[str]) -> Sequence[str]:
    """The appended constraints' labels: ``labels`` (a list of strings) or, when it is ``None`` or empty, ``default``."""
    if labels is None:
        return default
    if not isinstance(labels, (list, tuple)) or not all(isinstance(x, str) for x in labels):
        raise InputDataError(f"labels: expected a list of strings, got {type(labels).__name__}")
    return labels or default


class RobustAuditor(nn.Module):
    """Robust audit of ``J^pi1 - J^pi2`` whose feedback grows during training.

    Args:
        space: the reward space (its bounds and features become buffers).
        d_pi1, d_pi2: ``(H, S, A)`` occupancies of the compared policies.
        demonstrations, trajectory_comparisons, policy_comparisons: initial feedback.
        config: PDSM settings for :meth:`refresh` (adaptive schedule; default
            ``PDSMConfig()``).
        certify: certify the bounds at every refresh (:attr:`certificate`); the losses are then the
            certified ones (``max(x - m_lower, M_upper - x)``).
        certify_tol: the certified-gap target of the refreshes, in units of ``H`` (``tolerance_unit()``).
        slater_method: how a Slater point is computed when one is needed (``"auto"``, ``"lp"``,
            ``"pdsm"``, ``"pdhg"``; see :func:`~robrel_torch.auditing.slater_point.slater_point`).
    """

    def __init__(
        self,
        space: RewardSpace,
        d_pi1: Tensor,
        d_pi2: Tensor,
        *,
        demonstrations: Sequence[Demonstration] = (),
        trajectory_comparisons: TrajectoryComparisons | Sequence = (),
        policy_comparisons: Sequence[PolicyComparison] = (),
        config: PDSMConfig | None = None,
        certify: bool = False,
        certify_tol: float = CERTIFY_TOL,
        slater_method: str = "auto",
    ) -> None:
        super().__init__()
        if not isinstance(space, RewardSpace):
            raise InputDataError(f"RobustAuditor: space must be a RewardSpace, got {type(space).__name__}")
        space.require_box("RobustAuditor")
        if config is not None and not isinstance(config, PDSMConfig):
            raise InputDataError(f"RobustAuditor: config must be a PDSMConfig, got {type(config).__name__}")
        self.config = config or PDSMConfig()
        check_choice(slater_method, "slater_method", SLATER_POINT_METHODS)
        check_flag(certify, "certify")
        if not (is_real(certify_tol) and math.isfinite(certify_tol) and certify_tol > 0):
            raise InputDataError(f"certify_tol must be a positive number (units of H), got {certify_tol!r}")
        self.certify, self.certify_tol, self.slater_method = certify, float(certify_tol), slater_method
        if self.config.schedule != "adaptive":
            raise InputDataError("RobustAuditor warm-starts the adaptive PDSM schedule; use schedule='adaptive'")
        shape = tuple(space.shape)
        self.shape = shape
        self.register_buffer("d_pi1", check_occupancy(d_pi1, "d_pi1", shape).to(space.device, space.dtype))
        self.register_buffer("d_pi2", check_occupancy(d_pi2, "d_pi2", shape).to(space.device, space.dtype))
        self.register_buffer("lower", space.lower.clone())
        self.register_buffer("upper", space.upper.clone())
        self.register_buffer("features", None if space.features is None else space.features.clone())
        fs = FeasibleSet(space, demonstrations, trajectory_comparisons, policy_comparisons)
        raise_if_unsatisfiable(fs)
        for name in _FS_BUFFERS:
            self.register_buffer(name, getattr(fs.tensors, name).clone())
        self.labels: list[str] = list(fs.labels)
        self._fs: FeasibleSet | None = None  # the set over the current buffers (see feasible_set)
        self._fs_key: tuple = ()
        for name in _STATE_TENSORS:
            self.register_buffer(f"pdsm_{name}", None)
        self.register_buffer("pdsm_counts", torch.zeros(3, dtype=torch.int64))  # n_tc, n_pc, iterations
        self.register_buffer("m_hat", torch.tensor(float("nan"), dtype=space.dtype))
        self.register_buffer("M_hat", torch.tensor(float("nan"), dtype=space.dtype))
        self.register_buffer("reward_min", torch.zeros(space.dim, dtype=space.dtype))
        self.register_buffer("reward_max", torch.zeros(space.dim, dtype=space.dtype))
        for name in ("theta", "slack", "upper"):
            self.register_buffer(f"slater_{name}", None)
        self._results: tuple[BoundResult, BoundResult] | None = None
        self._stale = True
        self.last_iterations = 0
        #: the certificate of the latest refresh (``certify=True``), else ``None``
        self.certificate: Certificate | None = None
        #: how the latest refresh got its Slater point: ``"reused"``, ``"lp"``, ``"pdsm"``... (``None`` before)
        self.slater_source: str | None = None

    # ------------------------------------------------------------------ feasible set from buffers
    @property
    def space(self) -> RewardSpace:
        return RewardSpace(self.shape, self.lower, self.upper, self.features)  # type: ignore[arg-type]

    @property
    def feasible_set(self) -> FeasibleSet:
        """The feasible set over the current buffers.

        Built again only when a buffer was replaced (feedback added, ``.to()``, ``load_state_dict``),
        so the storage chosen for the transitions (``demo_dynamics``) is computed once per feedback.
        """
        key = self._buffer_key()
        if self._fs is None or any(a is not b for a, b in zip(key, self._fs_key)):
            self._fs = FeasibleSet.from_tensors(self.space, self._tensors(), tuple(self.labels))
            self._fs_key = key
        return self._fs

    def _buffer_key(self) -> tuple:
        """The buffers the feasible set is built from (compared by identity: a replaced buffer means a new set)."""
        return tuple(getattr(self, name) for name in _FS_BUFFERS + _SPACE_BUFFERS)

    def _tensors(self) -> ConstraintTensors:
        return ConstraintTensors(**{name: getattr(self, name) for name in _FS_BUFFERS})

    def _append(self, extra: FeasibleSet) -> None:
        """Append ``extra``'s feedback; a constraint of it that no reward satisfies on its own is refused
        (:func:`~robrel_torch.model.unsatisfiable.unsatisfiable_error`) and the auditor is left as it was."""
        raise_if_unsatisfiable(extra)
        merged = self.feasible_set.concat(extra)
        for name in _FS_BUFFERS:
            setattr(self, name, getattr(merged.tensors, name))
        self.labels = list(merged.labels)
        self._fs, self._fs_key = merged, self._buffer_key()
        self._stale = True

    def add_trajectory_comparisons(
        self,
        preferred_states: Tensor | TrajectoryComparisons,
        preferred_actions: Tensor | None = None,
        rejected_states: Tensor | None = None,
        rejected_actions: Tensor | None = None,
        t: Tensor | float = 0.0,
        labels: Sequence[str] | None = None,
    ) -> None:
        """Append comparisons ``G(rejected) - G(preferred) <= t``: index tensors ``(m, H)`` or a batch object."""
        if isinstance(preferred_states, TrajectoryComparisons):
            tc = preferred_states
        else:
            preferred_states = as_tensor(preferred_states, "preferred_states")
            m = preferred_states.shape[0] if preferred_states.dim() else 0
            tt = as_tensor(t, "t", torch.float64)
            tc = TrajectoryComparisons(preferred_states, preferred_actions, rejected_states, rejected_actions,
                                       tt.expand(m) if tt.dim() == 0 else tt)
        n0 = self.tc_t.shape[0]
        lab = _labels(labels, [feedback_label("trajectory_comparison", n0 + i) for i in range(len(tc))])
        self._append(FeasibleSet(self.space, (), tc, (), labels=lab))

    def add_policy_comparisons(self, comparisons: Sequence[PolicyComparison], labels: Sequence[str] | None = None) -> None:
        n0 = self.pc_t.shape[0]
        comparisons = _listed(comparisons, "policy comparisons")
        lab = _labels(labels, [feedback_label("policy_comparison", n0 + i) for i in range(len(comparisons))])
        self._append(FeasibleSet(self.space, (), (), comparisons, labels=lab))

    def add_demonstrations(self, demonstrations: Sequence[Demonstration], labels: Sequence[str] | None = None) -> None:
        n0 = self.demo_t.shape[0]
        demonstrations = _listed(demonstrations, "demonstrations")
        lab = _labels(labels, [feedback_label("demonstration", n0 + i) for i in range(len(demonstrations))])
        self._append(FeasibleSet(self.space, demonstrations, (), (), labels=lab))

    # ------------------------------------------------------------------ solving
    def _state(self) -> PDSMState | None:
        if self.pdsm_theta is None:
            return None
        n_tc, n_pc, its = (int(v) for v in self.pdsm_counts)
        return PDSMState(**{n: getattr(self, f"pdsm_{n}") for n in _STATE_TENSORS}, n_tc=n_tc, n_pc=n_pc,
                         iterations=its)

    def refresh(self, iterations: int | None = None, *, warm: bool = True) -> tuple[Tensor, Tensor]:
        """Continue PDSM from the previous state (``warm=False``: cold start); returns ``(m_hat, M_hat)``.

        With ``certify=True`` the solve stops on the certified gap and :attr:`certificate` is updated.
        """
        check_flag(warm, "warm")
        cfg = self.config if iterations is None else replace(self.config, iterations=check_int(iterations, "iterations"))
        fs = self.feasible_set
        c = self.d_pi1 - self.d_pi2
        state = self._state() if warm else None
        if self.certify:
            point = self._slater_point(fs)
            bounds = CertifiedBounds(fs, c, point)
            rule = CertifiedGapRule(bounds, self.certify_tol * fs.space.tolerance_unit())
            (lo, hi), state = pdsm_solve(fs, c, certified_config("pdsm", cfg), state=state, callback=rule)
            self.certificate = certify_bounds(fs, c, lo, hi, point, bounds)
        else:
            (lo, hi), state = pdsm_solve(fs, c, cfg, state=state)
        for name in _STATE_TENSORS:
            setattr(self, f"pdsm_{name}", getattr(state, name))
        self.pdsm_counts = torch.tensor([state.n_tc, state.n_pc, state.iterations], dtype=torch.int64,
                                        device=self.pdsm_counts.device)
        m, M, r_min, r_max, _ = certified_estimates(lo, hi, self.certificate if self.certify else None)
        self.m_hat, self.M_hat = m.to(lo.value.dtype).detach().clone(), M.to(hi.value.dtype).detach().clone()
        self.reward_min, self.reward_max = r_min.detach().clone(), r_max.detach().clone()
        self._results = (lo, hi)
        self._stale = False
        self.last_iterations = int(lo.iterations or 0)
        return self.m_hat, self.M_hat

    @property
    def slater(self) -> SlaterPoint | None:
        """The kept Slater point (as last verified), or ``None`` before the first certified refresh."""
        if self.slater_theta is None:
            return None
        exact = torch.zeros_like(self.slater_slack, dtype=torch.bool)
        return SlaterPoint(self.slater_theta, self.slater_slack, self.slater_upper, exact, "kept")

    def _slater_point(self, fs: FeasibleSet) -> SlaterPoint:
        """The kept Slater point re-verified on ``fs`` (a new one where it no longer serves), kept in the buffers."""
        point = slater_point(fs, self.slater_method, previous=self.slater)
        self.slater_theta, self.slater_slack = point.theta.detach().clone(), point.slack.detach().clone()
        self.slater_upper = point.upper.detach().clone()
        self.slater_source = point.method
        return point

    def bounds(self) -> tuple[Tensor, Tensor]:
        """``(m_hat, M_hat)``; solves first if the bounds were never computed or the feedback changed."""
        if self._stale or torch.isnan(self.m_hat):
            self.refresh()
        return self.m_hat, self.M_hat

    def forward(self, x: Tensor) -> Tensor:
        """Worst-case loss ``max(x - m_hat, M_hat - x)`` of estimates ``x (*q)``, differentiable in ``x``
        (``certify=True``: the certified ``max(x - m_lower, M_upper - x)``)."""
        m, M = self.bounds()
        if self.certify and self.certificate is not None:
            m, M = self.certificate.m_lower.to(m.dtype), self.certificate.M_upper.to(M.dtype)
        return worst_case_loss(x, m, M)

    def penalty(self, theta: Tensor) -> Tensor:
        """``sum_i relu(g_i(theta))`` over the feedback constraints, for ``theta (*E, k)`` -> ``(*E,)``."""
        vals = self.feasible_set.values(theta)
        return torch.relu(vals).sum(-1)

    def contains(self, theta: Tensor, tol: float = 1e-6) -> bool:
        return bool(self.feasible_set.contains(theta, tol))

    def implied_estimate(self, theta: Tensor) -> Tensor:
        """``x = <d^pi1 - d^pi2, r(theta)>``, differentiable in ``theta (*E, k)``."""
        space = self.feasible_set.space
        return (space.reward(space.read_theta(theta)) * (self.d_pi1 - self.d_pi2)).sum((-3, -2, -1))

    def report(self, x: Tensor | Sequence[float] | None = None) -> AuditReport:
        """An :class:`~robrel_torch.auditing.audit_report.AuditReport` of the latest bounds, with the
        worst-case losses of estimates ``x (q,)`` (no feasibility check: the auditor's PDSM state is its own)."""
        self.bounds()
        if self._results is None:  # after load_state_dict: solve again from the loaded warm state
            self.refresh()
        lo, hi = self._results  # type: ignore[misc]
        est = read_estimates(x)
        return report_from_bounds(lo, hi, estimates=est, seconds=lo.seconds,
                                  certificate=self.certificate if self.certify else None)

    # ------------------------------------------------------------------ active queries
    def rank_queries(self, pool: QueryPool, *, warm_start: bool = False) -> QueryRanking:
        """Rank candidate queries (trajectory pairs, or policy comparisons) by worst-case information gain for
        ``J^pi1 - J^pi2`` (:func:`~robrel_torch.auditing.active_queries.rank_queries`, PDSM), from the latest
        bounds (no solve of the current feedback); ``warm_start``: the answers' batch starts from this auditor's
        PDSM state."""
        self.bounds()
        if self._results is None:  # after load_state_dict: solve again from the loaded warm state
            self.refresh()
        return rank_queries(self.feasible_set, self.d_pi1 - self.d_pi2, pool, method="pdsm", config=self.config,
                            current=self._results, state=self._state(), warm_start=warm_start)

    def suggest_queries(self, pool: QueryPool, k: int = 1, *, warm_start: bool = False) -> Tensor:
        """The indices ``(min(k, n),)`` of the ``k`` candidates of ``pool`` with the largest worst-case
        information gain (:meth:`rank_queries`)."""
        return self.rank_queries(pool, warm_start=warm_start).top(k)

    # ------------------------------------------------------------------ state_dict with growing buffers
    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):  # type: ignore[override]
        for name in list(self._buffers):
            key = prefix + name
            if key in state_dict:
                self._buffers[name] = torch.empty_like(state_dict[key])
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)
        if prefix + "demo_sign" in missing_keys:  # a checkpoint before bad demonstrations: every one an expert
            self.demo_sign = torch.ones_like(self.demo_t)
            missing_keys.remove(prefix + "demo_sign")
        for name in _FS_BUFFERS:  # a block the checkpoint predates (no key) stays empty
            if prefix + name in missing_keys and getattr(self, name).shape[0] == 0:
                missing_keys.remove(prefix + name)
        self._stale, self._results, self._fs = True, None, None
        self.certificate = None
        counts = self._tensors().counts()
        if len(self.labels) != sum(counts):
            self.labels = list(default_labels(counts))
