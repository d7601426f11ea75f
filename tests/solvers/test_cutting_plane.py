"""Constraint generation against independent references: the exact LP (HiGHS on every row) for a box;
for an L2 ball, a closed-form enumeration of active sets (k <= 3) and Clarabel on every row at once."""

import itertools
import math

import numpy as np
import pytest
import torch

from robrel_torch import ConvergenceWarning
from robrel_torch.errors import InfeasibleFeedbackError, InputDataError
from robrel_torch.model.feasible_set import FeasibleSet
from robrel_torch.model.feedback import LinearFeedback
from robrel_torch.model.rewards import RewardSpace
from robrel_torch.solvers.cutting_plane import CuttingPlaneConfig, cutting_plane_bounds, slater_slack
from robrel_torch.solvers.lp import lp_bounds
from robrel_torch.solvers.lp import slater_slack as lp_slack
from robrel_torch.solvers.result import Status
from robrel_torch.solvers.table import choose_method, solve_bounds

clarabel = pytest.importorskip("clarabel")


def _problem(seed: int, n: int, k: int, margin: float = 0.0):
    """Preference-like rows: feature differences labelled by a hidden theta, thresholds -margin."""
    g = torch.Generator().manual_seed(seed)
    theta = torch.rand(k, generator=g, dtype=torch.float64) * 2 - 1
    d = torch.randn(n, k, generator=g, dtype=torch.float64)
    sign = torch.sign(d @ theta)
    G = -sign.unsqueeze(-1) * d  # <phi_rej - phi_chosen, theta> <= -margin
    t = torch.full((n,), -margin, dtype=torch.float64)
    c = torch.randn(k, generator=g, dtype=torch.float64)
    return G, t, c, theta


def _fs(G, t, space):
    return FeasibleSet(space, linear_feedback=LinearFeedback(G, t))


def _c(c):
    return c.reshape(1, 1, -1)


@pytest.mark.parametrize("seed,n,k,margin", [(0, 50, 5, 0.0), (1, 500, 20, 0.0), (2, 300, 10, 0.05),
                                             (3, 40, 20, 0.1), (4, 1, 3, 0.0)])
def test_box_bounds_equal_the_exact_lp(seed, n, k, margin):
    G, t, c, _ = _problem(seed, n, k, margin)
    fs = _fs(G, t, RewardSpace.parameters(k, lower=-1.0, upper=1.0))
    cfg = CuttingPlaneConfig(rows_per_round=17)  # several rounds even on small problems
    lo, hi = cutting_plane_bounds(fs, _c(c), cfg)
    ref_lo, ref_hi = lp_bounds(fs, _c(c))
    scale = float(ref_hi.value - ref_lo.value)
    # HiGHS and the interior point both meet 1e-9 feasibility/optimality: 1e-7 of the width is loose
    assert abs(float(lo.value) - float(ref_lo.value)) <= 1e-7 * (1 + scale)
    assert abs(float(hi.value) - float(ref_hi.value)) <= 1e-7 * (1 + scale)
    assert lo.status == Status.OPTIMAL and lo.method == "cutting-plane"
    assert float(lo.max_violation) <= 1e-8 and float(hi.max_violation) <= 1e-8
    # the weak-duality bounds hold and are tight
    assert float(lo.dual_bound) <= float(ref_lo.value) + 1e-9 and float(hi.dual_bound) >= float(ref_hi.value) - 1e-9
    assert abs(float(lo.dual_bound) - float(ref_lo.value)) <= 1e-6 * (1 + scale)


