"""The adaptive PDSM's steps between two checks (issue 19): in blocks of problems, and without the dual ball's
norms where it provably cannot bind.

Blocks: each block of a batch goes through all the steps between two checks before the next, so its rows stay in
cache.  Reference: the same solve in one pass over the whole batch (blocking switched off).  Problems do not
interact between two checks and every operation of a step is per problem (batched products, elementwise
updates), so the two must agree bit for bit: values, iterates, dual bounds, multipliers, member iterations, the
history and the warm-start state.  The thresholds are forced low so that a small batch splits into several,
uneven blocks.

The ball: a segment whose bound on ``||lambda||`` is within the radius steps with the clamp alone.  References:
every norm the steps reach (the bound must hold), and the solve with the per-step projection (bit for bit: the
projection multiplies by exactly 1 where the ball does not bind), with the default radius (the clamp alone) and a
radius that binds (the per-step projection kept).
"""

import pytest
import torch

from robrel_torch import FeasibleSet
from robrel_torch.errors import ConvergenceWarning
from robrel_torch.io import read_bundle
from robrel_torch.io.generated_bundle import write_many_audits
import math

from robrel_torch.solvers import linear_part
from robrel_torch.solvers import pdsm_adaptive as adaptive
from robrel_torch.solvers.linear_part import StepRows
from robrel_torch.solvers.pdsm import PDSMConfig, pdsm_solve

H = 4
_BLOCKS = StepRows.blocks  # the method itself (each solve below spies on it)


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    path = write_many_audits(tmp_path_factory.mktemp("blocks") / "b", 7, S=5, A=2, H=H, comparisons=(2, 9), seed=5)
    b = read_bundle(path)
    return FeasibleSet.stack(list(b.audits.values())), b.c


def _solve(fs, c, monkeypatch, blocked: bool, cfg: PDSMConfig, float32: bool):
    monkeypatch.setattr(linear_part, "FLOAT32_FROM", 0 if float32 else 1 << 60)
    monkeypatch.setattr(linear_part, "BLOCK_FROM_BYTES", 0 if blocked else 1 << 60)
    monkeypatch.setattr(linear_part, "BLOCK_BYTES", 3000)  # 14 problems of about 1.3 kB of rows: 5-7 blocks
    monkeypatch.setattr(linear_part, "CPU_L2_BYTES", None)  # blocks whatever this machine's L2
    seen = []

    def spy(self):
        out = _BLOCKS(self)
        seen.append(0 if out is None else len(out))
        return out
    monkeypatch.setattr(StepRows, "blocks", spy)
    results, state = pdsm_solve(fs, c, cfg)
    return results, state, seen


@pytest.mark.filterwarnings("ignore::robrel_torch.errors.ConvergenceWarning")  # the 95-iteration limit
@pytest.mark.parametrize("float32", [False, True])
@pytest.mark.parametrize("cfg", [PDSMConfig(), PDSMConfig(restarts=False, check_every=30, record_every=7, iterations=95)],
                         ids=["default", "no-restarts-uneven"])
def test_blocked_steps_equal_one_pass_bit_for_bit(batch, monkeypatch, cfg, float32):
    fs, c = batch
    one, one_state, seen_one = _solve(fs, c, monkeypatch, False, cfg, float32)
    blk, blk_state, seen_blk = _solve(fs, c, monkeypatch, True, cfg, float32)
    assert set(seen_one) == {0} and max(seen_blk) >= 3  # the blocked solve did split the batch
    for a, b in zip(one, blk):
        for name in ("value", "theta", "dual_bound", "multipliers", "max_violation", "member_iterations"):
            assert torch.equal(getattr(a, name), getattr(b, name)), name
        assert a.iterations == b.iterations and a.status == b.status
        for name in ("iteration", "objective", "theta"):
            assert torch.equal(getattr(a.history, name), getattr(b.history, name)), name
        assert torch.equal(a.history.violation.nan_to_num(-1.0), b.history.violation.nan_to_num(-1.0))
    for name in ("theta", "lam", "omega", "cuts", "cut_t", "dual_best"):
        assert torch.equal(getattr(one_state, name), getattr(blk_state, name)), name
    # the history keeps its iterations: the first, then every record_every-th up to the last iteration run
    its = one[0].history.iteration.tolist()
    assert its == [j for j in range(1, one[0].iterations + 1) if j == 1 or j % cfg.record_every == 0]


@pytest.mark.parametrize("family", ["features", "tight"])
def test_blocked_steps_of_one_set_split_its_two_bounds(monkeypatch, family):
    """One feasible set: its two bounds are the problems, one a block (feature rewards: comparison rows in theta
    space; tabular: the dense rows of comparisons that fill a tenth of them or more)."""
    from robrel_torch.testing import family_problem

    pr = family_problem(family, 6, 3, 4, seed=2)
    cfg = PDSMConfig()
    one, _, _ = _solve(pr.feasible_set, pr.c, monkeypatch, False, cfg, float32=True)
    blk, _, seen = _solve(pr.feasible_set, pr.c, monkeypatch, True, cfg, float32=True)
    assert max(seen) == 2
    for a, b in zip(one, blk):
        for name in ("value", "theta", "dual_bound", "multipliers", "member_iterations"):
            assert torch.equal(getattr(a, name), getattr(b, name)), name


