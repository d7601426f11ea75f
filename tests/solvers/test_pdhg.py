"""method="pdhg": PDLP-style PDHG on the value-variable LP, against the exact LP."""

import dataclasses
import warnings

import pytest
import torch
from hypothesis import HealthCheck, example, given, settings

from robrel_torch import ConvergenceWarning, FeasibleSet
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.solvers.pdhg import PDHGConfig, pdhg_bounds
from robrel_torch.testing import random_problem
from strategies import small_random_problems

CASES = [
    dict(S=5, A=3, H=4, demonstrations=1, trajectory_comparisons=5, policy_comparisons=2),
    dict(S=6, A=2, H=4, demonstrations=2, trajectory_comparisons=8, policy_comparisons=2, features=4),
    dict(S=24, A=2, H=4, demonstrations=2, trajectory_comparisons=6, policy_comparisons=1, successors=3),
    dict(S=5, A=2, H=3, demonstrations=0, trajectory_comparisons=6, policy_comparisons=2),
]


def _check(fs, c, lo, hi, H):
    m = float(lp_bound(fs, c, "min").value)
    M = float(lp_bound(fs, c, "max").value)
    assert lo.method == "pdhg" and lo.status == "converged"
    assert abs(float(lo.value) - m) <= 0.01 * H and abs(float(hi.value) - M) <= 0.01 * H
    assert float(lo.dual_bound) <= m + 1e-9 and float(hi.dual_bound) >= M - 1e-9
    # the stopping rule's promise: the exact violation is within the default feasibility tolerance
    feas = PDHGConfig().feasibility_tol * H + 1e-12
    assert float(lo.max_violation) <= feas and float(hi.max_violation) <= feas


@pytest.mark.parametrize("case", CASES)
def test_pdhg_matches_lp(case):
    pr = random_problem(seed=2, **case)
    lo, hi = pdhg_bounds(pr.feasible_set, pr.c)
    _check(pr.feasible_set, pr.c, lo, hi, case["H"])


def test_forced_sparse_and_dense_agree_with_lp():
    pr = random_problem(S=10, A=2, H=4, seed=4, demonstrations=1, trajectory_comparisons=4, policy_comparisons=1,
                        successors=2)
    for sparse in (True, False):
        lo, hi = pdhg_bounds(pr.feasible_set, pr.c, PDHGConfig(sparse=sparse))
        _check(pr.feasible_set, pr.c, lo, hi, 4)


def _pick(res, b):
    """Problem ``b`` of a batched :class:`BoundResult`."""
    return dataclasses.replace(res, value=res.value[b], dual_bound=res.dual_bound[b],
                               max_violation=res.max_violation[b])


def test_batched_equals_single():
    base = random_problem(S=5, A=2, H=3, seed=5, demonstrations=1, trajectory_comparisons=0, policy_comparisons=0)
    sets, cs = [], []
    for s in range(3):
        other = random_problem(S=5, A=2, H=3, seed=10 + s, demonstrations=0, trajectory_comparisons=2 + s,
                               policy_comparisons=1)
        fs = base.feasible_set.concat(other.feasible_set)  # base's demonstration, other's comparisons
        sets.append(fs)
        cs.append(other.c)
    batch = FeasibleSet.stack(sets)
    # constant steps: the batch runs each problem's iteration exactly (rounding only)
    const = PDHGConfig(step="constant")
    lo_b, hi_b = pdhg_bounds(batch, torch.stack(cs), const)
    for b, (fs, c) in enumerate(zip(sets, cs)):
        lo, hi = pdhg_bounds(fs, c, const)
        assert abs(float(lo.value) - float(lo_b.value[b])) <= 1e-8
        assert abs(float(hi.value) - float(hi_b.value[b])) <= 1e-8
        assert abs(float(lo.dual_bound) - float(lo_b.dual_bound[b])) <= 1e-8
        _check(fs, c, lo, hi, 3)
    # the default adaptive step accepts or rejects on a ratio of small quantities, so rounding
    # differences between a batch and a single solve grow: both must meet the tolerances
    lo_b, hi_b = pdhg_bounds(batch, torch.stack(cs))
    for b, (fs, c) in enumerate(zip(sets, cs)):
        _check(fs, c, _pick(lo_b, b), _pick(hi_b, b), 3)