def _ball_brute_force(G: np.ndarray, t: np.ndarray, c: np.ndarray, R: float) -> float:
    """min <c, x> over {G x <= t, ||x|| <= R} by enumerating active sets (closed forms; small n, k)."""
    n, k = G.shape
    best = math.inf

    def feasible(x):
        return np.linalg.norm(x) <= R + 1e-9 and (n == 0 or (G @ x - t).max() <= 1e-9)

    for size in range(0, min(n, k) + 1):
        for S in itertools.combinations(range(n), size):
            GS, tS = G[list(S)], t[list(S)]
            if size == k:  # a vertex of the polyhedron
                if abs(np.linalg.det(GS)) < 1e-12:
                    continue
                x = np.linalg.solve(GS, tS)
                if feasible(x):
                    best = min(best, float(c @ x))
                continue
            # the ball active on the affine set G_S x = t_S: a sphere of radius rho around x0
            if size:
                x0 = np.linalg.lstsq(GS, tS, rcond=None)[0]
                if np.abs(GS @ x0 - tS).max() > 1e-9:
                    continue
                _, sv, vt = np.linalg.svd(GS)
                N = vt[int((sv > 1e-12).sum()):].T
            else:
                x0, N = np.zeros(k), np.eye(k)
            rho2 = R * R - float(x0 @ x0)
            cn = N.T @ c
            if rho2 < 0 or np.linalg.norm(cn) < 1e-12:
                continue
            x = x0 - math.sqrt(rho2) * N @ cn / np.linalg.norm(cn)
            if feasible(x):
                best = min(best, float(c @ x))
    return best


@pytest.mark.parametrize("seed,n,k,margin", [(0, 4, 2, 0.0), (1, 6, 3, 0.0), (2, 5, 3, 0.2), (3, 6, 2, 0.3),
                                             (4, 0, 3, 0.0)])
def test_ball_bounds_equal_the_closed_form_enumeration(seed, n, k, margin):
    G, t, c, theta = _problem(seed, n, k, margin)
    R = 1.5
    fs = _fs(G, t, RewardSpace.parameters(k, radius=R))
    lo, hi = cutting_plane_bounds(fs, _c(c), CuttingPlaneConfig(rows_per_round=1))
    m = _ball_brute_force(G.numpy(), t.numpy(), c.numpy(), R)
    M = -_ball_brute_force(G.numpy(), t.numpy(), -c.numpy(), R)
    # Clarabel's interior point meets 1e-10 gaps; the enumeration is exact to rounding
    assert abs(float(lo.value) - m) <= 1e-7 and abs(float(hi.value) - M) <= 1e-7
    assert float(torch.linalg.vector_norm(lo.theta)) <= R + 1e-7
    assert float(lo.dual_bound) <= m + 1e-7 and float(hi.dual_bound) >= M - 1e-7
    if n == 0:  # no feedback: the closed form -R ||c||, R ||c||
        assert m == pytest.approx(-R * float(c.norm()), abs=1e-9)


def _clarabel_all_rows(G: np.ndarray, t: np.ndarray, c: np.ndarray, R: float) -> float:
    """The second-order cone program with every row at once (an independent formulation of the bound)."""
    import scipy.sparse as sp

    n, k = G.shape
    A = sp.vstack([sp.csc_matrix(G), sp.csc_matrix((1, k)), -sp.identity(k)]).tocsc()
    b = np.concatenate([t, [R], np.zeros(k)])
    st = clarabel.DefaultSettings()
    st.verbose = False
    sol = clarabel.DefaultSolver(sp.csc_matrix((k, k)), c, A, b,
                                 [clarabel.NonnegativeConeT(n), clarabel.SecondOrderConeT(k + 1)], st).solve()
    assert "Solved" in str(sol.status)
    return float(sol.obj_val)


@pytest.mark.parametrize("seed,n,k,margin", [(5, 500, 20, 0.0), (6, 200, 12, 0.05)])
def test_ball_bounds_equal_a_conic_solve_of_every_row(seed, n, k, margin):
    G, t, c, _ = _problem(seed, n, k, margin)
    R = 2.0
    fs = _fs(G, t, RewardSpace.parameters(k, radius=R))
    lo, hi = cutting_plane_bounds(fs, _c(c), CuttingPlaneConfig(rows_per_round=25))
    m = _clarabel_all_rows(G.numpy(), t.numpy(), c.numpy(), R)
    M = -_clarabel_all_rows(G.numpy(), t.numpy(), -c.numpy(), R)
    assert abs(float(lo.value) - m) <= 1e-6 * (1 + M - m) and abs(float(hi.value) - M) <= 1e-6 * (1 + M - m)


