"""Sample and iteration counts of the Rob-ReL theorem, and an estimate of the Slater slack ``xi``.

The theorem (section 5, "Theoretical Analysis") says that with probability ``1 - delta``
Rob-ReL is ``epsilon``-accurate given, for ``epsilon_EST = xi epsilon / (10 H)`` (proof of the
theorem, Lemma "Concentration"),

- ``n^1, n^2, n_D,i, n^1_PC,i, n^2_PC,i <= O~( S A H^3 / epsilon_EST^2 * log((m_PC + m_D + 2) / delta) )``
  trajectories per dataset (= ``100 S A H^5 / (epsilon^2 xi^2) log(...)``);
- ``N_D,i <= O~( S A H^3 / epsilon_EST^2 * (S + log((m_PC + m_D + 2) / delta)) )`` RF-Express
  episodes per demonstration environment, and ``N = N_TC,i = N_PC,i = 0``;
- ``K <= O( H^{5/2} / (xi epsilon^2) (sqrt(SA) + sqrt(H)/xi) (1 + sqrt(H m (H/xi^2 + SA)))^2 )``
  PDSM iterations, ``m = m_D + m_TC + m_PC``, with ``s = 4H/xi + sqrt((4H/xi)^2 + SAH/4)``
  and ``alpha = epsilon / (16 H (1 + s sqrt(m))^2)``
  (:func:`~robrel_torch.solvers.pdsm.theorem_parameters`).

**Omitted constants.** The ``O~`` hides an unspecified absolute constant and
poly-logarithmic factors (of ``S, A, H, 1/epsilon, 1/xi``); the ``O`` of ``K`` an unspecified
absolute constant.  The numbers below are these expressions with every hidden constant set
to 1: orders of magnitude, not guarantees.  Only the factor ``100 = 10^2`` coming from
``epsilon_EST = xi epsilon / (10 H)`` is explicit in the proof and is kept.

``xi`` is unknown in practice: :func:`estimate_slater_slack` computes the largest margin
with which some reward of the box satisfies every constraint of a (true or estimated)
feasible set, by the exact LP of :func:`~robrel_torch.solvers.lp.slater_slack`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import InputDataError
from ..model.scalar_input import check_int, check_real, check_shape
from ..model.tensor_input import is_real
from .exploration import check_delta
from ..model.feasible_set import FeasibleSet
from ..solvers.lp import SlackResult, slater_slack
from ..solvers.pdsm import theorem_parameters

__all__ = ["OMITTED_CONSTANTS", "SampleComplexity", "sample_complexity", "estimate_slater_slack"]

OMITTED_CONSTANTS = (
    "the O~ of the sample counts hides an unspecified absolute constant and poly-log factors in "
    "S, A, H, 1/epsilon, 1/xi; the O of K an unspecified absolute constant; all are set to 1 here "
    "(orders of magnitude, not guarantees); the factor 100 from epsilon_EST = xi*epsilon/(10H) is kept"
)


@dataclass(frozen=True)
class SampleComplexity:
    """The theorem's counts (hidden constants set to 1, see :data:`OMITTED_CONSTANTS`).

    Attributes:
        epsilon, delta, xi: the inputs.
        shape: ``(H, S, A)``.
        n_demonstrations, n_trajectory_comparisons, n_policy_comparisons: ``m_D, m_TC, m_PC``.
        epsilon_est: ``xi epsilon / (10 H)``, the estimation accuracy the proof needs.
        n_application: trajectories in each of ``D^1, D^2``.
        n_demonstration: trajectories in each ``D_D,i`` (0 without demonstrations).
        n_policy_comparison: trajectories in each ``D^1_PC,i``, ``D^2_PC,i`` (0 without policy comparisons).
        n_exploration: RF-Express episodes ``N_D,i`` per demonstration environment (0 without demonstrations).
        iterations: PDSM iterations ``K``.
        radius, step_size: the theorem's ``s`` and ``alpha``.
        omitted_constants: what the numbers leave out.
    """

    epsilon: float
    delta: float
    xi: float
    shape: tuple[int, int, int]
    n_demonstrations: int
    n_trajectory_comparisons: int
    n_policy_comparisons: int
    epsilon_est: float
    n_application: int
    n_demonstration: int
    n_policy_comparison: int
    n_exploration: int
    iterations: int
    radius: float
    step_size: float
    omitted_constants: str = OMITTED_CONSTANTS

    @property
    def total_trajectories(self) -> int:
        """All batch trajectories plus all RF-Express episodes."""
        return (2 * self.n_application + self.n_demonstrations * (self.n_demonstration + self.n_exploration)
                + 2 * self.n_policy_comparisons * self.n_policy_comparison)

    def summary(self) -> str:
        H, S, A = self.shape
        lines = [
            f"Rob-ReL sample sizes for epsilon={self.epsilon:g}, delta={self.delta:g}, xi={self.xi:g}, "
            f"(H, S, A)=({H}, {S}, {A}), m_D={self.n_demonstrations}, m_TC={self.n_trajectory_comparisons}, "
            f"m_PC={self.n_policy_comparisons}",
            f"  epsilon_EST = xi*epsilon/(10H)            {self.epsilon_est:.4g}",
            f"  n^1, n^2 (each)                           {self.n_application:.4g}",
            f"  n_D,i (each demonstration dataset)        {self.n_demonstration:.4g}",
            f"  n^1_PC,i, n^2_PC,i (each)                 {self.n_policy_comparison:.4g}",
            f"  N_D,i (RF-Express episodes, each)         {self.n_exploration:.4g}",
            "  N, N_TC,i, N_PC,i                         0",
            f"  K (PDSM iterations)                       {self.iterations:.4g}",
            f"  s (dual radius), alpha (step size)        {self.radius:.4g}, {self.step_size:.4g}",
            f"  note: {self.omitted_constants}",
        ]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


def sample_complexity(
    *,
    epsilon: float,
    delta: float,
    xi: float,
    shape: tuple[int, int, int],
    n_demonstrations: int = 0,
    n_trajectory_comparisons: int = 0,
    n_policy_comparisons: int = 0,
) -> SampleComplexity:
    """The theorem's sample and iteration counts; ``print(...)`` the result for a table.

    Args:
        epsilon: accuracy, in ``(0, 2H]``.
        delta: failure probability, in ``(0, 1)``.
        xi: Slater slack, ``> 0`` (see :func:`estimate_slater_slack`).
        shape: ``(H, S, A)``.
        n_demonstrations, n_trajectory_comparisons, n_policy_comparisons: ``m_D, m_TC, m_PC >= 0``.

    Raises:
        InputDataError: a parameter outside its range.
    """
    H, S, A = check_shape(shape)
    if not (is_real(epsilon) and math.isfinite(epsilon) and 0 < epsilon <= 2 * H):
        raise InputDataError(f"epsilon must lie in (0, 2H] = (0, {2 * H}], got {epsilon!r}")
    eps = float(epsilon)
    dlt = check_delta(delta)
    x = check_real(xi, "xi (Slater slack)")
    mD, mT, mP = (check_int(v, name, low=0) for v, name in (
        (n_demonstrations, "n_demonstrations"), (n_trajectory_comparisons, "n_trajectory_comparisons"),
        (n_policy_comparisons, "n_policy_comparisons")))
    eps_est = x * eps / (10 * H)
    log_term = math.log((mP + mD + 2) / dlt)
    m = mD + mT + mP
    try:
        base = S * A * H ** 3 / eps_est ** 2
        n_float, N_float = base * log_term, base * (S + log_term)
        tp = theorem_parameters(eps, x, (H, S, A), m)
        finite = all(math.isfinite(v) for v in (n_float, N_float, tp.iterations, tp.radius))
    except (OverflowError, ZeroDivisionError):
        finite = False
    if not finite:
        raise InputDataError(f"sample_complexity: the theorem's counts for epsilon={eps:g}, xi={x:g} are beyond "
                             "float64's range (about 1e308): epsilon * xi is too small (the counts exceed any "
                             "budget) or xi too large (xi**2 overflows; a slack above H says no more)")
    n, N = math.ceil(n_float), math.ceil(N_float)
    return SampleComplexity(
        epsilon=eps, delta=dlt, xi=x, shape=(H, S, A),
        n_demonstrations=mD, n_trajectory_comparisons=mT, n_policy_comparisons=mP,
        epsilon_est=eps_est,
        n_application=n,
        n_demonstration=n if mD else 0,
        n_policy_comparison=n if mP else 0,
        n_exploration=N if mD else 0,
        iterations=math.ceil(tp.iterations),
        radius=tp.radius,
        step_size=tp.step_size,
    )


def estimate_slater_slack(feasible_set: FeasibleSet, *, cap: float | None = None) -> SlackResult:
    """The largest ``xi`` (at most ``cap``, default ``H``) such that some reward of the box has ``g_i <= -xi`` for all i.

    An exact LP (:func:`robrel_torch.solvers.lp.slater_slack`).  On an estimated feasible set it
    estimates the true ``xi`` up to the estimation error of the constraints.  ``xi <= 0``
    means Slater's condition fails (``< 0``: the set is empty).
    """
    if not isinstance(feasible_set, FeasibleSet):
        raise InputDataError(f"estimate_slater_slack: expected a FeasibleSet, got {type(feasible_set).__name__}")
    if feasible_set.batch_shape != ():
        raise InputDataError("estimate_slater_slack: takes a single feasible set (index a batch first)")
    return slater_slack(feasible_set, cap=check_real(cap, "cap", optional=True))
