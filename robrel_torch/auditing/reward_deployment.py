"""Deploying a reward (the paper's appendix C): the Chebyshev centre of the feasible set under the L-infinity loss.

When the application is to output a reward (``X_g`` = the rewards), the robust choice is the
Chebyshev centre of the feasible set ``R`` for the loss, the uninformativeness is its Chebyshev
radius, and the diameter is what an arbitrary feasible reward may cost in the worst case.  For
``L(theta, theta') = ||theta - theta'||_inf`` over the ``k`` reward parameters (every
``(h, s, a)`` for tabular rewards: the paper's ``L_inf``; the feature weights ``theta`` for
linear rewards) everything follows from the per-coordinate ranges:

- ``lower_i = min theta_i`` and ``upper_i = max theta_i`` over ``R``: ``2 k`` bound problems,
  solved as one batch (``k`` copies of the feasible set stacked, the objectives the unit
  vectors: :func:`coordinate_objectives`);
- the worst-case loss of any ``theta``: ``max_{theta' in R} ||theta - theta'||_inf =
  max_i max(theta_i - lower_i, upper_i - theta_i)`` (the two maxima commute and each coordinate's
  extremes are attained in ``R``): :func:`linf_worst_case_loss`;
- the centre ``(lower + upper) / 2`` minimises it coordinate by coordinate, so the radius is
  ``max_i (upper_i - lower_i) / 2`` and the diameter ``max_i (upper_i - lower_i)``, twice the radius.

The centre need not lie in ``R``: for the paper's tetrahedron ``conv{(1,1,1), (-1,1,1), (1,-1,1),
(1,1,-1)}`` it is ``0``, outside (``docs/applications.md``).  With ``certify=True`` the
worst-case losses use the certified outer bounds (a provable upper bound on the true loss).

Other losses of the appendix: ``L_2`` and ``L_TR`` (the worst trajectory's return error) are not
implemented: the paper gives no method for them, and their worst-case loss of a given reward is
the maximum of a convex function over ``R`` (a distance, or a sum over stages of per-stage maxima),
which no fixed number of bound problems yields (it is NP-hard for polytopes in general).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Sequence

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.scalar_input import is_choice
from ..model.feasible_set import FeasibleSet
from ..model.rewards import RewardSpace
from ..model.tensor_input import as_real_tensor, as_tensor
from ..solvers.pdhg import PDHGConfig
from ..solvers.pdsm import PDSMConfig
from ..solvers.result import BoundResult, ProgressCallback
from ..solvers.table import METHODS, SolverConfig, choose_method, solve_bounds
from .certificate import Certificate, certify_bounds
from .feasibility import Feasibility, check_feasibility, reward_membership
from .slater_point import SlaterPoint
from .pipeline import check_audit_arguments, reward_parameters

__all__ = ["LOSSES", "RewardDeployment", "DeployedReward", "deploy_reward", "coordinate_objectives",
           "linf_worst_case_loss", "RANK_TOLERANCE",
           "DEPLOYMENT_PDSM_TOL", "DEPLOYMENT_PDHG_FEASIBILITY_TOL", "deployment_config"]

#: The losses :func:`deploy_reward` implements (``loss=`` and the bundle's ``[application] loss``).
LOSSES = ("linf",)
#: Largest entry of ``Phi^T C - I`` accepted for the coordinate objectives of feature rewards (computed in float64:
#: in a float32 space's own dtype the rounding alone, about 3e-7, had refused every feature set).
RANK_TOLERANCE = 1e-8

#: PDSM's stopping tolerance (units of ``H``) for the ``2 k`` coordinate bounds when no config is given.  Its
#: stopping rule bounds the returned reward's violation and duality gap, not a bound's error, and a unit objective
#: in a tight feature set magnifies a small violation: at the solver's default ``tol = 2e-3`` 6 to 7 of 18 tight
#: problems ended past ``0.01 H`` (up to ``0.024 H``), at ``5e-4`` none (``benchmarks/bench_deployment_accuracy.py``).
DEPLOYMENT_PDSM_TOL = 5e-4

#: PDHG's feasibility tolerance (units of ``H``) for the coordinate bounds when no config is given: at its default
#: ``2e-3`` 4 of 6 tight feature problems ended past ``0.01 H`` (up to ``0.024 H``), at ``5e-4`` none (worst
#: ``0.0071 H``), and tabular ones took 1.0-1.2x the iterations (``bench_deployment_accuracy.py --pdhg``).
DEPLOYMENT_PDHG_FEASIBILITY_TOL = 5e-4


def linf_worst_case_loss(theta: Tensor, lower: Tensor, upper: Tensor) -> Tensor:
    """``max_i max(theta_i - lower_i, upper_i - theta_i)``: ``theta (..., k)`` against ranges ``(..., k)``
    (broadcast) -> ``(...)``."""
    parts = [as_real_tensor(v, f"linf_worst_case_loss: {n}") for n, v in
             (("theta", theta), ("lower", lower), ("upper", upper))]
    try:
        shape = torch.broadcast_shapes(*(t.shape for t in parts))
    except RuntimeError:
        shape = None
    if not shape or shape[-1] == 0:
        raise InputDataError("linf_worst_case_loss: theta, lower and upper must broadcast to (..., k), k >= 1, got shapes "
                             + ", ".join(str(tuple(t.shape)) for t in parts))
    theta, lower, upper = parts
    return torch.maximum(theta - lower, upper - theta).amax(-1)


@dataclass(frozen=True, eq=False)
class DeployedReward:
    """An audited reward; tensors have the feasible set's batch shape ``(*batch,)``.

    Attributes:
        theta: ``(*batch, k)`` its parameters.
        worst_case_loss: ``(*batch,)`` float64, ``max_i max(theta_i - lower_i, upper_i - theta_i)``
            (certified outer bounds under ``certify=True``).
        in_feasible_set: ``(*batch,)`` bool (box and every constraint, to ``FEASIBILITY_TOLERANCE``).
        max_violation: ``(*batch,)`` its largest constraint violation.
    """

    theta: Tensor
    worst_case_loss: Tensor
    in_feasible_set: Tensor
    max_violation: Tensor


@dataclass(frozen=True, eq=False)
class RewardDeployment:
    """Result of :func:`deploy_reward`; float64 tensors with the feasible set's batch shape ``(*batch,)`` in front.

    Attributes:
        loss: ``"linf"``.
        center: ``(*batch, k)`` the Chebyshev centre, ``(lower + upper) / 2``.
        radius: ``(*batch,)`` its worst-case loss, the uninformativeness: ``max_i (upper_i - lower_i) / 2``.
        diameter: ``(*batch,)`` ``max_i (upper_i - lower_i)``.
        lower, upper: ``(*batch, k)`` the min and max of each ``theta_i`` over the feasible set.
        center_in_feasible_set: ``(*batch,)`` bool.
        lower_result, upper_result: the solver results of the ``B * k`` problems (element
            ``b * k + i`` is coordinate ``i`` of batch element ``b``).
        reward_estimates: the audited rewards, in order.
        method: the solver that ran.
        max_violation: ``(*batch,)`` the largest violation of the ``2 k`` solver rewards.
        seconds: wall-clock time of the batched solve.
        certificate: ``certify=True``: certified intervals, each field ``(*batch, k)``
            (``m_lower <= lower <= m_upper``, ``M_lower <= upper <= M_upper``), else ``None``.
        slater_slack: ``(*batch,)`` when computed, else ``None``.
        relaxation: ``(n,)`` the thresholds' increases of a relaxed empty set, else ``None``.
    """

    loss: str
    center: Tensor
    radius: Tensor
    diameter: Tensor
    lower: Tensor
    upper: Tensor
    center_in_feasible_set: Tensor
    lower_result: BoundResult
    upper_result: BoundResult
    reward_estimates: tuple[DeployedReward, ...]
    method: str
    max_violation: Tensor
    seconds: float
    certificate: Certificate | None = None
    slater_slack: Tensor | None = None
    relaxation: Tensor | None = None

    def _ranges(self) -> tuple[Tensor, Tensor]:
        if self.certificate is None:
            return self.lower, self.upper
        return self.certificate.m_lower, self.certificate.M_upper

    def worst_case_loss(self, theta: Tensor) -> Tensor:
        """Worst-case ``L_inf`` loss of rewards ``theta (*q, k)`` (one for every batch element) -> ``(*q, *batch)``;
        with a certificate the certified upper bound (outer ranges)."""
        lower, upper = self._ranges()
        theta = as_tensor(theta, "theta", dtype=lower.dtype, device=lower.device)
        if theta.dim() == 0 or theta.shape[-1] != lower.shape[-1]:
            raise InputDataError(f"theta: expected shape (*q, {lower.shape[-1]}), got {tuple(theta.shape)}")
        nb = lower.dim() - 1
        theta = theta.reshape(*theta.shape[:-1], *([1] * nb), theta.shape[-1])
        return linf_worst_case_loss(theta, lower, upper)

    @property
    def certified_radius(self) -> Tensor | None:
        """``(*batch,)`` a provable upper bound on the radius (``None`` without a certificate)."""
        if self.certificate is None:
            return None
        return (self.certificate.M_upper - self.certificate.m_lower).amax(-1) / 2


def coordinate_objectives(space: RewardSpace) -> Tensor:
    """``(k, H, S, A)`` objectives ``c_i`` with ``<c_i, r(theta)> = theta_i``, i.e. ``Phi^T c_i = e_i``.

    Tabular rewards: the unit vectors.  Feature rewards: the columns of ``pinv(Phi^T)``, exact when the
    features are linearly independent; otherwise some ``theta_i`` is not determined by the reward and
    cannot be an objective of the bound solvers (an :class:`InputDataError`).
    """
    if not isinstance(space, RewardSpace):
        raise InputDataError(f"coordinate_objectives: space must be a RewardSpace, got {type(space).__name__}")
    H, S, A = space.shape
    k = space.dim
    eye = torch.eye(k, dtype=space.dtype, device=space.device)
    if space.features is None:
        return eye.reshape(k, H, S, A)
    phi = space.features.reshape(H * S * A, k).to(torch.float64)  # float64 whatever the space's dtype
    C = torch.linalg.pinv(phi.T)  # (X, k)
    err = (phi.T @ C - eye.to(torch.float64)).abs().amax(0)  # per coordinate
    if bool((err > RANK_TOLERANCE).any()):
        rank = int(torch.linalg.matrix_rank(phi))
        i = int((err > RANK_TOLERANCE).nonzero()[0])
        what = f"linearly dependent (rank {rank})" if rank < k else \
            f"nearly linearly dependent (condition number {float(torch.linalg.cond(phi)):.3g})"
        raise InputDataError(f"reward deployment: the {k} features are {what}: the weight "
                             f"theta[{i}] is not determined by the reward, so its range cannot be solved for; "
                             "use linearly independent features")
    return C.T.reshape(k, H, S, A).to(space.dtype).contiguous()


def _coordinate_problems(fs: FeasibleSet, coords: Tensor) -> tuple[FeasibleSet, Tensor]:
    """The ``B * k`` stacked problems: element ``b * k + i`` is batch element ``b`` with objective ``coords[i]``."""
    k = coords.shape[0]
    elements = [fs] if fs.batch_shape == () else [fs[b] for b in range(fs.batch_shape[0])]
    stacked = FeasibleSet.stack([e for e in elements for _ in range(k)])
    c = coords.unsqueeze(0).expand(len(elements), *coords.shape).reshape(len(elements) * k, *coords.shape[1:])
    return stacked, c.contiguous()


def _replicated(feas: Feasibility, k: int) -> SlaterPoint | None:
    """The feasibility step's Slater point, repeated for the ``k`` copies of each element (``None`` without one)."""
    point = feas.slater
    if point is None:
        return None
    single = len(feas.feasible_set.batch_shape) == 0

    def rep(x: Tensor) -> Tensor:
        return x.unsqueeze(0).expand(k, *x.shape).contiguous() if single else x.repeat_interleave(k, dim=0)

    return replace(point, theta=rep(point.theta), slack=rep(point.slack), upper=rep(point.upper), exact=rep(point.exact))