def test_slater_slack_equals_the_lp_and_finds_empty_sets():
    G, t, c, _ = _problem(7, 200, 8, 0.02)
    for rows, thr in ((G, t), (torch.cat([G, -G[:3]]), torch.cat([t, t[:3]]))):  # the second is empty
        fs = _fs(rows, thr, RewardSpace.parameters(8))
        ours, ref = slater_slack(fs), lp_slack(fs)
        assert ours.xi == pytest.approx(ref.xi, abs=1e-8)
    assert ours.xi < 0
    with pytest.raises(InfeasibleFeedbackError):
        cutting_plane_bounds(fs, _c(c))


def test_slater_slack_over_a_ball_equals_the_conic_reference():
    import scipy.sparse as sp

    G, t, _, _ = _problem(8, 60, 4, 0.1)
    R = 1.0
    ours = slater_slack(_fs(G, t, RewardSpace.parameters(4, radius=R)))
    # max xi s.t. G x + xi <= t, xi <= 1, ||x|| <= R over (x, xi), every row at once
    n, k = G.shape
    A = sp.vstack([sp.csc_matrix(np.hstack([G.numpy(), np.ones((n, 1))])), sp.csc_matrix(np.eye(1, k + 1, k)),
                   sp.csc_matrix((1, k + 1)), sp.hstack([-sp.identity(k), sp.csc_matrix((k, 1))])]).tocsc()
    b = np.concatenate([t.numpy(), [1.0, R], np.zeros(k)])
    st = clarabel.DefaultSettings()
    st.verbose = False
    q = np.zeros(k + 1)
    q[k] = -1
    sol = clarabel.DefaultSolver(sp.csc_matrix((k + 1, k + 1)), q, A, b,
                                 [clarabel.NonnegativeConeT(n + 1), clarabel.SecondOrderConeT(k + 1)], st).solve()
    assert ours.xi == pytest.approx(sol.x[k], abs=1e-7)


def test_a_batch_equals_its_elements_solved_alone():
    space = RewardSpace.parameters(6)
    sets = [_fs(*_problem(s, n, 6)[:2], space) for s, n in ((10, 30), (11, 80), (12, 5))]
    c = _problem(13, 1, 6)[2]
    lo, hi = cutting_plane_bounds(FeasibleSet.stack(sets), _c(c))
    for b, fs in enumerate(sets):
        l1, h1 = cutting_plane_bounds(fs, _c(c))
        assert float(lo.value[b]) == pytest.approx(float(l1.value), abs=1e-9)
        assert float(hi.value[b]) == pytest.approx(float(h1.value), abs=1e-9)
    assert lo.multipliers.shape == (3, 80)


def test_choose_method_and_refusals():
    G, t, c, _ = _problem(14, 30, 5)
    ball = _fs(G, t, RewardSpace.parameters(5, radius=1.0))
    assert choose_method(ball) == "cutting-plane"
    assert choose_method(_fs(G, t, RewardSpace.parameters(5))) == "lp"
    for method in ("lp", "pdhg"):
        with pytest.raises(InputDataError, match="L2 ball"):
            solve_bounds(ball, _c(c), method=method)
    lo, hi = solve_bounds(ball, _c(c), method="auto")
    assert lo.method == "cutting-plane" and float(lo.value) <= float(hi.value)


def test_pdsm_takes_a_ball_too():
    G, t, c, _ = _problem(15, 40, 4, 0.0)
    fs = _fs(G, t, RewardSpace.parameters(4, radius=1.0))
    ref = cutting_plane_bounds(fs, _c(c))
    got = solve_bounds(fs, _c(c), method="pdsm")
    width = float(ref[1].value - ref[0].value)
    # PDSM stops at tol * H = 2e-3 on violation and gap
    for r, g in zip(ref, got):
        assert abs(float(g.value) - float(r.value)) <= 1e-2 * (1 + width)
        assert float(torch.linalg.vector_norm(g.theta)) <= 1.0 + 1e-9
    assert float(got[0].dual_bound) <= float(ref[0].value) + 1e-9


