"""On thin feasible sets the first-order answers can miss ``0.01·H``, but only outward.

A reward the stopping rule accepts may violate a constraint by up to ``feasibility_tol · unit``; where the
multipliers are large (a thin set: thresholds at the true reward's values, or a set thin in the objective's
direction) that buys a value below ``m`` (above ``M``) by several times ``0.01·H``.  The other side is bounded by
weak duality: the returned value is within ``tol · unit`` of the solver's dual bound, which is a valid bound on
the exact one, so ``m_hat <= m + tol · unit`` and ``M_hat >= M - tol · unit``.  The reported interval is then
never narrower than the exact one by more than ``tol · unit`` a side, and the worst-case loss of an estimate never
understated by more; these sets are where the other side fails, found by random search against the LP.
"""

import pytest

from robrel_torch.auditing.pipeline import audit, worst_case_loss
from robrel_torch.solvers.pdhg import PDHGConfig
from robrel_torch.solvers.pdsm import PDSMConfig
from robrel_torch.testing import random_problem

#: ``(S, A, H, seed, demonstrations, trajectory comparisons, policy comparisons, slack, features)``: six sets with
#: slack 0 (6 of the first 19 drawn), four with slack 0.05 or 0.1 (4 of 4,000 random small sets).
THIN = [
    (6, 2, 3, 29, 1, 7, 0, 0.0, None), (5, 2, 4, 1081, 2, 12, 1, 0.0, None), (5, 3, 2, 7419, 1, 6, 2, 0.0, None),
    (6, 2, 3, 5582, 2, 5, 1, 0.0, None), (8, 2, 4, 7926, 1, 2, 0, 0.0, None), (8, 3, 3, 912, 1, 16, 1, 0.0, None),
    (6, 3, 2, 879962, 2, 22, 2, 0.05, None), (7, 4, 3, 491529, 2, 16, 3, 0.05, None),
    (7, 2, 2, 733907, 2, 1, 0, 0.05, None), (6, 2, 6, 897992, 2, 17, 2, 0.1, 8),
]
GAP_TOL = {"pdsm": PDSMConfig().tol, "pdhg": PDHGConfig().tol}


def _problem(S, A, H, seed, demonstrations, trajectory_comparisons, policy_comparisons, slack, features):
    return random_problem(S, A, H, seed=seed, demonstrations=demonstrations, trajectory_comparisons=trajectory_comparisons,
                          policy_comparisons=policy_comparisons, slack=slack, features=features)


@pytest.mark.filterwarnings("ignore::robrel_torch.SlaterWarning")  # slack 0: no strictly feasible reward, as built
@pytest.mark.parametrize("method", ["pdsm", "pdhg"])
def test_first_order_intervals_are_never_too_narrow_beyond_the_gap_tolerance(method):
    outward = []
    for case in THIN:
        pr = _problem(*case)
        fs = pr.feasible_set
        unit = fs.space.tolerance_unit()
        exact = audit(fs, pr.d_pi1, pr.d_pi2, method="lp")
        got = audit(fs, pr.d_pi1, pr.d_pi2, method=method)
        assert got.min_result.status == "converged" and got.max_result.status == "converged", case
        m, M, m_hat, M_hat = float(exact.m), float(exact.M), float(got.m), float(got.M)
        slack = GAP_TOL[method] * unit + 1e-9  # the stopping rule's gap; 1e-9 for the LP's own tolerance
        assert m_hat <= m + slack and M_hat >= M - slack, case
        for x in (m, 0.5 * (m + M), M):  # so the worst-case loss is understated by at most that much
            assert float(worst_case_loss(x, m_hat, M_hat)) >= float(worst_case_loss(x, m, M)) - slack, case
        outward.append(max(m - m_hat, M_hat - M) / unit)
    # the sets are thin: on some of them the answer is outside [m, M] by more than the 0.01·H the rule aims at
    assert max(outward) > 0.01