def test_float32_and_single_sense():
    pr = random_problem(S=5, A=2, H=3, seed=6)
    (hi,) = pdhg_bounds(pr.feasible_set, pr.c, PDHGConfig(dtype=torch.float32, tol=2e-3, feasibility_tol=1e-3),
                        senses=("max",))
    # computed in float32, reported (value and re-evaluated certificate) in the set's float64
    assert hi.value.dtype == torch.float64 and hi.sense == "max"
    M = float(lp_bound(pr.feasible_set, pr.c, "max").value)
    assert abs(float(hi.value) - M) <= 0.03 and float(hi.dual_bound) >= M - 1e-9


def test_max_iterations_warns_and_bound_stays_valid():
    pr = random_problem(S=5, A=3, H=4, seed=7)
    with pytest.warns(Warning):
        lo, hi = pdhg_bounds(pr.feasible_set, pr.c, PDHGConfig(iterations=20, check_every=10))
    assert lo.status == "max_iterations"
    assert float(lo.dual_bound) <= float(lp_bound(pr.feasible_set, pr.c, "min").value) + 1e-9


@pytest.mark.parametrize("case,reflection", [(CASES[0], 1.0), (CASES[1], 1.0), (CASES[2], 1.0), (CASES[0], 0.0)])
def test_halpern_scheme_matches_lp(case, reflection):
    """The reflected (and plain) restarted Halpern scheme reaches the same bounds, with valid dual bounds."""
    pr = random_problem(seed=2, **case)
    lo, hi = pdhg_bounds(pr.feasible_set, pr.c, PDHGConfig(scheme="halpern", reflection=reflection))
    _check(pr.feasible_set, pr.c, lo, hi, case["H"])


@pytest.mark.parametrize("options", [dict(step="constant"), dict(primal_weight="rhs"), dict(primal_weight=0.05),
                                     dict(step="constant", primal_weight="rhs")])
def test_step_and_primal_weight_options_match_lp(options):
    """Constant steps and the other primal-weight starts reach the same bounds as the default."""
    for case in (CASES[0], CASES[2]):
        pr = random_problem(seed=3, **case)
        lo, hi = pdhg_bounds(pr.feasible_set, pr.c, PDHGConfig(**options))
        _check(pr.feasible_set, pr.c, lo, hi, case["H"])


def test_time_limit_and_config_validation():
    from robrel_torch import InputDataError

    pr = random_problem(S=30, A=3, H=6, seed=1, demonstrations=2, trajectory_comparisons=10)
    with pytest.warns(Warning, match="time_limit"):
        lo, _ = pdhg_bounds(pr.feasible_set, pr.c, PDHGConfig(time_limit=1e-6, check_every=5, tol=1e-9))
    assert lo.status == "time_limit" and lo.iterations == 5
    assert float(lo.dual_bound) <= float(lp_bound(pr.feasible_set, pr.c, "min").value) + 1e-9
    for bad in (dict(scheme="nesterov"), dict(reflection=1.5), dict(time_limit=0.0), dict(step="armijo"),
                dict(primal_weight="pdlp"), dict(primal_weight=0.0), dict(primal_weight=float("nan")),
                dict(primal_weight=True)):
        with pytest.raises(InputDataError):
            PDHGConfig(**bad)


def test_adaptive_step_and_box_weight_take_fewer_iterations():
    """The defaults (PDLP's adaptive step, primal weight from the box) against the constant step
    with PDLP's primal-weight start: on this problem they need 3.25x fewer iterations (1,280 vs
    4,160 when written); the test asks for 2x, and the same accuracy against the LP."""
    pr = random_problem(S=40, A=3, H=8, seed=0, demonstrations=2, trajectory_comparisons=20, policy_comparisons=4)
    fs, c = pr.feasible_set, pr.c
    new = pdhg_bounds(fs, c)
    old = pdhg_bounds(fs, c, PDHGConfig(step="constant", primal_weight="rhs"))
    assert 2 * new[0].iterations <= old[0].iterations
    _check(fs, c, *new, 8)


