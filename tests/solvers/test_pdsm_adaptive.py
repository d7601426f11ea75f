"""solvers/pdsm_adaptive.py: the dual projection (variational inequality of a Euclidean projection), the exact
violation, and adaptive_schedule itself (called directly) against the exact LP (scipy HiGHS): values within
tol * H, valid weak-duality bounds, a warm start after appending a comparison, and a report that stops it."""

import math

import pytest
import torch

from robrel_torch.model.feedback import TrajectoryComparisons
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.solvers.pdsm import PDSMConfig
import robrel_torch.solvers.linear_part as linear_part
from robrel_torch.io import read_bundle
from robrel_torch.io.generated_bundle import write_many_audits
from robrel_torch.model.feasible_set import FeasibleSet
from robrel_torch.solvers.pdsm_adaptive import (_Iterate, _setup, adaptive_schedule, project_dual, project_dual_,
                                               violation)
from robrel_torch.solvers.result import HistoryRecorder, Status
from robrel_torch.solvers.shared import check_objective
from robrel_torch.testing import random_problem


def test_project_dual_is_the_euclidean_projection():
    g = torch.Generator().manual_seed(0)
    z = 3 * torch.randn(50, 4, generator=g, dtype=torch.float64)
    p = project_dual(z, 2.0)
    assert bool((p >= 0).all()) and bool((p.norm(dim=-1) <= 2.0 + 1e-12).all())
    # the projection onto a convex set: <z - p, w - p> <= 0 for every w of the set (random points of it here)
    w = torch.rand(200, 4, generator=g, dtype=torch.float64)
    w = w * (2.0 * torch.rand(200, 1, generator=g, dtype=torch.float64) / w.norm(dim=-1, keepdim=True))
    vi = torch.einsum("nk,mnk->mn", z - p, w.unsqueeze(1) - p.unsqueeze(0))
    assert float(vi.max()) <= 1e-12
    assert torch.allclose(project_dual(p, 2.0), p, atol=1e-15)  # idempotent


def test_project_dual_keeps_its_input_and_the_in_place_one_overwrites_it():
    z = torch.tensor([[3.0, -1.0, 4.0], [0.1, 0.2, -0.3]], dtype=torch.float64)
    ref = torch.tensor([[0.6, 0.0, 0.8], [0.1, 0.2, 0.0]], dtype=torch.float64)  # radius 1: (3, 0, 4) / 5
    z0 = z.clone()
    assert torch.allclose(project_dual(z, 1.0), ref, atol=1e-15) and torch.equal(z, z0)
    out = project_dual_(z, 1.0)
    assert out is z and torch.allclose(z, ref, atol=1e-15)


def test_project_dual_in_place_skips_only_a_scaling_by_one():
    """The in-place projection skips the ball's scaling when every norm is within the radius: bit for bit the
    scaling by ``radius / max(norm, radius)`` it replaces, also with a row above the radius and a NaN row."""
    def always(z, radius):
        z = z.clamp_min(0)
        return z * (radius / torch.linalg.vector_norm(z, dim=-1, keepdim=True).clamp_min(radius))

    g = torch.Generator().manual_seed(1)
    inside = torch.randn(30, 7, generator=g, dtype=torch.float64)
    above = inside.clone()
    above[3] *= 100.0
    near = inside.abs()
    near[4] *= 6.0 / float(near[4].norm())  # just above the radius
    nan = inside.clone()
    nan[5, 2] = math.nan
    assert float(inside.clamp_min(0).norm(dim=-1).max()) < 5.0
    for z in (inside, above, near, nan, inside.to(torch.float32)):
        got, ref = project_dual_(z.clone(), 5.0), always(z, 5.0)
        assert torch.equal(torch.nan_to_num(got, nan=-1.0), torch.nan_to_num(ref, nan=-1.0))
    assert float(project_dual_(above.clone(), 5.0)[3].norm()) == pytest.approx(5.0, rel=1e-12)


def _assess_by_autograd(pb, th, lm):
    """The weak-duality bound of the cut Lagrangian as the solver computed it before: autograd through the
    linear part's values (an independent route to ``obj_s + J^T lm``)."""
    th_ = th.detach().requires_grad_(True)
    g = pb.part.values(th_, pb.lead)
    lag = (pb.obj_s * th_).sum(-1) + (lm * g).sum(-1)
    (grad,) = torch.autograd.grad(lag.sum(), th_)
    return (lag.detach() + pb.fs.space.min_linear(grad) - (grad * th).sum(-1)) * pb.cscale.squeeze(-1)


