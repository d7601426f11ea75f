"""Model selection (auditing/model_selection.py): assertions set the thresholds they say, the table matches
per-assertion exact LPs, more restrictive assertions are never less informative, empty sets are flagged."""

import math

import pytest
import torch

from robrel_torch import FeasibleSet, InputDataError, PDSMConfig, PolicyComparison, RewardSpace
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.auditing.model_selection import (Assertion, as_recorded, compare_assertions, comparisons_with_margin,
                                                   default_assertions, hard_comparisons, optimal_expert,
                                                   relaxed_comparisons, suboptimal_expert)
from robrel_torch.solvers.lp import slater_slack
from robrel_torch.testing import random_problem


def _data(seed=0):
    return random_problem(4, 2, 3, seed=seed, demonstrations=1, trajectory_comparisons=4, policy_comparisons=1)


def test_assertions_set_the_thresholds_they_state():
    fs = _data().feasible_set
    assert as_recorded().build(fs) is fs
    for a, demo, comp in ((optimal_expert(), 0.0, None), (suboptimal_expert(0.7), 0.7, None),
                          (hard_comparisons(), None, 0.0), (comparisons_with_margin(0.2), None, -0.2),
                          (relaxed_comparisons(0.3), None, 0.3),
                          (optimal_expert().then(comparisons_with_margin(0.1)), 0.0, -0.1)):
        out = a.build(fs)
        assert torch.equal(out.demo_t, fs.demo_t if demo is None else torch.full_like(fs.demo_t, demo))
        for name in ("tc_t", "pc_t"):
            want = getattr(fs, name) if comp is None else torch.full_like(getattr(fs, name), comp)
            assert torch.equal(getattr(out, name), want)
        for name in ("demo_expert", "tc_preferred", "tc_rejected", "pc_coef"):  # the data is unchanged
            assert torch.equal(getattr(out, name), getattr(fs, name))
        assert out.labels == fs.labels
    assert optimal_expert().then(hard_comparisons()).name == "optimal expert; hard comparisons"


def test_the_table_matches_the_exact_lp_of_each_assertion_and_nests():
    pr = _data(seed=1)
    fs = pr.feasible_set
    assertions = [as_recorded(), optimal_expert(), suboptimal_expert(0.3), suboptimal_expert(0.6),
                  suboptimal_expert(1.2), hard_comparisons(), relaxed_comparisons(0.5), comparisons_with_margin(5.0)]
    sel = compare_assertions(fs, pr.c, assertions, method="lp")
    assert [r.name for r in sel.rows] == [a.name for a in assertions] and sel.method == "lp"
    for a, row in zip(assertions, sel.rows):
        built = a.build(fs)
        xi = slater_slack(built).xi
        assert row.slater_slack == pytest.approx(xi, abs=1e-9) and row.feasible == (xi >= -1e-9)
        assert row.n_constraints == fs.n_constraints
        if row.feasible:
            m, M = float(lp_bound(built, pr.c, "min").value), float(lp_bound(built, pr.c, "max").value)
            assert row.m == pytest.approx(m, abs=1e-9) and row.M == pytest.approx(M, abs=1e-9)
            assert row.uninformativeness == pytest.approx((M - m) / 2, abs=1e-9)
            assert row.x_robust == pytest.approx((M + m) / 2, abs=1e-9)
        else:
            assert math.isnan(row.m) and math.isnan(row.uninformativeness) and row.error is None
    rows = {r.name: r for r in sel.rows}
    # a more restrictive assertion (a smaller feasible set) is never less informative (appendix E.1)
    chain = ["optimal expert", "0.3-suboptimal expert", "0.6-suboptimal expert", "1.2-suboptimal expert"]
    for a, b in zip(chain, chain[1:]):
        assert rows[a].uninformativeness <= rows[b].uninformativeness + 1e-9
        assert rows[b].m <= rows[a].m + 1e-9 and rows[a].M <= rows[b].M + 1e-9
    assert rows["hard comparisons"].uninformativeness <= rows["comparisons relaxed by 0.5"].uninformativeness + 1e-9
    # a margin of 5 on every comparison contradicts returns in [0, H = 3]: the data rules the assertion out
    assert not rows["comparisons with margin 5"].feasible
    assert "EMPTY" in sel.table() and "optimal expert" in sel.table()