def test_pdhg_rejects_linear_feedback_and_auto_picks_another_solver():
    from robrel_torch import InputDataError, RewardSpace
    from robrel_torch.model.feedback import LinearFeedback
    from robrel_torch.solvers.table import choose_method

    pr = random_problem(4, 2, 3, seed=0, features=2, linear_feedback=2)
    with pytest.raises(InputDataError, match=r"PDHG does not take linear feedback yet \(2 rows\)"):
        pdhg_bounds(pr.feasible_set, pr.c)
    k = 5200  # more LP variables than "auto" gives the LP
    row = LinearFeedback(torch.ones(1, k, dtype=torch.float64), torch.ones(1, dtype=torch.float64))
    tabular = RewardSpace.tabular(1, k // 2, 2)
    assert choose_method(FeasibleSet(tabular)) == "pdhg"  # too many parameters for the cutting-plane master
    assert choose_method(FeasibleSet(tabular, linear_feedback=row)) == "lp"
    linear = RewardSpace.linear(torch.rand(1, 2, 2, k, dtype=torch.float64))
    assert choose_method(FeasibleSet(linear)) == "pdhg"
    assert choose_method(FeasibleSet(linear, linear_feedback=row)) == "pdsm"
    few = RewardSpace.linear(torch.rand(1, 2, 2, 384, dtype=torch.float64))  # an RLHF-sized parameter space
    many_rows = LinearFeedback(torch.ones(2000, 384, dtype=torch.float64), torch.ones(2000, dtype=torch.float64))
    assert choose_method(FeasibleSet(few, linear_feedback=many_rows)) == "cutting-plane"


# ---------------------------------------------------------------------------------------- issue 18
@pytest.mark.parametrize("family", ["optimal", "features", "dense_random"])
def test_float32_run_keeps_a_float64_certificate(family):
    """A float32 run returns float64 results whose dual bound is re-evaluated in float64 (valid against the LP)."""
    from robrel_torch.testing import family_problem

    pr = family_problem(family, S=20, A=3, H=5, seed=2)
    fs, c = pr.feasible_set, pr.c
    lo, hi = pdhg_bounds(fs, c, PDHGConfig(dtype=torch.float32))
    assert lo.value.dtype == torch.float64 and lo.dual_bound.dtype == torch.float64
    _check(fs, c, lo, hi, 5)


def test_flow_repair_conserves_flow_and_bounds_stay_valid():
    """The repaired dual point has zero value reduced costs (K^T y on the V block equals 0) and a valid bound."""
    from robrel_torch.solvers.pdhg import _build

    pr = random_problem(S=6, A=3, H=4, seed=3, demonstrations=2, trajectory_comparisons=4, policy_comparisons=2)
    fs, c = pr.feasible_set, pr.c
    lp = _build(fs, c, ("min", "max"), PDHGConfig())
    g = torch.Generator().manual_seed(0)
    ys = torch.rand(2, 1, lp.op.ny, generator=g, dtype=torch.float64)
    yr = lp.flow_repair(ys)
    assert bool((yr >= 0).all())
    assert torch.allclose(yr[..., lp.op.nB:], ys[..., lp.op.nB:], rtol=1e-13, atol=0)  # feedback multipliers kept
    KTy = lp.op.transpose(yr * lp.D1)
    assert float(KTy[..., lp.op.k:].abs().max()) <= 1e-12
    m, M = (float(r.value) for r in (lp_bound(fs, c, "min"), lp_bound(fs, c, "max")))
    db = lp.dual_bound(yr, lp.KTt(yr))
    assert float(db[0, 0]) <= m + 1e-9 and -float(db[1, 0]) >= M - 1e-9


@pytest.mark.parametrize("family", ["near_optimal", "features"])
def test_repair_and_polish_each_off_still_match_lp(family):
    """Each of the two new steps, or both, switched off: the solver still meets the LP."""
    from robrel_torch.testing import family_problem

    pr = family_problem(family, S=20, A=3, H=5, seed=2)
    fs, c = pr.feasible_set, pr.c
    for cfg in (PDHGConfig(dual_repair=False), PDHGConfig(polish=False), PDHGConfig(polish=False, dual_repair=False)):
        lo, hi = pdhg_bounds(fs, c, cfg)
        _check(fs, c, lo, hi, 5)


@pytest.mark.parametrize("dense_pc", [False, True])
def test_explicit_operator_equals_matrix_free_on_a_padded_batch(dense_pc, monkeypatch):
    """The explicit scaled CSR K~ (operator="explicit") applies the same map as the matrix-free passes,
    on a batch whose elements have different comparison counts (padding rows), and solves to the LP; also
    with the policy comparisons' rows apart in a dense block (``dense_pc``, forced on this small problem)."""
    import robrel_torch.solvers.pdhg as P
    from robrel_torch.model.feedback import PolicyComparison
    from robrel_torch.solvers.pdhg import _build
    from robrel_torch.testing import family_problem

    monkeypatch.setattr(P, "DENSE_COMPARISONS_FROM", 0 if dense_pc else 1 << 62)

    pr = family_problem("optimal", S=8, A=3, H=4, seed=5)
    fs = pr.feasible_set
    d = pr.mdp.occupancy(torch.full((4, 8, 3), 1 / 3, dtype=torch.float64))
    extra = fs.with_feedback(policy_comparisons=[PolicyComparison(d, d, 0.5)])  # one more policy comparison
    keep = torch.tensor([True] * 32 + [False] * 20 + [True] * 10)  # 2 demonstrations, 30 of 50 comparisons, 10
    small = fs.select(keep)
    batch = FeasibleSet.stack([extra, small])
    c = pr.c.expand(2, *pr.c.shape).contiguous()
    a = _build(batch, c, ("min", "max"), PDHGConfig(operator="explicit"))
    b = _build(batch, c, ("min", "max"), PDHGConfig(operator="matrix_free"))
    assert a.mat is not None and b.mat is None
    assert (a.pc is not None) == dense_pc
    if dense_pc:  # the dense rows left the CSR matrices: their entries are in the block only
        ny, mP = a.op.ny, batch.n_policy_comparisons
        assert a.pc.shape == (2, mP, batch.space.dim) and float(a.pc.abs().sum()) > 0
        dense = a.mat[0].to_dense().reshape(2, ny, 2, a.op.nx)
        assert float(dense[:, ny - mP:].abs().max()) == 0.0 and float(dense[:, : ny - mP].abs().max()) > 0
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 2, a.op.nx, generator=g, dtype=torch.float64)
    y = torch.randn(2, 2, a.op.ny, generator=g, dtype=torch.float64)
    assert float((a.Kt(x) - b.Kt(x)).abs().max()) <= 1e-12
    assert float((a.KTt(y) - b.KTt(y)).abs().max()) <= 1e-12
    for cfg in (PDHGConfig(operator="explicit"), PDHGConfig(operator="matrix_free")):
        lo, hi = pdhg_bounds(fs, pr.c, cfg)
        _check(fs, pr.c, lo, hi, 4)


