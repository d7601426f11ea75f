"""robrel_torch.io.generated_bundle: a generated many-audit bundle reads back, is deterministic, and every audit
is non-empty, checked by an exact LP feasibility problem in scipy HiGHS.

The LP: variables r (H S A) in the bundle's box [0, 1] and, per demonstration, a value function V (H, S) with
``V_h(s) >= r(h, s, a) + sum_s' P_h(s' | s, a) V_{h+1}(s')`` (so ``mu . V_0 >= J*(r)``), and the rows
``mu . V_0 - <d_E, r> <= t`` (demonstrations), ``G(rej) - G(pref) <= t``, ``<coef, r> <= t``: feasible iff some
reward explains every label.
"""

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from robrel_torch.errors import InputDataError
from robrel_torch.io import read_bundle
from robrel_torch.io.bundle_paths import bundle_digest
from robrel_torch.io.generated_bundle import audit_name, write_many_audits

H, S, A = 3, 3, 2


def _feasible_by_highs(fs) -> bool:
    n_r = H * S * A
    nd = fs.n_demonstrations
    n = n_r + nd * H * S
    rows, rhs = [], []
    for d in range(nd):
        P, mu = fs.demo_transitions[d].numpy(), fs.demo_initial[d].numpy()
        off = n_r + d * H * S
        for h in range(H):
            for s in range(S):
                for a in range(A):
                    row = np.zeros(n)
                    row[(h * S + s) * A + a] = 1.0
                    row[off + h * S + s] -= 1.0
                    if h + 1 < H:
                        row[off + (h + 1) * S: off + (h + 2) * S] += P[h, s, a]
                    rows.append(row)
                    rhs.append(0.0)
        row = np.zeros(n)
        row[off: off + S] = mu
        row[:n_r] -= fs.demo_expert[d].numpy().reshape(-1)
        rows.append(row)
        rhs.append(float(fs.demo_t[d]))
    for i in range(fs.n_trajectory_comparisons):
        row = np.zeros(n)
        np.add.at(row, fs.tc_rejected[i].numpy(), 1.0)
        np.add.at(row, fs.tc_preferred[i].numpy(), -1.0)
        rows.append(row)
        rhs.append(float(fs.tc_t[i]))
    for i in range(fs.n_policy_comparisons):
        row = np.zeros(n)
        row[:n_r] = fs.pc_coef[i].numpy().reshape(-1)
        rows.append(row)
        rhs.append(float(fs.pc_t[i]))
    bounds = [(0.0, 1.0)] * n_r + [(None, None)] * (nd * H * S)
    res = linprog(np.zeros(n), A_ub=np.array(rows), b_ub=np.array(rhs), bounds=bounds, method="highs")
    return res.status == 0


def test_audits_read_back_sized_and_non_empty(tmp_path):
    path = write_many_audits(tmp_path / "g", 3, S=S, A=A, H=H, comparisons=(2, 4), trajectories=12, seed=1,
                             solver={"method": "lp"})
    b = read_bundle(path)
    assert list(b.audits) == [audit_name(i) for i in range(3)] == ["a0000", "a0001", "a0002"]
    assert b.solver["method"] == "lp" and (b.H, b.S, b.A) == (H, S, A)
    assert len(b.demonstrations) == 2 and len(b.policy_comparisons) == 2
    assert set(b.datasets) == {"expert0", "expert1", "logs"} and b.datasets["logs"][0].shape == (12, H)
    for fs in b.audits.values():
        assert 2 <= fs.n_trajectory_comparisons <= 4
        assert fs.n_demonstrations == 2 and fs.n_policy_comparisons == 2
        assert _feasible_by_highs(fs)


def test_reference_lp_detects_an_empty_set(tmp_path):
    # the LP above must be able to say "empty": lower one audit's thresholds far below any return gap
    b = read_bundle(write_many_audits(tmp_path / "g", 1, S=S, A=A, H=H, comparisons=(2, 2), trajectories=12))
    fs = b.audits["a0000"]
    assert not _feasible_by_highs(fs.with_thresholds(torch.full((fs.n_constraints,), -10.0 * H, dtype=torch.float64)))


def test_deterministic_in_seed(tmp_path):
    a = write_many_audits(tmp_path / "a", 2, S=S, A=A, H=H, trajectories=12, seed=5)
    b = write_many_audits(tmp_path / "b", 2, S=S, A=A, H=H, trajectories=12, seed=5)
    c = write_many_audits(tmp_path / "c", 2, S=S, A=A, H=H, trajectories=12, seed=6)
    assert bundle_digest(a) == bundle_digest(b) != bundle_digest(c)


@pytest.mark.parametrize("n,comparisons,match", [
    (0, (1, 2), "n_audits must be a positive integer, got 0"),
    (2, (0, 2), "need n_audits >= 1 and 1 <= lo <= hi"),
    (2, (3, 2), "need n_audits >= 1 and 1 <= lo <= hi"),
    (2.5, (1, 2), "n_audits must be a positive integer, got 2.5"),
    (2, (1.0, 2), r"comparisons must be \(lo, hi\), two integers"),
    (2, 3, r"comparisons must be \(lo, hi\), two integers"),
])
def test_bad_arguments(tmp_path, n, comparisons, match):
    with pytest.raises(InputDataError, match=match):
        write_many_audits(tmp_path / "x", n, comparisons=comparisons)


@pytest.mark.parametrize("kw, match", [
    ({"S": 0}, "write_many_audits: S must be a positive integer"),
    ({"H": None}, "write_many_audits: H must be a positive integer"),
    ({"demonstrations": -1}, "write_many_audits: demonstrations must be an integer >= 0"),
    ({"slack": float("nan")}, "write_many_audits: slack must be a finite number >= 0"),
    ({"expert_noise": 2.0}, r"write_many_audits: expert_noise must be a finite number in \[0, 1\]"),
    ({"seed": "0"}, "write_many_audits: seed must be an integer in"),
])
def test_bad_sizes_and_seeds(tmp_path, kw, match):
    """A negative size reached torch ("Trying to create tensor with negative dimension -1"), a string seed
    `manual_seed` ("expected a long, but got str")."""
    with pytest.raises(InputDataError, match=match):
        write_many_audits(tmp_path / "x", 2, **kw)
    with pytest.raises(InputDataError, match="write_many_audits: path: expected a path"):
        write_many_audits(None, 2)