def test_pdsm_rows_agree_with_the_lp_and_defaults_cover_each_feedback_kind():
    pr = _data(seed=2)
    fs = pr.feasible_set
    assertions = default_assertions(fs)
    names = [a.name for a in assertions]
    assert names[:2] == ["as recorded", "optimal expert"] and "hard comparisons" in names
    assert len([n for n in names if n.endswith("suboptimal expert")]) == 3  # 0.1, 0.2, 0.4 of H * (upper - lower)
    assert "0.3-suboptimal expert" in names and "comparisons with margin 0.15" in names
    lp = compare_assertions(fs, pr.c, assertions, method="lp")
    pd = compare_assertions(fs, pr.c, assertions, method="pdsm", config=PDSMConfig(warn=False))
    for a, b in zip(lp.rows, pd.rows):
        assert a.feasible == b.feasible
        if a.feasible:  # tol * H = 6e-3 per bound
            assert b.m == pytest.approx(a.m, abs=1.5e-2) and b.M == pytest.approx(a.M, abs=1.5e-2)
    no_demo = FeasibleSet(fs.space, (), (), [PolicyComparison(pr.d_pi1, pr.d_pi2, 0.5)])
    assert [a.name for a in default_assertions(no_demo, margins=(0.1,), relaxations=(), btl=(0.9,))] == [
        "as recorded", "hard comparisons", "comparisons with margin 0.1", "BTL comparisons, P >= 0.9"]


def test_bad_assertions_are_clear_errors():
    pr = _data()
    fs = pr.feasible_set
    with pytest.raises(InputDataError, match="at least one assertion"):
        compare_assertions(fs, pr.c, [])
    with pytest.raises(InputDataError, match="two assertions are named 'optimal expert'"):
        compare_assertions(fs, pr.c, [optimal_expert(), optimal_expert()])
    with pytest.raises(InputDataError, match="expected a finite number >= 0"):
        suboptimal_expert(-1.0)
    with pytest.raises(InputDataError, match="single feasible set"):
        optimal_expert().build(FeasibleSet.stack([fs, fs]))
    # an assertion whose solve fails becomes its row's error; the other rows are kept
    other = Assertion("another space", lambda data: FeasibleSet(RewardSpace.tabular(1, 1, 2)))
    sel = compare_assertions(fs, pr.c, [hard_comparisons(), other], method="lp")
    assert sel.rows[0].error is None and not math.isnan(sel.rows[0].m)
    assert "c: expected shape" in sel.rows[1].error and "got (3, 4, 2)" in sel.rows[1].error
    assert math.isnan(sel.rows[1].m)


def test_btl_assertion_is_the_margin_of_its_probability_and_bands_keep_their_thresholds():
    """A hard label read as a Bradley-Terry label of probability >= q: G1 - G2 >= beta logit(q); the exact LP of that
    margin; rows that are already BTL bands (a recorded probability) keep their thresholds under every assertion."""
    from robrel_torch.auditing.model_selection import btl_comparisons
    from robrel_torch.model.btl import btl_trajectory_rows

    pr = _data(seed=2)
    fs = pr.feasible_set
    a = btl_comparisons(0.8, temperature=2.0)
    out = a.build(fs)
    margin = 2.0 * math.log(0.8 / 0.2)
    assert torch.allclose(out.tc_t, torch.full_like(fs.tc_t, -margin)) and torch.allclose(out.pc_t, torch.full_like(fs.pc_t, -margin))
    ref = comparisons_with_margin(margin).build(fs)
    row = compare_assertions(fs, pr.c, [a], method="lp").rows[0]
    if row.feasible:
        assert row.m == pytest.approx(float(lp_bound(ref, pr.c, "min").value), abs=1e-7)
    # a set with a BTL band: its two rows keep their thresholds
    bands = btl_trajectory_rows(fs_pairs := _pairs(fs), torch.tensor([0.7], dtype=torch.float64), tolerance=0.2)
    with_band = fs.with_feedback(trajectory_comparisons=bands, labels=["p (BTL lower)", "p (BTL upper)"])
    hard = hard_comparisons().build(with_band)
    mT = fs.n_trajectory_comparisons
    assert torch.equal(hard.tc_t[mT:], with_band.tc_t[mT:]) and bool((hard.tc_t[:mT] == 0).all())
    assert fs_pairs is not None
    with pytest.raises(InputDataError, match="probability must be in"):
        btl_comparisons(0.4)
    # the name shows the probability to 12 digits: P >= 0.999999999999 was named "P >= 1", which the option refuses
    assert btl_comparisons(0.999999999999).name == "BTL comparisons, P >= 0.999999999999"
    assert btl_comparisons(0.75).name == "BTL comparisons, P >= 0.75"


def _pairs(fs):
    from robrel_torch import TrajectoryComparisons

    S, A = fs.space.shape[1], fs.space.shape[2]
    idx = fs.tc_preferred[:1].long()
    rej = fs.tc_rejected[:1].long()
    st, ac = (idx // A) % S, idx % A
    rs, ra = (rej // A) % S, rej % A
    return TrajectoryComparisons(st, ac, rs, ra, torch.zeros(1, dtype=torch.float64))
