"""The adaptive PDSM's linear part: comparison rows built from their supports, against FeasibleSet.comparison_rows."""

import pytest
import torch
from torch import Tensor

from robrel_torch import FeasibleSet
from robrel_torch.solvers.linear_part import FLOAT32_FROM, LinearPart, rows_times, times_rows
from robrel_torch.testing import random_problem


@pytest.mark.parametrize("S,trajectory_comparisons,policy_comparisons,storage",
                         [(4, 6, 2, "dense"), (4, 0, 3, "dense"), (30, 40, 0, "sparse"), (30, 40, 1, "sparse")])
def test_linear_part_tabular_rows_match_the_dense_rows(S, trajectory_comparisons, policy_comparisons, storage):
    """The adaptive schedule's comparison rows (built from the supports, sparse or dense) equal
    ``FeasibleSet.comparison_rows`` for a batch of two sets and both bounds."""
    from robrel_torch.solvers.pdsm import _without_demonstrations

    sets = [random_problem(S, 2, 3, seed=s, demonstrations=0, trajectory_comparisons=trajectory_comparisons,
                           policy_comparisons=policy_comparisons).feasible_set for s in (0, 1)]
    fs = _without_demonstrations(FeasibleSet.stack(sets))
    B, P, k, nL = 2, 2, fs.space.dim, fs.n_constraints
    N = P * B
    g = torch.Generator().manual_seed(0)
    lscale = torch.rand(N, nL, generator=g, dtype=torch.float64) + 0.5
    part = LinearPart(fs, lscale, N, k, torch.float64, torch.device("cpu"), P)
    assert (part.sparse is not None) == (storage == "sparse") and (part.dense is not None) == (storage == "dense")
    theta = torch.rand(N, k, generator=g, dtype=torch.float64)
    rows, rhs = fs.comparison_rows()  # (B, nL, k), (B, nL)
    ref = (torch.einsum("bik,pbk->pbi", rows, theta.reshape(P, B, k)) - rhs).reshape(N, nL) / lscale
    got, ctx = part.forward(theta, (P, B))
    assert (got - ref).abs().max() <= 1e-12
    lam = torch.rand(N, nL, generator=g, dtype=torch.float64)
    ref_t = torch.einsum("pbi,bik->pbk", (lam / lscale).reshape(P, B, nL), rows).reshape(N, k)
    assert (part.transpose(ctx, lam) - ref_t).abs().max() <= 1e-12


def test_rows_times_is_each_problems_matrix_vector_product():
    g = torch.Generator().manual_seed(2)
    rows = torch.randn(5, 7, 11, generator=g, dtype=torch.float64)
    v = torch.randn(5, 11, generator=g, dtype=torch.float64)
    ref = torch.stack([rows[n] @ v[n] for n in range(5)])
    # float64 sums of 11 (7) products
    assert rows_times(rows, v).shape == (5, 7) and torch.allclose(rows_times(rows, v), ref, atol=1e-13, rtol=0)
    lam = torch.randn(5, 7, generator=g, dtype=torch.float64)
    ref_t = torch.stack([rows[n].T @ lam[n] for n in range(5)])
    assert times_rows(lam, rows).shape == (5, 11) and torch.allclose(times_rows(lam, rows), ref_t, atol=1e-13, rtol=0)


def _dense_part(B: int):
    from robrel_torch.solvers.pdsm import _without_demonstrations

    sets = [random_problem(4, 2, 3, seed=s, demonstrations=0, trajectory_comparisons=6,
                           policy_comparisons=2).feasible_set for s in range(B)]
    fs = _without_demonstrations(FeasibleSet.stack(sets))
    N, k, nL = 2 * B, fs.space.dim, fs.n_constraints
    lscale = torch.ones(N, nL, dtype=torch.float64)
    return LinearPart(fs, lscale, N, k, torch.float64, torch.device("cpu"), 2), N, k, nL