def test_repeat_blocks_and_csr_apply_against_block_diag_of_dense_copies():
    from robrel_torch.solvers.pdhg import _csr_apply, _repeat_blocks

    g = torch.Generator().manual_seed(0)
    rows, cols, n = 3, 4, 3
    block = torch.where(torch.rand(rows, cols, generator=g) < 0.5, torch.randn(rows, cols, generator=g), 0.0)
    block[1] = 0.0  # an empty row
    for index_dtype in (torch.int64, torch.int32):
        base = block.to_sparse_csr()
        mat = torch.sparse_csr_tensor(base.crow_indices().to(index_dtype), base.col_indices().to(index_dtype),
                                      base.values(), base.shape)
        rep = _repeat_blocks(mat, n)
        assert rep.crow_indices().dtype == index_dtype and rep.shape == (n * rows, n * cols)
        dense = torch.block_diag(*[block] * n)
        assert torch.equal(rep.to_dense(), dense)
        # applied to v (n, B, cols) with B = 1: each copy acts on its own slice, exactly as the dense product
        v = torch.randn(n, 1, cols, generator=g)
        got = _csr_apply(rep, v, rows)
        assert got.shape == (n, 1, rows)
        assert torch.allclose(got.reshape(-1), dense @ v.reshape(-1), atol=1e-6)  # float32 sums of 4 terms


def test_step_limit_against_the_closed_form_and_its_zero_cases():
    """PDLP's largest accepted step ``(omega ||dx||^2 + ||dy||^2 / omega) / (2 |dy^T dK|)``, from norms, per
    problem; ``inf`` where ``dy^T dK = 0`` (also when nothing moved: ``0 / 0``)."""
    import math

    from robrel_torch.solvers.pdhg import _step_limit

    g = torch.Generator().manual_seed(0)
    dx = torch.randn(3, 2, 7, generator=g, dtype=torch.float64)
    dy = torch.randn(3, 2, 5, generator=g, dtype=torch.float64)
    dK = torch.randn(3, 2, 5, generator=g, dtype=torch.float64)
    omega = torch.rand(3, 2, 1, generator=g, dtype=torch.float64) + 0.5
    dK[1, 0] = 0.0  # dy^T dK = 0 with motion
    dx[2, 1], dy[2, 1], dK[2, 1] = 0.0, 0.0, 0.0  # nothing moved
    got = _step_limit(dx, dy, dK, 0.5 * omega.squeeze(-1), 0.5 / omega.squeeze(-1))
    assert got.shape == (3, 2, 1)
    for i in range(3):
        for j in range(2):
            num = float(omega[i, j]) * float(dx[i, j].norm()) ** 2 + float(dy[i, j].norm()) ** 2 / float(omega[i, j])
            den = 2 * abs(float(dy[i, j] @ dK[i, j]))
            want = num / den if den > 0 else math.inf
            assert float(got[i, j, 0]) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("lead", [(1, 2), (3, 4)])
