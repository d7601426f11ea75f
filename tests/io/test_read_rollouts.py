"""robrel_torch.io.read_rollouts: trajectories.csv, policies.csv and occupancies, against hand-built tensors,
a numpy count and a numpy forward pass."""


import numpy as np
import pytest
import torch

from robrel_torch.errors import InputDataError
from robrel_torch.io.read_rollouts import Occupancies, read_policies, read_trajectories
from robrel_torch.testing import random_mdp
from np_reference import write_csv as _write

H, S, A = 2, 3, 2


TRAJ = ["dataset", "trajectory", "step", "state", "action"]
POL = ["policy", "step", "state", "action", "prob"]


def test_trajectories_in_file_order_steps_in_any_order(tmp_path):
    p = _write(tmp_path / "trajectories.csv", TRAJ, [
        ("d", "t1", 1, 2, 1), ("d", "t1", 0, 0, 0), ("e", "u", 0, 1, 1), ("d", "t2", 0, 2, 0), ("e", "u", 1, 1, 0),
        ("d", "t2", 1, 0, 1)])
    datasets, ids, index = read_trajectories(p, H, S, A)
    assert list(datasets) == ["d", "e"] and ids == {"d": ("t1", "t2"), "e": ("u",)}
    assert datasets["d"][0].tolist() == [[0, 2], [2, 0]] and datasets["d"][1].tolist() == [[0, 1], [0, 1]]
    assert datasets["e"][0].tolist() == [[1, 1]] and datasets["e"][1].tolist() == [[1, 0]]
    assert index == {"t1": ("d", 0), "t2": ("d", 1), "u": ("e", 0)}


@pytest.mark.parametrize("rows,msg", [
    ([("d", "t", 0, 0, 0), ("d", "t", 0, 1, 0)], r"row 3, column 'step': trajectory 't' has step 0 twice \(first in row 2\)"),
    ([("d", "t", 0, 0, 0)], r"row 2, column 'step': trajectory 't' lacks step\(s\) 1"),
    ([("d", "t", 0, 0, 0), ("e", "t", 1, 0, 0)], r"row 3, column 'trajectory': trajectory id 't' is already used in "
                                                 r"dataset 'd' \(row 2\)"),
    ([("d", "t", 0, 3, 0), ("d", "t", 1, 0, 0)], r"row 2, column 'state': state 3 is out of range 0\.\.2"),
    ([("d", "t", 2, 0, 0)], r"row 2, column 'step': step 2 is out of range 0\.\.1"),
])
def test_trajectory_errors(tmp_path, rows, msg):
    p = _write(tmp_path / "trajectories.csv", TRAJ, rows)
    with pytest.raises(InputDataError, match=rf"^trajectories\.csv {msg}"):
        read_trajectories(p, H, S, A)


def _policy_rows(name, pi):
    return [(name, h, s, a, repr(float(pi[h, s, a]))) for h in range(H) for s in range(S) for a in range(A)
            if pi[h, s, a] > 0]


def test_policies_equal_the_written_tensors(tmp_path):
    rng = np.random.default_rng(0)
    pi = rng.random((H, S, A))
    pi /= pi.sum(-1, keepdims=True)
    det = np.zeros((H, S, A))
    det[..., 1] = 1.0  # zero-probability rows may be left out
    p = _write(tmp_path / "policies.csv", POL, _policy_rows("pi", pi) + _policy_rows("det", det))
    pols = read_policies(p, H, S, A)
    assert list(pols) == ["pi", "det"]
    np.testing.assert_array_equal(pols["pi"].numpy(), pi)
    np.testing.assert_array_equal(pols["det"].numpy(), det)


def test_policy_errors(tmp_path):
    det = np.zeros((H, S, A))
    det[..., 0] = 1.0
    rows = _policy_rows("p", det)
    cases = [
        (rows + [("p", 0, 0, 0, 1)], r"row 8: duplicate \(policy, step, state, action\) = \('p', 0, 0, 0\); first given "
                                     r"in row 2"),
        ([r for r in rows if (r[1], r[2]) != (1, 2)], r"row 2, column 'prob': policy 'p', step 1, state 2: no rows"),
        ([("p", 0, 0, 0, "0.5")] + rows[1:], r"row 2, column 'prob': policy 'p', step 0, state 0: probabilities sum to 0\.5"),
        ([("p", 0, 0, 0, "-1")] + rows[1:], r"row 2, column 'prob': expected a non-negative probability"),
    ]
    for rs, msg in cases:
        p = _write(tmp_path / "policies.csv", POL, rs)
        with pytest.raises(InputDataError, match=rf"^policies\.csv {msg}"):
            read_policies(p, H, S, A)


def _np_occupancy(P, mu, pi):
    d = np.zeros(pi.shape)
    rho = mu.copy()
    for h in range(pi.shape[0]):
        d[h] = rho[:, None] * pi[h]
        rho = np.einsum("sa,sat->t", d[h], P[h])
    return d


def test_occupancies_empirical_and_exact():
    env = random_mdp(S, A, H, generator=torch.Generator().manual_seed(0))
    st = torch.tensor([[0, 1], [0, 2], [1, 1]])
    ac = torch.tensor([[1, 0], [1, 1], [0, 0]])
    pi = torch.full((H, S, A), 0.5, dtype=torch.float64)
    occ = Occupancies((H, S, A), {"logs": (st, ac)}, {"unif": pi}, {"main": env}, ("trajectories.csv",))
    want = np.zeros((H, S, A))
    for i in range(3):
        for h in range(H):
            want[h, st[i, h], ac[i, h]] += 1 / 3
    np.testing.assert_allclose(occ.of("logs", "application.policy1", None, "e").numpy(), want, atol=1e-15)
    np.testing.assert_allclose(occ.of("unif", "k", "main", "e").numpy(),
                               _np_occupancy(env.transitions.numpy(), env.initial.numpy(), pi.numpy()), atol=1e-12)
    assert occ.of("logs", "k", None, "e") is occ.of("logs", "k2", None, "e")  # computed once
    with pytest.raises(InputDataError, match=r"^bundle\.toml: env\.key: missing required key \('unif' is a policy"):
        occ.of("unif", "k", None, "env.key")
    with pytest.raises(InputDataError, match=r"^bundle\.toml: k: unknown dataset or policy 'x' \(known: logs, unif; "
                                             r"read from: trajectories\.csv\)"):
        occ.of("x", "k", None, "e")
    assert occ.environment({"environment": "main"}, "t", True) == "main"
    assert occ.environment({}, "t", False) is None
    with pytest.raises(InputDataError, match=r"^bundle\.toml: t\.environment: missing required key"):
        occ.environment({}, "t", True)
    with pytest.raises(InputDataError, match=r"t\.environment: unknown environment 'moon' \(known: main\)"):
        occ.environment({"environment": "moon"}, "t", True)
    with pytest.raises(InputDataError, match=r"^policies\.csv: policy 'logs' is also a dataset"):
        Occupancies((H, S, A), {"logs": (st, ac)}, {"logs": pi}, {}, ())
