"""Per-audit stopping in batched first-order solves (issue 19): each member of a batch is frozen when it meets
the stopping rule and the batch compacted; its results are those it has solved alone.

References: each member solved alone by the same solver, and the exact LP (scipy HiGHS).  Tolerances:
PDSM stops each problem at a gap and violation of ``tol H = 2e-3 H``; its compacted batch keeps every
member's arithmetic (same rows, scalings, steps, cuts), so a member ends at the very check it ends at alone:
equal iteration counts, values equal to 1e-9 (floating-point reductions over zero padding rows), and
``0.01 H`` against the LP (the solver tests' margin).  PDHG stops at a gap of ``tol H = 5e-3 H`` and a
violation of ``2e-3 H``; its batched products round differently from a single solve's (BLAS paths
depend on the batch size), which its restarts amplify, so a member alone and in a batch agree to the
stopping rule's gap, ``2 tol H`` apart at most (each is within ``tol H`` of its own dual bound), and both
within ``tol H + 0.01 H`` of the LP.
"""

import torch
import pytest

from robrel_torch import FeasibleSet
from robrel_torch.io import read_bundle
from robrel_torch.io.generated_bundle import write_many_audits
from robrel_torch.solvers.lp import lp_bounds
from robrel_torch.solvers.pdhg import PDHGConfig, pdhg_bounds
from robrel_torch.solvers.pdsm import pdsm_bounds

H = 4


@pytest.fixture(scope="module")
def audits(tmp_path_factory):
    path = write_many_audits(tmp_path_factory.mktemp("many") / "b", 6, S=5, A=2, H=H, comparisons=(2, 9), seed=3)
    b = read_bundle(path)
    return list(b.audits.values()), b.c


def _progress_log():
    log = []
    return log, lambda p: log.append(p) and None


@pytest.mark.parametrize("solver", ["pdsm", "pdhg"])
def test_each_member_ends_as_it_does_alone_and_near_the_lp(audits, solver):
    sets, c = audits
    solve = pdsm_bounds if solver == "pdsm" else (lambda fs, c, **kw: pdhg_bounds(fs, c, PDHGConfig(), **kw))
    batch = FeasibleSet.stack(sets)
    log, callback = _progress_log()
    lo, hi = solve(batch, c, callback=callback)
    L, U = lp_bounds(batch, c)
    assert lo.status == hi.status == "converged"
    assert lo.member_iterations.shape == (len(sets),)
    # members stop on their own: not all at the batch's last check
    its = torch.cat([lo.member_iterations, hi.member_iterations])
    assert int(its.min()) < int(its.max()) <= lo.iterations  # PDHG: the batch also counts every polish run
    tol = (2e-3 if solver == "pdsm" else 5e-3) * H
    for b, fs in enumerate(sets):
        a_lo, a_hi = solve(fs, c)
        if solver == "pdsm":
            assert int(lo.member_iterations[b]) == int(a_lo.member_iterations)
            assert int(hi.member_iterations[b]) == int(a_hi.member_iterations)
            assert abs(float(lo.value[b] - a_lo.value)) <= 1e-9
            assert abs(float(hi.value[b] - a_hi.value)) <= 1e-9
        else:
            assert abs(float(lo.value[b] - a_lo.value)) <= 2 * tol
            assert abs(float(hi.value[b] - a_hi.value)) <= 2 * tol
    assert float((lo.value - L.value).abs().max()) <= tol + 0.01 * H
    assert float((hi.value - U.value).abs().max()) <= tol + 0.01 * H
    assert float(torch.cat([lo.max_violation, hi.max_violation]).max()) <= 0.01 * H
    # certified whatever the stopping: the dual bounds bound the LP optimum
    assert bool((lo.dual_bound <= L.value + 1e-7).all()) and bool((hi.dual_bound >= U.value - 1e-7).all())
    # the progress keeps the (P, B) shape; a frozen member shows its final result from then on
    assert all(p.value.shape == (2, len(sets)) and p.theta.shape[:2] == (2, len(sets)) for p in log)
    final = torch.stack([lo.value, hi.value])
    for p in log:
        frozen = torch.tensor([[int(x) <= p.iteration for x in r.member_iterations] for r in (lo, hi)])
        if solver == "pdsm":
            assert torch.allclose(p.value[frozen], final[frozen], atol=1e-12, rtol=0)


@pytest.mark.parametrize("path", ["sparse", "gather"])
def test_pdsm_compaction_keeps_each_comparison_storage(audits, path, monkeypatch):
    """The comparison rows stored as block-diagonal sparse CSR, or evaluated by index gathers (the dense rows
    are the default at this size, above): a member ends as it does alone."""
    import robrel_torch.solvers.linear_part as linear_part

    monkeypatch.setattr(linear_part, "SPARSE_BELOW" if path == "sparse" else "DENSE_LIMIT", 1.01 if path == "sparse" else 0)
    sets, c = audits
    lo, hi = pdsm_bounds(FeasibleSet.stack(sets[:4]), c)
    for b in (0, 3):
        a_lo, a_hi = pdsm_bounds(sets[b], c)
        assert int(lo.member_iterations[b]) == int(a_lo.member_iterations)
        assert abs(float(lo.value[b] - a_lo.value)) <= 1e-9 and abs(float(hi.value[b] - a_hi.value)) <= 1e-9