def test_row_dot_and_square_norm_on_long_and_short_rows(lead, monkeypatch):
    """The step limit's reductions (one BLAS dot a row / a norm on long rows, ``vecdot`` on short rows or many
    problems) against float64 sums, both sides of :data:`LONG_ROWS`; ``_step_limit`` gives the same limit on both."""
    import robrel_torch.solvers.pdhg as P

    g = torch.Generator().manual_seed(1)
    a = torch.randn(*lead, 300, generator=g, dtype=torch.float64)
    b = torch.randn(*lead, 300, generator=g, dtype=torch.float64)
    want_dot, want_sq = (a * b).sum(-1), (a * a).sum(-1)
    got = {}
    for long_rows in (1, 1 << 30):  # every row long / every row short
        monkeypatch.setattr(P, "LONG_ROWS", long_rows)
        dot, sq = P._row_dot(a, b), P._square_norm(a)
        assert dot.shape == lead and sq.shape == lead
        assert torch.allclose(dot, want_dot, rtol=1e-12, atol=1e-12)
        assert torch.allclose(sq, want_sq, rtol=1e-12, atol=0)
        half = torch.full(lead, 0.5, dtype=torch.float64)
        got[long_rows] = P._step_limit(a, b, a.flip(-1), half, half)
    assert torch.allclose(got[1], got[1 << 30], rtol=1e-12)


@pytest.mark.parametrize("operator", ["explicit", "matrix_free"])
def test_step_on_long_rows_equals_the_whole_vector_step(operator, monkeypatch):
    """On long rows the step adds the objective to the reward entries alone and subtracts ``q`` from the rows
    after the Bellman ones (both zero elsewhere): the same iterate, ``K x`` and ``y`` as the whole-vector step."""
    import robrel_torch.solvers.pdhg as P
    from robrel_torch.testing import family_problem

    monkeypatch.setattr(P, "DENSE_COMPARISONS_FROM", 0)  # the dense policy-comparison block too (explicit)
    pr = family_problem("optimal", S=8, A=3, H=4, seed=5)
    lp = P._build(pr.feasible_set, pr.c, ("min", "max"), PDHGConfig(operator=operator))
    assert float(lp.cs[..., lp.op.k:].abs().max()) == 0.0 and float(lp.qs[..., : lp.op.nB].abs().max()) == 0.0
    g = torch.Generator().manual_seed(0)
    x = lp.proj(torch.randn(2, 1, lp.op.nx, generator=g, dtype=torch.float64))
    y = torch.rand(2, 1, lp.op.ny, generator=g, dtype=torch.float64)
    Kx = lp.Kt(x)
    tau = torch.full((2, 1, 1), 0.3, dtype=torch.float64)
    out = {}
    for long_rows in (1, 1 << 30):
        monkeypatch.setattr(P, "LONG_ROWS", long_rows)
        out[long_rows] = lp.step(x, Kx, y, tau, tau)
    for a, b in zip(out[1], out[1 << 30]):
        assert torch.equal(a, b)


@pytest.mark.parametrize("operator", ["explicit", "matrix_free"])
def test_long_row_path_solves_to_the_lp(operator, monkeypatch):
    """Every vector taken as long (the sliced step, the norm reductions and the per-row BLAS dot of the step
    limit, the in-place dense-comparison transpose): both bounds against the exact LP, as on the short path."""
    import robrel_torch.solvers.pdhg as P

    monkeypatch.setattr(P, "LONG_ROWS", 1)
    monkeypatch.setattr(P, "DENSE_COMPARISONS_FROM", 0)
    pr = random_problem(**CASES[0], seed=0)
    lo, hi = pdhg_bounds(pr.feasible_set, pr.c, PDHGConfig(operator=operator))
    _check(pr.feasible_set, pr.c, lo, hi, 4)