@pytest.mark.parametrize("rows", ["dense", "sparse", "gathers"])
@pytest.mark.parametrize("batched", [False, True])
def test_assess_of_stacked_points_equals_each_point_alone(rows, batched, monkeypatch, tmp_path):
    """``assess`` of two point sets stacked (one backward induction for both) gives, per point, what it gives
    each set alone, and the bound equals the autograd route's; the three ways of holding the comparison rows."""
    if rows == "sparse":
        monkeypatch.setattr(linear_part, "SPARSE_BELOW", 1.0)
    if rows == "gathers":
        monkeypatch.setattr(linear_part, "DENSE_LIMIT", 0)
    if batched:  # audits of one bundle: their own comparisons, shared demonstrations
        bundle = read_bundle(write_many_audits(tmp_path / "bundle", 3, seed=0))
        fs, c = FeasibleSet.stack(list(bundle.audits.values())), bundle.c
    else:
        pr = random_problem(4, 2, 3, seed=6, demonstrations=2, trajectory_comparisons=3, policy_comparisons=1)
        fs, c = pr.feasible_set, pr.c
    c_theta = fs.space.pullback(check_objective(fs, c))  # (*batch, k)
    pb = _setup(fs, fs.without_demonstrations(), torch.stack([c_theta, -c_theta]))
    assert (pb.part.sparse is not None) == (rows == "sparse")
    assert (pb.part.dense is None and pb.part.sparse is None) == (rows == "gathers")
    g = torch.Generator().manual_seed(8)
    a, b = (torch.rand(pb.N, pb.k, generator=g, dtype=torch.float64) for _ in range(2))
    pb.add_cuts_at([a, b], only_violated=False)
    la, lb_ = (torch.rand(pb.N, pb.part.C + pb.part.nL, generator=g, dtype=torch.float64) for _ in range(2))
    both = pb.assess(torch.cat([a, b]), torch.cat([la, lb_]))
    for j, (th, lm) in enumerate(((a, la), (b, lb_))):
        alone = pb.assess(th, lm)
        part = slice(j * pb.N, (j + 1) * pb.N)
        for x, y in zip(both[:3], alone[:3]):
            assert torch.allclose(x[part], y, rtol=1e-13, atol=1e-13)
        for x, y in zip(both[3], alone[3]):
            assert torch.equal(x[part], y)
        assert torch.allclose(alone[2], _assess_by_autograd(pb, th, lm), rtol=1e-12, atol=1e-12)
        assert bool((alone[1] > 0).any())  # random points violate something: the comparison is not vacuous


def test_step_sizes_follow_the_primal_weight_and_the_norm():
    """``sigma = eta omega / ||J||``, ``tau = eta / (omega ||J||)``, recomputed when either tensor is replaced."""
    t = torch.zeros(2, 3, dtype=torch.float64)
    st = _Iterate(theta=t, lam=t, omega=torch.tensor([[2.0], [0.5]], dtype=torch.float64),
                  op=torch.tensor([[4.0], [1.0]], dtype=torch.float64), op_vector=t, idle=t, sum_theta=t, sum_lam=t,
                  count=1, anchor_theta=t, anchor_lam=t)
    sigma, tau = st.step_sizes(0.9)
    assert torch.allclose(sigma[:, 0], torch.tensor([0.45, 0.45], dtype=torch.float64))
    assert torch.allclose(tau[:, 0], torch.tensor([0.1125, 1.8], dtype=torch.float64))
    st.omega = torch.tensor([[1.0], [1.0]], dtype=torch.float64)
    sigma, tau = st.step_sizes(0.9)
    assert torch.allclose(sigma[:, 0], torch.tensor([0.225, 0.9], dtype=torch.float64))
    assert torch.allclose(st.step_sizes(0.5)[1][:, 0], torch.tensor([0.125, 0.5], dtype=torch.float64))


