"""auditing/line_search.py: feasible_mix against a brute-force grid of beta on the exact constraint values; bracket's
linear-row beta against the closed form on a purely linear set; holds against the exact values and the box; the
Slater point that fails gives ok=False.

The first test was moved here from tests/auditing/test_certificate.py (it is about this module alone)."""

import torch

from robrel_torch import FeasibleSet
from robrel_torch.auditing.line_search import bracket, feasible_mix, holds
from robrel_torch.auditing.slater_point import slater_point
from robrel_torch.model.feedback import LinearFeedback
from robrel_torch.model.rewards import RewardSpace
from robrel_torch.solvers.slack_problem import exact_values
from robrel_torch.testing import random_problem


def test_the_line_search_moves_no_further_than_needed():
    """beta against a brute-force grid of 2001 points on the exact constraint values: feasible, and no more than one
    grid step (plus the rounding margin) past the smallest feasible grid point; never past the fixed mixing weight
    v / (v + xi) of the uniform slack."""
    pr = random_problem(5, 3, 4, seed=2, demonstrations=2, trajectory_comparisons=6, policy_comparisons=2)
    fs = pr.feasible_set
    point = slater_point(fs, "lp")
    g_s = exact_values(fs, point.theta)
    gen = torch.Generator().manual_seed(0)
    theta = fs.space.project(point.theta + 0.6 * torch.randn(8, fs.space.dim, generator=gen, dtype=torch.float64))
    mixed, beta, ok = feasible_mix(fs, theta, point.theta, g_s)
    assert bool(ok.all()) and bool((exact_values(fs, mixed).amax(-1) <= 0).all())
    grid = torch.linspace(0, 1, 2001, dtype=torch.float64)
    along = theta.unsqueeze(0) + grid.view(-1, 1, 1) * (point.theta - theta).unsqueeze(0)  # (2001, 8, k)
    feasible = exact_values(fs, along).amax(-1) <= 0
    first = grid[feasible.to(torch.int64).argmax(0)]
    v = exact_values(fs, theta).amax(-1).clamp_min(0)
    assert bool((beta <= first + 1e-9).all()) and bool((beta >= first - 1 / 2000 - 1e-9).all())
    assert bool((beta <= v / (v + float(point.slack)) + 1e-9).all())
    assert bool((beta > 0).any()) and bool((beta[v == 0] == 0).all())


def _linear_set():
    # theta in [0, 1]^2, rows theta_1 + theta_2 <= 1 and theta_1 - theta_2 <= 0.5
    space = RewardSpace.linear(torch.rand(1, 2, 2, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0)))
    rows = torch.tensor([[1.0, 1.0], [1.0, -1.0]], dtype=torch.float64)
    return FeasibleSet(space, linear_feedback=LinearFeedback(rows, torch.tensor([1.0, 0.5], dtype=torch.float64))), rows


def test_bracket_on_linear_rows_is_the_closed_form_crossing():
    fs, rows = _linear_set()
    theta_s = torch.tensor([0.2, 0.3], dtype=torch.float64)  # g_s = (-0.5, -0.6)
    g_s = exact_values(fs, theta_s)
    theta = torch.tensor([[1.0, 0.9], [0.9, 0.1], [0.1, 0.1], [1.3, -0.2]], dtype=torch.float64)
    proj, lo, hi = bracket(fs, theta, g_s)
    assert torch.equal(proj[3], torch.tensor([1.0, 0.0], dtype=torch.float64))  # projected onto the box first
    # by hand: beta_i = g_i / (g_i - g_s,i) for the violated rows, the largest; 0 when none is violated
    t = torch.tensor([1.0, 0.5], dtype=torch.float64)
    g = proj @ rows.T - t
    beta = torch.where(g > 0, g / (g - g_s), torch.zeros_like(g)).amax(-1)
    assert torch.allclose(lo, beta, atol=1e-15) and torch.equal(hi, lo)  # no demonstrations: hi = lo
    assert float(lo[2]) == 0.0
    mixed, b, ok = feasible_mix(fs, theta, theta_s, g_s)
    assert bool(ok.all()) and bool(holds(fs, mixed).all())
    # beta* itself plus the rounding margin (1e-10 relative and absolute)
    assert torch.allclose(b, torch.where(beta > 0, beta * (1 + 1e-10) + 1e-10, beta), atol=1e-15)


def test_holds_checks_the_exact_values_and_the_box():
    fs, rows = _linear_set()
    pts = torch.tensor([[0.5, 0.5], [0.6, 0.5], [1.1, 0.0], [0.2, 0.2]], dtype=torch.float64)
    by_hand = [True, False, False, True]  # on the first row; over it; outside the box (theta_1 > 1); inside
    assert holds(fs, pts).tolist() == by_hand


def test_an_infeasible_slater_point_gives_not_ok():
    fs, _ = _linear_set()
    bad_s = torch.tensor([1.0, 1.0], dtype=torch.float64)  # violates theta_1 + theta_2 <= 1
    g_s = exact_values(fs, bad_s)
    theta = torch.tensor([[1.0, 0.9]], dtype=torch.float64)
    _, _, ok = feasible_mix(fs, theta, bad_s, g_s)
    assert ok.tolist() == [False]