def test_candidates_offered_together_equal_offered_in_turn():
    """Two primal and two dual points offered in one call keep what offering them one after the other keeps
    (the scores, thetas, violations and bounds), on a two-bound problem whose points differ per bound."""
    from robrel_torch.solvers.pdhg import _build, _Candidates

    pr = random_problem(S=6, A=3, H=4, seed=3, demonstrations=2, trajectory_comparisons=4, policy_comparisons=2)
    lp = _build(pr.feasible_set, pr.c, ("min", "max"), PDHGConfig())
    g = torch.Generator().manual_seed(1)
    xs = [lp.proj(torch.randn(2, 1, lp.op.nx, generator=g, dtype=torch.float64)) for _ in range(2)]
    ys = [torch.rand(2, 1, lp.op.ny, generator=g, dtype=torch.float64) for _ in range(2)]
    together, in_turn = (_Candidates(lp, xs[0], PDHGConfig()) for _ in range(2))
    together.offer_repaired(*ys)
    together.offer_primal(*xs)
    for y in ys:
        in_turn.offer_repaired(y)
    for x in xs:
        in_turn.offer_primal(x)
    for name in ("db", "y", "score", "theta", "viol"):
        assert torch.allclose(getattr(together, name), getattr(in_turn, name), rtol=1e-12, atol=1e-12), name
    assert bool(torch.isfinite(together.score).all())


@pytest.mark.parametrize("features", [False, True])
@pytest.mark.parametrize("dense_pc", [False, True])
def test_batch_operator_built_at_once_equals_audit_by_audit(features, dense_pc, monkeypatch):
    """The batch's explicit operator from the shared rows plus every audit's comparison rows at once equals
    the block-diagonal matrix of each audit's own LP matrix (scaled, in the padded layout), with different
    comparison counts per audit, tabular and feature rewards, policy comparisons in the CSR or apart."""
    import robrel_torch.solvers.pdhg as P
    from robrel_torch.testing import family_problem

    pr = family_problem("features" if features else "optimal", S=8, A=3, H=4, seed=5)
    fs = pr.feasible_set
    n = fs.n_constraints
    keeps = [torch.ones(n, dtype=torch.bool), torch.arange(n) % 3 != 1, torch.arange(n) % 5 != 3]
    for k in keeps:
        k[: fs.n_demonstrations] = True
    batch = FeasibleSet.stack([fs.select(k) for k in keeps])
    c = pr.c.expand(3, *pr.c.shape).contiguous()
    lp = P._build(batch, c, ("min", "max"), PDHGConfig(operator="explicit"))
    assert batch.batch_shape[0] * batch.n_constraints * batch.space.dim <= P.BATCH_BUILD_ENTRIES  # built at once
    (got, _), got_pc = P._explicit_operator(batch, lp.D1, lp.D2, dense_pc)
    monkeypatch.setattr(P, "BATCH_BUILD_ENTRIES", 0)  # audit by audit
    (ref, _), ref_pc = P._explicit_operator(batch, lp.D1, lp.D2, dense_pc)
    assert torch.allclose(got.to_dense(), ref.to_dense(), rtol=1e-13, atol=1e-15)
    assert (got_pc is None) == (ref_pc is None) == (not dense_pc)
    if dense_pc:
        assert torch.allclose(got_pc, ref_pc, rtol=1e-13, atol=1e-15) and float(got_pc.abs().sum()) > 0


# A tabular set with trajectory comparisons alone: every row of K sums to zero (H state-actions +1, H -1), and after
# the scaling every row of K~ is orthogonal to the all-ones vector. The step size's power iteration started there
# estimated ||K~|| = 0 (clamped to 1e-12, a step of 9.5e11): the first dual step moved 1.4e11, the primal weight went
# to 1.2e15 at the second restart, and PDHG stalled 100,000 iterations at 0.044 from m (found by hypothesis's
# explore profile, tests/auditing/test_certificate.py). Reference: the singular values of the dense K~ (LAPACK).
ORTHOGONAL_TO_ONES = dict(S=2, A=3, H=3, seed=1400, features=None, demonstrations=0, trajectory_comparisons=4,
                          policy_comparisons=0)