def test_pdsm_float32_steps_keep_the_certificate_and_the_bounds(audits, monkeypatch):
    """A batch large enough for float32 steps (forced here: the threshold set to 0) ends
    within the stopping rule of each member alone (float64 throughout at that size): both are within
    ``tol H`` of their own dual bounds, so at most ``2 tol H`` apart; the checks stay in float64, so the dual
    bounds still bound the LP optimum (to 1e-7, HiGHS' own tolerance) and the values are near it."""
    import robrel_torch.solvers.linear_part as linear_part
    import robrel_torch.solvers.pdsm_adaptive as adaptive

    sets, c = audits
    alone = [pdsm_bounds(fs, c) for fs in sets]
    monkeypatch.setattr(linear_part, "FLOAT32_FROM", 0)
    seen, checked, step, check = set(), set(), adaptive._step, adaptive._check

    def spy(pb, st, eta, radius):  # the iterate's dtype after each step
        step(pb, st, eta, radius)
        seen.add((st.theta.dtype, st.lam.dtype, st.sum_theta.dtype, st.sum_lam.dtype))

    def check_spy(pb, st, best, it):  # and at each check
        checked.add((st.theta.dtype, st.lam.dtype, st.sum_theta.dtype, st.sum_lam.dtype))
        return check(pb, st, best, it)
    monkeypatch.setattr(adaptive, "_step", spy)
    monkeypatch.setattr(adaptive, "_check", check_spy)
    batch = FeasibleSet.stack(sets)
    lo, hi = pdsm_bounds(batch, c)
    assert seen == {(torch.float32, torch.float32, torch.float64, torch.float64)}  # float32 steps, float64 sums
    assert checked == {(torch.float64,) * 4}  # the checks in float64
    L, U = lp_bounds(batch, c)
    tol = 2e-3 * H
    assert lo.status == hi.status == "converged" and lo.value.dtype == torch.float64
    for b, (a_lo, a_hi) in enumerate(alone):
        assert abs(float(lo.value[b] - a_lo.value)) <= 2 * tol and abs(float(hi.value[b] - a_hi.value)) <= 2 * tol
    assert bool((lo.dual_bound <= L.value + 1e-7).all()) and bool((hi.dual_bound >= U.value - 1e-7).all())
    assert float(torch.maximum((lo.value - L.value).abs(), (hi.value - U.value).abs()).max()) <= tol + 0.01 * H
    assert float(torch.cat([lo.max_violation, hi.max_violation]).max()) <= tol


@pytest.mark.parametrize("options", [dict(operator="matrix_free"), dict(scheme="halpern"), dict(polish=False)])
def test_pdhg_compaction_on_each_operator_and_scheme(audits, options):
    """The matrix-free passes (rebuilt on the members left), the Halpern scheme (its anchors and step cut
    too), no polishing: each member within the stopping rule's gap of its solve alone, near the LP."""
    sets, c = audits
    cfg = PDHGConfig(**options)
    lo, hi = pdhg_bounds(FeasibleSet.stack(sets), c, cfg)
    L, U = lp_bounds(FeasibleSet.stack(sets), c)
    tol = 5e-3 * H
    assert lo.status == "converged" and int(lo.member_iterations.min()) < lo.iterations
    for b in (0, len(sets) - 1):
        a_lo, a_hi = pdhg_bounds(sets[b], c, cfg)
        assert abs(float(lo.value[b] - a_lo.value)) <= 2 * tol and abs(float(hi.value[b] - a_hi.value)) <= 2 * tol
    assert float(torch.maximum((lo.value - L.value).abs(), (hi.value - U.value).abs()).max()) <= tol + 0.01 * H


def test_pdsm_warm_start_from_a_compacted_batch(audits):
    """The state of a batch whose members stopped at different checks (cuts padded to one slot count)
    warm-starts the next solve: it converges within two checks (a member alone does the same), to the same
    bounds (both within the stopping rule's gap of their dual bounds: ``2 tol H``)."""
    from robrel_torch.solvers.pdsm import pdsm_solve

    sets, c = audits
    batch = FeasibleSet.stack(sets)
    (lo, hi), state = pdsm_solve(batch, c)
    (lo2, hi2), _ = pdsm_solve(batch, c, state=state)
    assert lo2.status == "converged" and lo2.iterations <= 200
    assert bool((lo2.member_iterations < lo.member_iterations).all())
    assert float((lo2.value - lo.value).abs().max()) <= 2 * 2e-3 * H
    assert float((hi2.value - hi.value).abs().max()) <= 2 * 2e-3 * H


def test_pdsm_single_set_senses_stop_on_their_own(audits):
    sets, c = audits
    lo, hi = pdsm_bounds(sets[0], c)
    assert lo.member_iterations.shape == ()
    assert max(int(lo.member_iterations), int(hi.member_iterations)) == lo.iterations


def test_take_gives_the_members_constraints(audits):
    sets, _ = audits
    batch = FeasibleSet.stack(sets)
    idx = torch.tensor([3, 0, 3])
    sub = batch.take(idx)
    theta = torch.rand(3, batch.space.dim, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    full = torch.zeros(len(sets), batch.space.dim, dtype=torch.float64)
    for j, i in enumerate(idx.tolist()):
        full[i] = theta[j]
        # to rounding, not to the bit: the demonstration rows' backward induction is a batched product over a
        # batch of another size, and MKL's float64 kernels round by batch size on some CPUs (4.4e-16 apart on an
        # AMD EPYC); a wrong member would be off by the values themselves (order 0.1-1 here)
        torch.testing.assert_close(sub.values(theta)[j], batch.values(full)[i], rtol=0, atol=1e-12)
    assert sub.labels == tuple(batch.labels[i] for i in idx.tolist())
