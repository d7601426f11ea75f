"""The theorem's counts (independent re-derivation) and the Slater-slack estimate."""

import math

import pytest
import torch
from scipy.optimize import linprog

from robrel_torch.errors import InputDataError
from robrel_torch.model.feasible_set import FeasibleSet
from robrel_torch.model.feedback import PolicyComparison
from robrel_torch.model.rewards import RewardSpace
from robrel_torch.finite_sample.sample_complexity import OMITTED_CONSTANTS, estimate_slater_slack, sample_complexity
from robrel_torch.finite_sample.synthetic_problem import synthetic_problem


def test_counts_formulas():
    H, S, A, eps, delta, xi = 4, 5, 3, 0.5, 0.05, 0.2
    sc = sample_complexity(epsilon=eps, delta=delta, xi=xi, shape=(H, S, A), n_demonstrations=2,
                           n_trajectory_comparisons=3, n_policy_comparisons=1)
    e = xi * eps / (10 * H)
    n = S * A * H ** 3 / e ** 2 * math.log((1 + 2 + 2) / delta)
    assert sc.epsilon_est == pytest.approx(e)
    assert sc.n_application == math.ceil(n) == sc.n_demonstration == sc.n_policy_comparison
    # the same as the theorem's form 100 S A H^5 / (eps^2 xi^2) log(.)
    assert sc.n_application == pytest.approx(100 * S * A * H ** 5 / (eps ** 2 * xi ** 2) * math.log(5 / delta), rel=1e-9)
    assert sc.n_exploration == math.ceil(S * A * H ** 3 / e ** 2 * (S + math.log(5 / delta)))
    m = 6
    s = 4 * H / xi + math.sqrt((4 * H / xi) ** 2 + S * A * H / 4)
    assert sc.radius == pytest.approx(s)
    assert sc.step_size == pytest.approx(eps / (16 * H * (1 + s * math.sqrt(m)) ** 2))
    K = H ** 2.5 / (xi * eps ** 2) * (math.sqrt(S * A) + math.sqrt(H) / xi) * (1 + math.sqrt(H * m * (H / xi ** 2 + S * A))) ** 2
    assert sc.iterations == math.ceil(K)
    text = str(sc)
    assert "N_D,i" in text and "O~" in text and sc.omitted_constants == OMITTED_CONSTANTS


def test_counts_without_demonstrations_or_comparisons():
    sc = sample_complexity(epsilon=1.0, delta=0.1, xi=0.5, shape=(3, 2, 2))
    assert sc.n_exploration == 0 and sc.n_demonstration == 0 and sc.n_policy_comparison == 0 and sc.n_application > 0


@pytest.mark.parametrize("kw, match", [
    (dict(epsilon=0.0), r"epsilon must lie in \(0, 2H\]"),
    (dict(epsilon=7.0), r"epsilon must lie in \(0, 2H\] = \(0, 6\]"),
    (dict(delta=1.0), r"delta must lie in \(0, 1\)"),
    (dict(delta=0.0), r"delta must lie in \(0, 1\)"),
    (dict(xi=0.0), r"xi \(Slater slack\) must be a positive finite number"),
])
def test_bad_ranges(kw, match):
    args = dict(epsilon=1.0, delta=0.1, xi=0.5, shape=(3, 2, 2)) | kw
    with pytest.raises(InputDataError, match=match):
        sample_complexity(**args)


def test_slack_of_synthetic_problem_at_least_margin():
    prob = synthetic_problem(seed=0, margin=0.3)
    xi = estimate_slater_slack(prob.exact_feasible_set())
    assert xi.xi >= 0.3 - 1e-9
    vals = prob.exact_feasible_set().values(xi.theta)
    assert float(vals.max()) <= -xi.xi + 1e-7


def test_slack_against_direct_lp():
    # one policy comparison in a 1-stage problem: max xi s.t. <c, r> - t <= -xi, r in [0,1]^X
    g = torch.Generator().manual_seed(0)
    space = RewardSpace.tabular(1, 3, 2)
    p = torch.rand(1, 3, 2, generator=g, dtype=torch.float64); p /= p.sum()
    q = torch.rand(1, 3, 2, generator=g, dtype=torch.float64); q /= q.sum()
    fs = FeasibleSet(space, policy_comparisons=[PolicyComparison(p, q, -0.05)])
    c = (q - p).reshape(-1).numpy()
    # variables (r, xi): maximise xi s.t. c.r + xi <= t
    res = linprog([0] * 6 + [-1], A_ub=[list(c) + [1]], b_ub=[-0.05], bounds=[(0, 1)] * 6 + [(None, 1.0)])
    assert estimate_slater_slack(fs).xi == pytest.approx(res.x[-1], abs=1e-8)


@pytest.mark.parametrize("epsilon, xi", [(1e-300, 1e-300), (1e-200, 0.5), (1.0, 1e300)])
def test_counts_beyond_float_range_are_refused(epsilon, xi):
    """The counts grow like ``1 / (epsilon xi)^2``: for ``epsilon = 1e-200`` they overflowed into a
    ``ZeroDivisionError`` (``eps_est ** 2`` underflows to 0), and ``xi = 1e300`` into an ``OverflowError`` from
    ``xi ** 2``.  Either is now an ``InputDataError`` saying why; counts of 1e32 that a float still holds are
    computed (next test)."""
    with pytest.raises(InputDataError, match="beyond float64's range"):
        sample_complexity(epsilon=epsilon, delta=1e-300, xi=xi, shape=(3, 2, 2), n_demonstrations=1)


def test_huge_but_finite_counts_are_exact_integers():
    sc = sample_complexity(epsilon=1e-5, delta=1e-300, xi=1e-5, shape=(3, 2, 2), n_demonstrations=1)
    assert isinstance(sc.iterations, int) and sc.iterations > 10 ** 32
    assert sc.n_application == math.ceil(2 * 2 * 27 / (1e-5 * 1e-5 / 30) ** 2 * math.log(3 / 1e-300))