def _reshaped_certificate(cert: Certificate, batch: tuple[int, ...], k: int) -> Certificate:
    def rs(x: Tensor | None) -> Tensor | None:
        return None if x is None else x.reshape(*batch, k, *x.shape[1:])

    return replace(cert, m_lower=rs(cert.m_lower), m_upper=rs(cert.m_upper), M_lower=rs(cert.M_lower),
                   M_upper=rs(cert.M_upper), gap=rs(cert.gap), theta_min=rs(cert.theta_min),
                   theta_max=rs(cert.theta_max))


def deployment_config(method: str, config: SolverConfig | None) -> SolverConfig | None:
    """The config the coordinate bounds run with: without a ``config``, ``PDSMConfig(tol=DEPLOYMENT_PDSM_TOL)``
    for PDSM and ``PDHGConfig(feasibility_tol=DEPLOYMENT_PDHG_FEASIBILITY_TOL)`` for PDHG; else ``config`` itself
    (a given config keeps its own tolerances).  The exact LP and cutting planes need none."""
    if config is None and method == "pdsm":
        return PDSMConfig(tol=DEPLOYMENT_PDSM_TOL)
    if config is None and method == "pdhg":
        return PDHGConfig(feasibility_tol=DEPLOYMENT_PDHG_FEASIBILITY_TOL)
    return config