def test_a_callback_stops_the_loop():
    G, t, c, _ = _problem(16, 300, 10)
    fs = _fs(G, t, RewardSpace.parameters(10))
    seen = []
    lo, _ = cutting_plane_bounds(fs, _c(c), CuttingPlaneConfig(rows_per_round=5),
                                 callback=lambda p: seen.append(p.iteration) or True)
    assert lo.status == Status.STOPPED and lo.iterations == 1 and seen


def test_config_rejects_bad_values():
    with pytest.raises(InputDataError):
        CuttingPlaneConfig(rows_per_round=0)
    with pytest.raises(InputDataError):
        CuttingPlaneConfig(tol=-1.0)


@pytest.mark.parametrize("short_by", [0.5, 1e-4])
def test_a_master_stopped_short_is_not_called_optimal(monkeypatch, short_by):
    """A master problem that stops before its optimum returns a reward every row may accept, but not the minimal
    one: the loop ended "optimal" with that value (a float32 set's box bound was 0.016 above ``m`` so).  Now the
    value must meet its weak-duality bound (``EXACT_GAP``, 1e-7 relative) to be optimal; the bound stays valid either
    way.  ``short_by``: the fraction of the way from the master's optimum to a feasible reward where it stops (1e-4:
    about 1e-4 above ``m``, below what a looser rule of 1e-3 would still call exact)."""
    import robrel_torch.solvers.cutting_plane as cp
    from robrel_torch.solvers.master_problems import MasterSolution, solve_master

    G, t, c, _ = _problem(6, 200, 12, 0.05)
    fs = _fs(G, t, RewardSpace.parameters(12, lower=-1.0, upper=1.0))
    exact, far = lp_bounds(fs, _c(c))
    feasible = far.theta.reshape(-1)  # every row holds there (the maximum's reward)

    def short(*args):  # part of the way from the master's optimum to a feasible reward, "not converged"
        sol = solve_master(*args)
        return MasterSolution(sol.x + short_by * (feasible - sol.x), sol.z, "max_iterations", sol.iterations)

    monkeypatch.setattr(cp, "solve_master", short)
    with pytest.warns(ConvergenceWarning, match="cutting-plane: the min bound of 1 of 1 problem"):
        (lo,) = cutting_plane_bounds(fs, _c(c), senses=("min",))
    assert float(lo.max_violation) <= CuttingPlaneConfig().tol  # every row holds ...
    assert float(lo.value) > float(exact.value) + short_by * 1e-2  # ... at a reward that is not the minimum
    assert lo.status == Status.MAX_ITERATIONS
    assert float(lo.dual_bound) <= float(exact.value) + 1e-9


def test_a_float32_set_gets_float64_master_problems():
    """A float32 set's master problems are solved in float64 (``dense_lp``): in float32 they could not reach their
    tolerance, and on some sets the normal matrix overflowed and ``torch.linalg.lstsq`` failed with an internal
    assertion (``random_problem(4, 3, 2, seed=8411, ...)``, tabular, 12 trajectory comparisons)."""
    from robrel_torch.auditing.pipeline import audit
    from robrel_torch.testing import random_problem

    for seed, (S, A, H), tc in [(8411, (4, 3, 2), 12), (816519, (2, 3, 5), 29), (39634, (8, 2, 3), 31)]:
        pr = random_problem(S, A, H, seed=seed, demonstrations=0, trajectory_comparisons=tc, policy_comparisons=0,
                            slack=0.5, features=None)
        exact = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method="lp")
        f32 = pr.feasible_set.to(dtype=torch.float32)
        got = audit(f32, pr.d_pi1.float(), pr.d_pi2.float(), method="cutting-plane")
        assert got.min_result.status == "optimal" and got.max_result.status == "optimal"
        # the float32 rounding of the data and of the value
        assert abs(float(got.m) - float(exact.m)) <= 1e-5 and abs(float(got.M) - float(exact.M)) <= 1e-5
