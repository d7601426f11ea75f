"""Bradley-Terry feedback (model/btl.py): the band's two rows in closed form, ties, the Hoeffding tolerance (closed
form and its coverage by simulation), label bands, and clear errors."""

import math

import pytest
import torch

from robrel_torch import InputDataError, SlaterWarning, Trajectory, TrajectoryComparisons
from robrel_torch.model.btl import (BTLPolicyComparison, BTLTrajectoryComparison, band_labels, btl_offset,
                                    btl_thresholds, btl_trajectory_rows, hoeffding_tolerance, label_band)
from robrel_torch.testing import random_mdp, random_policy


def test_thresholds_in_closed_form():
    q = torch.tensor([0.2, 0.5, 0.9], dtype=torch.float64)
    tau = torch.tensor([0.1, 0.0, 0.3], dtype=torch.float64)
    lo, hi = btl_thresholds(q, 2.0, tau)
    c = 2.0 * torch.log(q / (1 - q))
    torch.testing.assert_close(lo, tau - c, rtol=0, atol=1e-15)
    torch.testing.assert_close(hi, tau + c, rtol=0, atol=1e-15)
    assert float(btl_offset(0.5)) == 0.0  # a tie
    assert band_labels("preferences.csv row 3") == ("preferences.csv row 3 (BTL lower)",
                                                    "preferences.csv row 3 (BTL upper)")


def test_rows_hold_exactly_for_the_btl_reward():
    g = torch.Generator().manual_seed(0)
    r = torch.rand(3, 2, 2, generator=g, dtype=torch.float64)
    w1 = Trajectory(torch.tensor([0, 1, 1]), torch.tensor([1, 0, 1]))
    w2 = Trajectory(torch.tensor([1, 1, 0]), torch.tensor([0, 0, 0]))
    beta = 0.5
    q = float(torch.sigmoid((w1.ret(r) - w2.ret(r)) / beta))
    lo, hi = BTLTrajectoryComparison(w1, w2, q, beta, 0.2).rows()
    # row values G(rej) - G(pref) - t: the band is 0.2 wide on both sides of the BTL difference
    assert float(lo.rejected.ret(r) - lo.preferred.ret(r)) - lo.t == pytest.approx(-0.2, abs=1e-12)
    assert float(hi.rejected.ret(r) - hi.preferred.ret(r)) - hi.t == pytest.approx(-0.2, abs=1e-12)
    mdp = random_mdp(2, 2, 3, generator=g)
    d1, d2 = (mdp.occupancy(random_policy(2, 2, 3, generator=g)) for _ in range(2))
    qp = float(torch.sigmoid(((d1 - d2) * r).sum() / beta))
    plo, phi = BTLPolicyComparison(d1, d2, qp, beta, 0.1).rows()
    assert float((plo.row() * r).sum()) - plo.t == pytest.approx(-0.1, abs=1e-12)
    assert float((phi.row() * r).sum()) - phi.t == pytest.approx(-0.1, abs=1e-12)


def test_equalities_warn_about_slater():
    w = Trajectory(torch.tensor([0, 1]), torch.tensor([1, 0]))
    with pytest.warns(SlaterWarning, match="no reward satisfies them strictly"):
        BTLTrajectoryComparison(w, w, 0.7).rows()
    pairs = TrajectoryComparisons(torch.zeros(3, 2, dtype=torch.long), torch.zeros(3, 2, dtype=torch.long),
                                  torch.ones(3, 2, dtype=torch.long), torch.zeros(3, 2, dtype=torch.long), torch.zeros(3))
    with pytest.warns(SlaterWarning, match="2 BTL comparison"):
        btl_trajectory_rows(pairs, [0.3, 0.5, 0.6], tolerance=torch.tensor([0.0, 0.0, 0.1]))