def deploy_reward(
    feasible_set: FeasibleSet,
    *,
    loss: str = "linf",
    rewards: Sequence[Tensor] = (),
    method: str = "auto",
    config: SolverConfig | None = None,
    device: torch.device | str | None = None,
    callback: ProgressCallback | None = None,
    certify: bool = False,
    feasibility: str = "auto",
    names: Sequence[str] | None = None,
) -> RewardDeployment:
    """The Chebyshev centre, radius and diameter of ``feasible_set`` under ``loss``, and the worst-case
    losses of the given ``rewards``.

    Args:
        feasible_set: single, or a batch ``(B,)`` (each element gets its own centre).
        loss: ``"linf"`` (the only one implemented; see the module docstring for ``L_2`` and ``L_TR``).
        rewards: rewards to audit, each theta ``(k,)`` or a tabular ``(H, S, A)`` reward, or one per batch
            element ``(B, k)`` / ``(B, H, S, A)``.
        method, config, device, callback, feasibility, names: as for
            :func:`~robrel_torch.auditing.pipeline.audit`; the method is chosen for ``feasible_set``
            (``"auto"``), then runs the ``2 k`` bound problems of each element as one batch.
        certify: certified ranges (:class:`~robrel_torch.auditing.certificate.Certificate`, per
            coordinate); the rewards' worst-case losses then use the outer bounds.
        Without a ``config`` PDSM runs with ``tol =`` :data:`DEPLOYMENT_PDSM_TOL` and PDHG with
        ``feasibility_tol =`` :data:`DEPLOYMENT_PDHG_FEASIBILITY_TOL` (:func:`deployment_config`: the coordinate
        bounds need a tighter stopping rule than an audit's objective to stay within ``0.01 H`` of the exact
        ranges).

    Raises:
        InfeasibleFeedbackError: the feasible set is empty.
        InputDataError: an unknown loss or method, malformed rewards, linearly dependent features.
    """
    check_audit_arguments(feasible_set, rewards, certify, names, config=config)
    fs = feasible_set if device is None else feasible_set.to(device)
    if not is_choice(loss, LOSSES):
        raise InputDataError(f"loss must be one of {LOSSES}, got {loss!r} (L2 and the trajectory loss L_TR are not "
                             "implemented: the paper gives no method for their Chebyshev centre)")
    if not is_choice(method, METHODS):
        raise InputDataError(f"method must be one of {METHODS}, got {method!r}")
    thetas = [reward_parameters(fs, rew, i) for i, rew in enumerate(rewards)]
    coords = coordinate_objectives(fs.space)
    feas = check_feasibility(fs, feasibility, certify=certify, names=names)
    fs = feas.feasible_set
    stacked, c = _coordinate_problems(fs, coords)
    run = choose_method(fs, config) if method == "auto" else method
    config = deployment_config(run, config)
    t0 = time.perf_counter()
    lo, hi = solve_bounds(stacked, c, method=run, config=config, callback=callback)
    seconds = time.perf_counter() - t0
    batch, k = fs.batch_shape, fs.space.dim
    certificate = None
    if certify:
        cert = certify_bounds(stacked, c, lo, hi, _replicated(feas, k))
        certificate = _reshaped_certificate(cert, batch, k)
    return _deployment(fs, lo, hi, thetas, seconds, certificate, feas)