def test_step_products_switch_to_float32_on_large_batches_only():
    """A batch with at least FLOAT32_FROM row entries steps in float32 (``step_dtype``): the same values as
    the float64 products to float32's relative precision (|g| <= sum of |rows| |theta| <= 2 H here; 24-bit
    mantissa, sums of 24 terms: 1e-5 absolute is ample); one audit keeps float64 (bit-identical)."""
    B = FLOAT32_FROM // (2 * 24 * 8) + 1  # 8 rows of 24 entries per problem
    part, N, k, nL = _dense_part(B)
    assert part.dense is not None and part.dense.numel() >= FLOAT32_FROM
    g = torch.Generator().manual_seed(3)
    theta = torch.rand(N, k, generator=g, dtype=torch.float64)
    lam = torch.rand(N, nL, generator=g, dtype=torch.float64)
    g64, ctx64 = part.forward(theta, (2, B))
    assert part.step_dtype() == torch.float32
    g32, ctx32 = part.step_forward(theta.float(), (2, B))
    assert ctx32[0] == "rows" and ctx32[1].dtype == g32.dtype == torch.float32
    assert 0 < float((g32.double() - g64).abs().max()) <= 1e-5
    obj = torch.rand(N, k, generator=g, dtype=torch.float64)
    t32, t64 = part.step_gradient(ctx32, lam.float(), obj.float()), part.transpose(ctx64, lam) + obj
    assert t32.dtype == torch.float32 and float((t32.double() - t64).abs().max()) <= 1e-5
    small, N1, _, _ = _dense_part(1)
    assert small.step_dtype() == torch.float64
    th1, lam1, obj1 = theta[:N1], lam[:N1], obj[:N1]
    g1, ctx1 = small.step_forward(th1, (2, 1))
    ref1, ref_ctx = small.forward(th1, (2, 1))
    assert g1.dtype == torch.float64 and torch.allclose(g1, ref1, rtol=0, atol=1e-14)
    assert torch.allclose(small.step_gradient(ctx1, lam1, obj1), small.transpose(ref_ctx, lam1) + obj1,
                          rtol=0, atol=1e-14)


@pytest.mark.parametrize("path", ["sparse", "gathers"])
def test_step_products_on_the_other_paths_are_forward_and_transpose(path, monkeypatch):
    """Without materialised rows (sparse CSR, index gathers) the step's products are :meth:`forward` and
    :meth:`transpose` plus the objective; the dense rows' ``baddbmm`` route gives the same numbers."""
    import robrel_torch.solvers.linear_part as lp_mod

    dense, N, k, nL = _dense_part(2)
    monkeypatch.setattr(lp_mod, "SPARSE_BELOW" if path == "sparse" else "DENSE_LIMIT", 1.0 if path == "sparse" else 0)
    part, _, _, _ = _dense_part(2)
    assert (part.sparse is not None) == (path == "sparse") and part.dense is None
    g = torch.Generator().manual_seed(4)
    theta, obj = (torch.rand(N, k, generator=g, dtype=torch.float64) for _ in range(2))
    lam = torch.rand(N, nL, generator=g, dtype=torch.float64)
    got, ctx = part.step_forward(theta, (2, 2))
    ref, ref_ctx = dense.step_forward(theta, (2, 2))
    assert ctx[0] != "rows" and torch.allclose(got, ref, rtol=0, atol=1e-13)
    assert torch.allclose(part.step_gradient(ctx, lam, obj), dense.step_gradient(ref_ctx, lam, obj), rtol=0,
                          atol=1e-13)


def test_operator_norm_warm_start_and_a_zero_start():
    """Warm started from its own singular vector, 10 products give the 200-product estimate (to 1e-9: the
    vector is already converged); a zero start (rows that were all zero) falls back to the fixed vector:
    the same estimate as a cold start, never the zero it would otherwise stay at."""
    part, N, k, _ = _dense_part(2)
    theta = torch.zeros(N, k, dtype=torch.float64)
    cold, vec = part.operator_norm(theta, (2, 2), 200)
    ref = torch.linalg.matrix_norm(part.dense, ord=2).unsqueeze(-1)
    assert torch.allclose(cold, ref, rtol=1e-9)
    warm, _ = part.operator_norm(theta, (2, 2), 10, start=vec)
    assert torch.allclose(warm, ref, rtol=1e-9)
    zero_start, _ = part.operator_norm(theta, (2, 2), 40, start=torch.zeros(N, k, dtype=torch.float64))
    assert torch.equal(zero_start, part.operator_norm(theta, (2, 2), 40)[0])