def test_the_step_size_is_not_fooled_by_rows_orthogonal_to_the_ones_vector():
    from robrel_torch.solvers.pdhg import _build, _step_size

    pr = random_problem(**ORTHOGONAL_TO_ONES)
    lp = _build(pr.feasible_set, pr.c, ("min", "max"), PDHGConfig())
    K = lp.mat[0].to_dense()  # the explicit scaled operator of this one-audit batch
    assert float((K @ torch.ones(K.shape[1], dtype=K.dtype)).abs().max()) < 1e-12  # the case: ones in null(K~)
    sigma = float(torch.linalg.svdvals(K)[0])
    assert float(_step_size(lp).flatten()[0]) == pytest.approx(0.95 / sigma, rel=1e-6)


def test_pdhg_converges_where_every_row_is_orthogonal_to_the_ones_vector():
    pr = random_problem(**ORTHOGONAL_TO_ONES)
    lo, hi = pdhg_bounds(pr.feasible_set, pr.c)
    _check(pr.feasible_set, pr.c, lo, hi, ORTHOGONAL_TO_ONES["H"])
    assert lo.iterations <= 2000  # it stalled at the 100,000-iteration budget before


#: A set on which two unbounded primal-weight updates took the weight from 10 to 6.8e5: the primal step then moved
#: nothing, so no later restart could correct it, and the run went to its iteration cap.
FROZEN_WEIGHT = dict(S=4, A=2, H=7, seed=425434, demonstrations=1, trajectory_comparisons=26, policy_comparisons=1,
                     slack=0.5, features=3)


def test_a_bounded_primal_weight_move_keeps_pdhg_from_freezing():
    """With the default ``primal_weight_max_change`` (100) both bounds converge to the LP in a few thousand
    iterations; unbounded (PDLP's update), the min bound freezes and is still unconverged after 8,000."""
    pr = random_problem(**FROZEN_WEIGHT)
    fs = pr.feasible_set
    lo, hi = pdhg_bounds(fs, pr.c)
    _check(fs, pr.c, lo, hi, FROZEN_WEIGHT["H"])
    assert lo.iterations <= 5000
    (free,) = pdhg_bounds(fs, pr.c, PDHGConfig(iterations=8000, primal_weight_max_change=None, warn=False),
                          senses=("min",))
    assert free.status == "max_iterations"


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pr=small_random_problems)
@example(pr=random_problem(**ORTHOGONAL_TO_ONES))
@example(pr=random_problem(**FROZEN_WEIGHT))
def test_pdhg_converges_to_the_lp_on_small_random_problems(pr):
    """PDHG's defaults on every kind of small set (features or tabular, with or without demonstrations, comparisons
    or none): converged, within 0.01 H of the LP, dual bounds valid (the checks of :func:`_check`)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)  # a stall is a failure here
        lo, hi = pdhg_bounds(pr.feasible_set, pr.c)
    _check(pr.feasible_set, pr.c, lo, hi, pr.feasible_set.space.shape[0])


def test_a_batch_restarts_only_the_fooled_problems_step_size():
    """A batch of the set above and a set whose ones-start estimate is right: the first gets its estimate from the
    generic start, the second keeps its ones-start estimate (so its iterations do not change), each as alone."""
    from robrel_torch.solvers.pdhg import _build, _step_size
    from robrel_torch.solvers.shared import power_iteration

    a = random_problem(**ORTHOGONAL_TO_ONES)
    b = random_problem(**{**ORTHOGONAL_TO_ONES, "seed": 1})
    lp_b = _build(b.feasible_set, b.c, ("min", "max"), PDHGConfig())
    ones = torch.ones(1, 1, lp_b.op.nx, dtype=torch.float64)
    ones_estimate = float(power_iteration(lambda u: lp_b.KTt(lp_b.Kt(u)), ones, 30))
    assert ones_estimate > 0.5  # the premise: b is not fooled
    alone = [float(_step_size(_build(p.feasible_set, p.c, ("min", "max"), PDHGConfig())).flatten()[0]) for p in (a, b)]
    lp = _build(FeasibleSet.stack([a.feasible_set, b.feasible_set]), torch.stack([a.c, b.c]), ("min", "max"),
                PDHGConfig())
    batched = _step_size(lp).flatten().tolist()
    assert batched == pytest.approx(alone, rel=1e-12)
    assert alone[1] == pytest.approx(0.95 / ones_estimate, rel=1e-12) and alone[0] < 1.0