def _deployment(fs: FeasibleSet, lo: BoundResult, hi: BoundResult, thetas: Sequence[Tensor], seconds: float,
                certificate: Certificate | None, feas: Feasibility) -> RewardDeployment:
    """Assemble the :class:`RewardDeployment` from the ``B * k`` bounds."""
    batch, k = fs.batch_shape, fs.space.dim
    lower = lo.value.to(torch.float64).reshape(*batch, k)
    upper = hi.value.to(torch.float64).reshape(*batch, k)
    if certificate is not None:  # each coordinate's bounds moved into their certified intervals (Certificate.clamp)
        lower, upper = certificate.clamp(lower, "min")[0], certificate.clamp(upper, "max")[0]
    width = (upper - lower).amax(-1)
    center = (lower + upper) / 2
    _, _, center_inside = reward_membership(fs, center.to(fs.space.dtype))
    ranges = (lower, upper) if certificate is None else (certificate.m_lower, certificate.M_upper)
    audited = []
    for theta in thetas:
        _, violation, inside = reward_membership(fs, theta)
        loss = linf_worst_case_loss(theta.to(torch.float64), *ranges)
        audited.append(DeployedReward(theta=theta, worst_case_loss=loss, in_feasible_set=inside,
                                      max_violation=violation))
    violation = torch.maximum(lo.max_violation, hi.max_violation).to(torch.float64).reshape(*batch, k).amax(-1)
    return RewardDeployment(
        loss="linf", center=center, radius=width / 2, diameter=width, lower=lower, upper=upper,
        center_in_feasible_set=center_inside, lower_result=lo, upper_result=hi, reward_estimates=tuple(audited),
        method=lo.method, max_violation=violation, seconds=seconds, certificate=certificate,
        slater_slack=feas.slack, relaxation=feas.relaxation)