@pytest.mark.parametrize("B", [1, 64])  # float64 rows; float32 step rows (64 x 2 problems)
def test_cut_changes_in_place_refresh_every_row_tensor_and_touch_no_copy(B):
    """Cuts are cleared and placed in place: the fused and float32 rows, the step rows and the products then
    follow the new cuts, and a part selected before (its own copies) and a copy taken before keep the old ones."""
    part, N, k, nL = _dense_part(B)
    g = torch.Generator().manual_seed(3)
    rows = torch.randn(N, 3, k, generator=g, dtype=torch.float64)
    part.add_cuts(rows, torch.rand(N, 3, generator=g, dtype=torch.float64), torch.zeros(N, 3, dtype=torch.int64),
                  torch.ones(N, 3, dtype=torch.bool))
    theta = torch.rand(N, k, generator=g, dtype=torch.float64)
    before = part.step_forward(theta.to(part.step_dtype()), (N,))[0].clone()
    kept, sub = part.cuts[torch.arange(N)], part.select(torch.arange(N), part.lin)
    drop = torch.zeros(N, part.C, dtype=torch.bool)
    drop[:, 1] = True
    part.clear_cuts(drop)  # no slot freed everywhere: no copy of the storage, in place
    mid = part.step_forward(theta.to(part.step_dtype()), (N,))[0]
    assert bool((mid[:, 1] == 0).all()) and (mid[:, 0] - before[:, 0]).abs().max() == 0  # a zero row, 0 <= 0
    again = torch.randn(N, 1, k, generator=g, dtype=torch.float64)  # refills each problem's free slot 1
    assert part.add_cuts(again, torch.zeros(N, 1, dtype=torch.float64), torch.zeros(N, 1, dtype=torch.int64),
                         torch.ones(N, 1, dtype=torch.bool))[0] == 0
    after = part.step_forward(theta.to(part.step_dtype()), (N,))[0]
    unit = again[:, 0] / torch.linalg.vector_norm(again[:, 0], dim=-1, keepdim=True)
    ref = torch.cat([part.cut_values(theta), (torch.einsum("nik,nk->ni", part.dense, theta) - part.dense_t)], -1)
    tol = 1e-5 if part.step_dtype() == torch.float32 else 1e-12
    assert torch.allclose(part.cuts[:, 1], unit, atol=1e-15) and (after.double() - ref).abs().max() <= tol
    assert (after[:, 1] - before[:, 1]).abs().max() > 1e-3  # the step rows did change
    assert torch.equal(sub.cuts, kept) and torch.equal(kept[:, 0], part.cuts[:, 0])  # copies untouched
    assert not torch.equal(kept[:, 1], part.cuts[:, 1])
    g2, jt, none = part.stacked_products(torch.cat([theta, theta]), torch.ones(2 * N, part.C + nL, dtype=torch.float64))
    assert none is None
    assert (g2[:N] - ref).abs().max() <= 1e-12 and torch.equal(g2[:N], g2[N:])
    assert (jt[:N] - (torch.einsum("nrk->nk", part.cuts) + torch.einsum("nrk->nk", part.dense))).abs().max() <= 1e-12



def _unit(rows: Tensor, t: Tensor) -> tuple[Tensor, Tensor]:
    norm = torch.linalg.vector_norm(rows, dim=-1)
    return rows / norm.unsqueeze(-1), t / norm


def _present_by_brute_force(part: LinearPart, rows: Tensor, t: Tensor) -> Tensor:
    """``(N, q)``: the unit row of ``rows[n, i]`` (rhs ``t[n, i]``, scaled alike) equals a cut of problem ``n``
    entrywise to 1e-12 (every pair compared)."""
    unit, unit_t = _unit(rows, t)
    same_row = (unit.unsqueeze(2) - part.cuts.unsqueeze(1)).abs().amax(-1) < 1e-12  # (N, q, C)
    same_t = (unit_t.unsqueeze(2) - part.cut_t.unsqueeze(1)).abs() < 1e-12
    return (same_row & same_t).any(-1)


def _signature_test(part: LinearPart, rows: Tensor, t: Tensor) -> Tensor:
    unit, unit_t = _unit(rows, t)
    return part._present(unit, unit_t, part._signature_of(unit))