def test_violation_is_the_largest_positive_constraint_value():
    pr = random_problem(4, 2, 3, seed=1, demonstrations=1, trajectory_comparisons=3, policy_comparisons=1)
    fs = pr.feasible_set
    th = torch.rand(5, fs.space.dim, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    vals = fs.values(th).detach()
    assert torch.allclose(violation(fs, th), vals.max(-1).values.clamp_min(0), atol=0)
    none = random_problem(4, 2, 3, seed=1, demonstrations=0, trajectory_comparisons=0, policy_comparisons=0)
    assert torch.equal(violation(none.feasible_set, th), torch.zeros(5, dtype=torch.float64))


def _run(fs, c, cfg, state=None, stop_at=None):
    c_theta = fs.space.pullback(c)
    obj = torch.stack([c_theta, -c_theta])  # min <c, r> and min -<c, r>
    calls = []

    def report(it, theta, vio, dual):
        calls.append(it)
        return stop_at is not None and it >= stop_at

    out = adaptive_schedule(fs, fs.without_demonstrations(), obj, c_theta, cfg, report, HistoryRecorder(), state)
    return out, calls


def _check_against_lp(fs, c, out, tol_h):
    theta, _, dual, status, _, _, _ = out
    m, M = float(lp_bound(fs, c, "min").value), float(lp_bound(fs, c, "max").value)
    c_theta = fs.space.pullback(c)
    lo, hi = float(theta[0] @ c_theta), float(theta[1] @ c_theta)
    assert status == Status.CONVERGED
    # the stopping rule: violation and weak-duality gap below tol * H, hence the value within about that of the LP
    assert abs(lo - m) <= 2 * tol_h and abs(hi - M) <= 2 * tol_h
    assert float(dual[0]) <= m + 1e-9 and -float(dual[1]) >= M - 1e-9  # weak duality holds exactly
    assert float(violation(fs, theta).max()) <= tol_h


def test_adaptive_schedule_matches_the_lp_and_warm_starts():
    pr = random_problem(4, 2, 3, seed=3, demonstrations=1, trajectory_comparisons=4, policy_comparisons=1)
    fs, c, H = pr.feasible_set, pr.c, 3
    cfg = PDSMConfig(check_every=32)
    out, calls = _run(fs, c, cfg)
    _check_against_lp(fs, c, out, cfg.tol * H)
    iters, state, per = out[4], out[5], out[6]
    assert calls and calls[-1] == iters and per.shape == (2,) and int(per.max()) == iters
    assert state.iterations == iters and state.theta.shape == (2, fs.space.dim)
    # append one comparison (the target's own trajectories: always satisfiable) and warm start from the state
    tc = TrajectoryComparisons(torch.zeros(1, H, dtype=torch.int64), torch.zeros(1, H, dtype=torch.int64),
                               torch.ones(1, H, dtype=torch.int64), torch.ones(1, H, dtype=torch.int64),
                               torch.tensor([0.5], dtype=torch.float64))
    more = fs.concat(type(fs)(fs.space, trajectory_comparisons=tc))
    warm, _ = _run(more, c, cfg, state)
    _check_against_lp(more, c, warm, cfg.tol * H)
    assert warm[5].iterations == iters + warm[4]  # counts from the cold start


def test_a_report_returning_true_stops_the_schedule():
    pr = random_problem(4, 2, 3, seed=4, demonstrations=1, trajectory_comparisons=3, policy_comparisons=1)
    out, calls = _run(pr.feasible_set, pr.c, PDSMConfig(check_every=8, tol=1e-9), stop_at=16)
    assert out[3] == Status.STOPPED and out[4] == 16 and calls == [8, 16]
    assert all(math.isfinite(float(v)) for v in out[0].reshape(-1))


@pytest.mark.parametrize("K", [5])
def test_budget_exhausted_gives_max_iterations(K):
    pr = random_problem(4, 2, 3, seed=5, demonstrations=1, trajectory_comparisons=3, policy_comparisons=1)
    out, calls = _run(pr.feasible_set, pr.c, PDSMConfig(iterations=K, check_every=100, tol=1e-12))
    assert out[3] == Status.MAX_ITERATIONS and out[4] == K and calls == [K]
    assert out[6].tolist() == [K, K]


def test_the_prune_reads_the_cut_values_the_check_computed(monkeypatch, tmp_path):
    """The check's product also gives the cut values at the candidate and the best point (``_Candidate.slack``);
    at every prune they equal the values computed afresh, also after a freeze compacted the batch and dropped the
    slots no remaining problem uses (this bundle has such a freeze), so the prune decides as on its own product."""
    import robrel_torch.solvers.pdsm_adaptive as pa
    from robrel_torch.solvers.pdsm import pdsm_bounds

    seen = {"checked": 0, "slots_dropped": 0}
    prune, drop_slots = pa._prune_cuts, pa._drop_unused_slots

    def checked_prune(pb, st, best, cand):
        if cand.slack is not None:
            fresh = pb.part.cut_values(torch.stack([cand.theta, best.theta], 1))
            assert cand.slack.shape == fresh.shape
            assert (cand.slack - fresh).abs().max() <= 1e-12
            seen["checked"] += 1
        return prune(pb, st, best, cand)

    def noted_drop(pb, st, best, cand):
        if cand is not None and cand.slack is not None and not bool((pb.part.cut_demo >= 0).any(0).all()):
            seen["slots_dropped"] += 1
        return drop_slots(pb, st, best, cand)

    monkeypatch.setattr(pa, "_prune_cuts", checked_prune)
    monkeypatch.setattr(pa, "_drop_unused_slots", noted_drop)
    bundle = read_bundle(write_many_audits(tmp_path / "bundle", 3, seed=3))
    fs = FeasibleSet.stack(list(bundle.audits.values()))
    lo, hi = pdsm_bounds(fs, bundle.c, PDSMConfig(history=False))
    assert lo.status == Status.CONVERGED and hi.status == Status.CONVERGED
    assert seen["checked"] > 5 and seen["slots_dropped"] > 0