def test_blocks_cover_the_batch_in_order():
    rows = torch.zeros(10, 6, 8)  # 192 bytes a problem (float32)
    neg_t = torch.zeros(10, 1, 6)
    step = StepRows(rows, rows.transpose(1, 2), neg_t)
    assert step.blocks() is None  # 1.9 kB: below BLOCK_FROM_BYTES
    old = linear_part.BLOCK_FROM_BYTES, linear_part.BLOCK_BYTES, linear_part.CPU_L2_BYTES
    try:
        linear_part.CPU_L2_BYTES = linear_part.BLOCK_MIN_L2
        linear_part.BLOCK_FROM_BYTES, linear_part.BLOCK_BYTES = 0, 4 * 192
        sl = step.blocks()
        assert [(s.start, s.stop) for s in sl] == [(0, 4), (4, 8), (8, 10)]
        sub = step.block(sl[1])
        assert sub.rows.data_ptr() == rows[4].data_ptr() and sub.neg_t.shape == (4, 1, 6)  # views, no copy
        linear_part.BLOCK_BYTES = 1
        assert len(step.blocks()) == 10  # at most one block a problem
        meta = StepRows(rows.to("meta"), rows.to("meta").transpose(1, 2), neg_t.to("meta"))
        assert meta.blocks() is None  # only the CPU is stepped in blocks
        single = step.block(slice(0, 1))
        assert single.blocks() is None
        linear_part.CPU_L2_BYTES = linear_part.BLOCK_MIN_L2 // 2  # a small L2: one pass, whatever the rows
        assert step.blocks() is None
        linear_part.CPU_L2_BYTES = None  # not known: blocks, as measured where they pay
        assert len(step.blocks()) == 10
    finally:
        linear_part.BLOCK_FROM_BYTES, linear_part.BLOCK_BYTES, linear_part.CPU_L2_BYTES = old


def test_segment_bound_holds_at_every_step(batch, monkeypatch):
    fs, c = batch
    step, bound_of = adaptive._step, adaptive._segment_bound
    current, worst = {}, []  # the segment's bound, and max over problems of (norm reached / bound)

    def bound_spy(pb, st, eta, n):
        current["b"] = bound_of(pb, st, eta, n)
        return current["b"]

    def step_spy(pb, st, eta, radius):
        step(pb, st, eta, radius)
        norm = torch.linalg.vector_norm(st.lam.double(), dim=-1, keepdim=True)
        worst.append(float((norm / current["b"]).max()))
    monkeypatch.setattr(adaptive, "_segment_bound", bound_spy)
    monkeypatch.setattr(adaptive, "_step", step_spy)
    with pytest.warns(ConvergenceWarning):  # 400 iterations do not reach the tolerance here
        pdsm_solve(fs, c, PDSMConfig(restarts=False, iterations=400))  # no restarts: lambda grows the most
    assert len(worst) == 400 and max(worst) <= 1.0
    assert max(worst) > 1e-5  # loose (the Frobenius norm, the box corner: about 600x here), compared with 1e6


@pytest.mark.filterwarnings("ignore::robrel_torch.errors.ConvergenceWarning")
@pytest.mark.parametrize("radius,clamp_only", [(None, True), (0.05, False)])
def test_clamp_only_segments_equal_the_per_step_projection(batch, monkeypatch, radius, clamp_only):
    fs, c = batch
    cfg = PDSMConfig(radius=radius, iterations=600)
    decide, seen = adaptive._segment_radius, []

    def spy(pb, st, eta, r, n):
        out = decide(pb, st, eta, r, n)
        seen.append(out)
        return out
    monkeypatch.setattr(adaptive, "_segment_radius", spy)
    new, _ = pdsm_solve(fs, c, cfg)
    assert (math.inf in seen) == clamp_only and (not clamp_only) == all(r == 0.05 for r in seen)
    monkeypatch.setattr(adaptive, "_segment_radius", lambda pb, st, eta, r, n: r)  # every step projects
    old, _ = pdsm_solve(fs, c, cfg)
    for a, b in zip(old, new):
        for name in ("value", "theta", "dual_bound", "multipliers", "member_iterations"):
            assert torch.equal(getattr(a, name), getattr(b, name)), name
    if not clamp_only:  # the ball did bind: the solve differs from one with the default radius
        free, _ = pdsm_solve(fs, c, PDSMConfig(iterations=600))
        assert not torch.equal(free[0].theta, old[0].theta)