def test_duplicate_cuts_are_found_by_their_signatures_as_by_comparing_every_pair():
    """``add_cuts`` drops a row its problem already has (to 1e-12 entrywise), found through the stored signatures:
    the same rows as comparing every pair, after placing, clearing, keeping and selecting cuts; a row 1e-13 off a
    cut (relative) is a duplicate, one 1e-9 off in one entry is not; replaced cuts get their signatures again."""
    part, N, k, nL = _dense_part(3)
    g = torch.Generator().manual_seed(11)
    rows = torch.randn(N, 4, k, generator=g, dtype=torch.float64)
    t = torch.randn(N, 4, generator=g, dtype=torch.float64)
    ids, yes = torch.zeros(N, 5, dtype=torch.int64), torch.ones(N, 5, dtype=torch.bool)
    part.add_cuts(rows, t, ids[:, :4], yes[:, :4])
    assert part.C == 4 and bool((part.cut_demo >= 0).all())

    scale = torch.rand(N, 1, 1, generator=g, dtype=torch.float64) + 0.5  # add_cuts normalises: scaled rows are equal
    near = rows[:, :2] * scale * (1 + 1e-13)
    far = rows[:, 2:].clone()
    far[:, :, 5] += 1e-9 * torch.linalg.vector_norm(far, dim=-1)
    fresh = torch.randn(N, 1, k, generator=g, dtype=torch.float64)
    offered = torch.cat([near, far, fresh], 1)
    offered_t = torch.cat([t[:, :2] * scale[:, :, 0] * (1 + 1e-13), t[:, 2:], torch.zeros(N, 1, dtype=torch.float64)],
                          1)
    want = _present_by_brute_force(part, offered, offered_t)
    assert want.tolist() == [[True, True, False, False, False]] * N
    assert torch.equal(_signature_test(part, offered, offered_t), want)
    assert part.add_cuts(offered, offered_t, ids, yes)[0] == 3  # the three new rows, in three new slots
    assert int((part.cut_demo >= 0).sum()) == N * 7
    assert torch.equal(_signature_test(part, offered, offered_t), torch.ones(N, 5, dtype=torch.bool))

    drop = torch.zeros(N, part.C, dtype=torch.bool)
    drop[:, 0] = True  # a cleared cut is gone: offered again, it is added back into its free slot
    part.clear_cuts(drop)
    assert _signature_test(part, rows[:, :1] * 2.0, t[:, :1] * 2.0).tolist() == [[False]] * N
    appended, gained = part.add_cuts(rows[:, :1] * 2.0, t[:, :1] * 2.0, ids[:, :1], yes[:, :1])
    assert appended == 0 and bool(gained.all()) and bool((part.cut_demo[:, 0] >= 0).all())
    keep = torch.ones(part.C, dtype=torch.bool)
    keep[3] = False  # slot 3 dropped everywhere: its cut is no longer present
    part.keep_cuts(keep)
    idx = torch.tensor([2, 0])
    sub = part.select(idx, part.lin)
    for p, r, rt in ((part, rows * 3.0, t * 3.0), (sub, rows[idx] * 3.0, t[idx] * 3.0)):
        want = _present_by_brute_force(p, r, rt)
        assert want[:, :3].all() and not want[:, 3].any()
        assert torch.equal(_signature_test(p, r, rt), want)
        assert torch.allclose(p._signatures(), p._signature_of(p.cuts), rtol=0, atol=1e-14)  # kept up to date

    other, _, _, _ = _dense_part(1)
    other.set_cuts(sub.cuts.clone(), sub.cut_t.clone(), sub.cut_demo.clone(), sub.cut_norm.clone())
    assert torch.equal(_signature_test(other, rows[idx] * 3.0, t[idx] * 3.0), want)


def test_a_float32_solve_drops_duplicate_cuts_too():
    """In float32 a unit row's product with itself rounds to 1 or just below, so a test ``dot > 1 - 1e-9`` (the
    threshold rounds to 1 in float32) missed every duplicate; the signature filter's tolerance follows the dtype."""
    from robrel_torch.solvers.pdsm import _without_demonstrations

    pr = random_problem(4, 2, 3, seed=0, demonstrations=0, trajectory_comparisons=6, policy_comparisons=2)
    fs = _without_demonstrations(pr.feasible_set.to(dtype=torch.float32))
    N, k = 2, fs.space.dim
    part = LinearPart(fs, torch.ones(N, fs.n_constraints, dtype=torch.float32), N, k, torch.float32,
                      torch.device("cpu"), 2)
    g = torch.Generator().manual_seed(5)
    rows = torch.randn(N, 6, k, generator=g).float()
    t = torch.randn(N, 6, generator=g).float()
    ids, yes = torch.zeros(N, 6, dtype=torch.int64), torch.ones(N, 6, dtype=torch.bool)
    assert part.add_cuts(rows, t, ids, yes)[0] == 6
    appended, gained = part.add_cuts(rows, t, ids, yes)  # the same rows again: all present
    assert appended == 0 and not bool(gained.any()) and part.C == 6
    assert torch.equal(_signature_test(part, rows, t), torch.ones(N, 6, dtype=torch.bool))