def test_vectorized_rows_interleave_lower_and_upper():
    pairs = TrajectoryComparisons(torch.tensor([[0, 1]]), torch.tensor([[1, 1]]), torch.tensor([[1, 0]]),
                                  torch.tensor([[0, 0]]), torch.zeros(1), preferred_start=torch.tensor([0]),
                                  rejected_start=torch.tensor([1]), length=torch.tensor([1]))
    rows = btl_trajectory_rows(pairs, [0.8], temperature=1.0, tolerance=0.1)
    c = math.log(4.0)
    assert rows.t.tolist() == pytest.approx([0.1 - c, 0.1 + c])
    assert rows.preferred_states.tolist() == [[0, 1], [1, 0]] and rows.rejected_start.tolist() == [1, 0]
    assert rows.length.tolist() == [1, 1]
    with pytest.raises(InputDataError, match="thresholds t must be 0"):
        btl_trajectory_rows(TrajectoryComparisons(pairs.preferred_states, pairs.preferred_actions,
                                                  pairs.rejected_states, pairs.rejected_actions, torch.ones(1)), [0.8])
    with pytest.raises(InputDataError, match="2 probabilities for 1 pairs"):
        btl_trajectory_rows(pairs, [0.8, 0.7], tolerance=0.1)


def test_hoeffding_tolerance_in_closed_form():
    q, n, conf, beta, clip = 0.7, 100, 0.9, 1.5, 1e-6
    eps = math.sqrt(math.log(2 / 0.1) / (2 * n))
    logit = lambda p: math.log(p / (1 - p))  # noqa: E731
    want = beta * max(logit(q + eps) - logit(q), logit(q) - logit(q - eps))
    assert float(hoeffding_tolerance(q, n, confidence=conf, temperature=beta, clip=clip)) == pytest.approx(want, rel=1e-12)
    # all labels agree: q_hat is clipped, the band reaches the clip on one side
    p, tau = label_band(10, 10, confidence=0.95, clip=1e-3)
    assert float(p) == 1 - 1e-3
    eps = math.sqrt(math.log(2 / 0.05) / 20)
    assert float(tau) == pytest.approx(logit(1 - 1e-3) - logit(1 - eps), rel=1e-12)


def test_hoeffding_band_covers_the_true_difference():
    """Simulated labels: the band |D - beta logit(q_hat)| <= tau holds for the true D in >= confidence of the runs."""
    g = torch.Generator().manual_seed(1)
    beta, n, conf = 1.0, 40, 0.9
    for D in (-1.0, 0.3, 2.0):
        q = torch.sigmoid(torch.tensor(D / beta))
        wins = torch.binomial(torch.full((4000,), float(n)), torch.full((4000,), float(q)), generator=g)
        p, tau = label_band(wins, n, confidence=conf, temperature=beta, clip=1e-4)
        covered = ((D - beta * torch.logit(p)).abs() <= tau + 1e-12).double().mean()
        assert float(covered) >= conf


def test_errors_say_what_to_write():
    w = Trajectory(torch.tensor([0]), torch.tensor([0]))
    with pytest.raises(InputDataError, match="hard comparison: write it without a probability"):
        BTLTrajectoryComparison(w, w, 1.0)
    with pytest.raises(InputDataError, match="strictly between 0 and 1, got 1.5"):
        BTLTrajectoryComparison(w, w, 1.5)
    with pytest.raises(InputDataError, match="temperature must be a positive"):
        BTLTrajectoryComparison(w, w, 0.4, temperature=0.0)
    with pytest.raises(InputDataError, match="tolerance must be a finite number >= 0"):
        BTLTrajectoryComparison(w, w, 0.4, tolerance=-0.1)
    with pytest.raises(InputDataError, match="different lengths"):
        BTLTrajectoryComparison(w, Trajectory(torch.tensor([0, 1]), torch.tensor([0, 1])), 0.4)
    with pytest.raises(InputDataError, match="confidence"):
        hoeffding_tolerance(0.5, 10, confidence=1.0)
    with pytest.raises(InputDataError, match="wins must be integers"):
        label_band(11, 10)
    with pytest.raises(InputDataError, match="probability must be strictly between"):
        btl_thresholds(torch.tensor([0.3, 0.0]))
