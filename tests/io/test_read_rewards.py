"""robrel_torch.io.read_rewards: the [reward] table, features CSVs and reward-model CSVs, against tensors
written by hand (and a least-squares solve for a tabular model mapped onto features)."""

import itertools

import numpy as np
import pytest
import torch

from robrel_torch.errors import InputDataError
from robrel_torch.io.read_rewards import read_features, read_reward_model, read_reward_space
from robrel_torch.model.rewards import RewardSpace
from np_reference import write_csv as _write

H, S, A = 2, 3, 2


def _full_features(path, phi):
    k = phi.shape[-1]
    _write(path, ["step", "state", "action"] + [f"f{i}" for i in range(k)],
           [(h, s, a, *map(repr, phi[h, s, a].tolist())) for h, s, a in itertools.product(range(H), range(S), range(A))])


def test_full_and_state_features(tmp_path):
    phi = np.random.default_rng(0).random((H, S, A, 3))
    _full_features(tmp_path / "phi.csv", phi)
    np.testing.assert_array_equal(read_features(tmp_path, "phi.csv", "reward.features", H, S, A).numpy(), phi)
    st = np.random.default_rng(1).random((S, 2))
    _write(tmp_path / "s.csv", ["state", "f1", "f0"], [(s, repr(float(st[s, 1])), repr(float(st[s, 0]))) for s in range(S)])
    got = read_features(tmp_path, "s.csv", "k", H, S, A).numpy()
    np.testing.assert_array_equal(got, np.broadcast_to(st[None, :, None, :], (H, S, A, 2)))  # columns by name


def test_feature_errors(tmp_path):
    _write(tmp_path / "a.csv", ["state", "g"], [(s, 1) for s in range(S)])
    with pytest.raises(InputDataError, match=r"^a\.csv row 1, column 'g': unknown column"):
        read_features(tmp_path, "a.csv", "k", H, S, A)
    _write(tmp_path / "b.csv", ["state", "f0", "f2"], [(s, 1, 1) for s in range(S)])
    with pytest.raises(InputDataError, match=r"^b\.csv row 1: feature columns must be f0\.\.f1 without gaps; missing f1"):
        read_features(tmp_path, "b.csv", "k", H, S, A)
    _write(tmp_path / "c.csv", ["state", "f0"], [(0, 1), (1, 1)])
    with pytest.raises(InputDataError, match=r"^c\.csv: no row for state 2; every one must be covered"):
        read_features(tmp_path, "c.csv", "k", H, S, A)
    _write(tmp_path / "d.csv", ["state", "f0"], [(0, 1), (1, 1), (1, 2), (2, 0)])
    with pytest.raises(InputDataError, match=r"^d\.csv row 4: duplicate state \(1,\); first given in row 3"):
        read_features(tmp_path, "d.csv", "k", H, S, A)
    _write(tmp_path / "e.csv", ["step", "state", "f0"], [(0, 0, 1)])
    with pytest.raises(InputDataError, match=r"^e\.csv row 1: missing column 'action'"):
        read_features(tmp_path, "e.csv", "k", H, S, A)
    _write(tmp_path / "f.csv", ["state", "f0"], [(0, "x"), (1, 1), (2, 1)])
    with pytest.raises(InputDataError, match=r"^f\.csv row 2, column 'f0': expected a finite feature value, got 'x'"):
        read_features(tmp_path, "f.csv", "k", H, S, A)


def test_reward_space_tabular_and_linear(tmp_path):
    sp = read_reward_space({}, tmp_path, H, S, A)
    assert sp.is_tabular and sp.dim == H * S * A
    assert float(sp.lower.min()) == 0.0 and float(sp.upper.max()) == 1.0
    sp = read_reward_space({"reward": {"lower": -2, "upper": 0.5}}, tmp_path, H, S, A)
    assert float(sp.lower.min()) == float(sp.lower.max()) == -2.0 and float(sp.upper.max()) == 0.5
    phi = np.random.default_rng(2).random((H, S, A, 2))
    _full_features(tmp_path / "phi.csv", phi)
    sp = read_reward_space({"reward": {"features": "phi.csv", "lower": [0, -1], "upper": 3}}, tmp_path, H, S, A)
    assert not sp.is_tabular and sp.dim == 2
    assert sp.lower.tolist() == [0.0, -1.0] and sp.upper.tolist() == [3.0, 3.0]
    np.testing.assert_array_equal(sp.features.numpy(), phi)


def test_reward_space_errors(tmp_path):
    with pytest.raises(InputDataError, match=r"^bundle\.toml: reward\.lower: lower 2\.0 exceeds upper 1\.0$"):
        read_reward_space({"reward": {"lower": 2}}, tmp_path, H, S, A)
    with pytest.raises(InputDataError, match=r"reward\.upper: a list needs feature rewards"):
        read_reward_space({"reward": {"upper": [1, 2]}}, tmp_path, H, S, A)
    with pytest.raises(InputDataError, match=r"reward\.colour: unknown key"):
        read_reward_space({"reward": {"colour": 1}}, tmp_path, H, S, A)
    _full_features(tmp_path / "phi.csv", np.ones((H, S, A, 2)))
    with pytest.raises(InputDataError, match=r"reward\.lower: expected 2 entries \(one per feature\), got 3"):
        read_reward_space({"reward": {"features": "phi.csv", "lower": [0, 0, 0]}}, tmp_path, H, S, A)
    with pytest.raises(InputDataError, match=r"reward\.lower: lower 0\.5 exceeds upper 0\.25 \(feature 1\)"):
        read_reward_space({"reward": {"features": "phi.csv", "lower": [0, 0.5], "upper": [1, 0.25]}}, tmp_path, H, S, A)
    with pytest.raises(InputDataError, match=r"^bundle\.toml: reward: rewards reach 1e\+300 in magnitude, beyond 1e\+12"):
        read_reward_space({"reward": {"features": "phi.csv", "upper": [1, 1e300]}}, tmp_path, H, S, A)
    with pytest.raises(InputDataError, match=r"reward\.upper\[1\]: expected a number"):
        read_reward_space({"reward": {"features": "phi.csv", "upper": [1, "x"]}}, tmp_path, H, S, A)


def test_reward_model_weights_and_tabular(tmp_path):
    phi = np.random.default_rng(3).random((H, S, A, 3))
    space = RewardSpace.linear(torch.as_tensor(phi))
    _write(tmp_path / "w.csv", ["feature", "weight"], [(2, "0.5"), (0, "-1"), (1, "0.25")])
    assert read_reward_model(tmp_path, "w.csv", "k", space).tolist() == [-1.0, 0.25, 0.5]
    # a tabular reward in the features' span maps to its theta; reference: numpy least squares
    theta = np.array([0.3, -0.2, 0.7])
    r = phi @ theta
    _write(tmp_path / "r.csv", ["step", "state", "action", "reward"],
           [(h, s, a, repr(float(r[h, s, a]))) for h, s, a in itertools.product(range(H), range(S), range(A))])
    got = read_reward_model(tmp_path, "r.csv", "k", space).numpy()
    want = np.linalg.lstsq(phi.reshape(-1, 3), r.reshape(-1), rcond=None)[0]
    np.testing.assert_allclose(got, want, atol=1e-9)  # a well-conditioned 12x3 solve in float64
    tab = RewardSpace.tabular(H, S, A)
    np.testing.assert_array_equal(read_reward_model(tmp_path, "r.csv", "k", tab).numpy(), r.reshape(-1))


def test_reward_model_errors(tmp_path):
    phi = np.random.default_rng(4).random((H, S, A, 2))
    space, tab = RewardSpace.linear(torch.as_tensor(phi)), RewardSpace.tabular(H, S, A)
    _write(tmp_path / "w.csv", ["feature", "weight"], [(0, 1)])
    with pytest.raises(InputDataError, match=r"^w\.csv: no row for feature 1"):
        read_reward_model(tmp_path, "w.csv", "k", space)
    with pytest.raises(InputDataError, match=r"^w\.csv row 1: columns feature, weight describe a feature reward"):
        read_reward_model(tmp_path, "w.csv", "k", tab)
    _write(tmp_path / "w2.csv", ["feature", "weight"], [(0, 1), (0, 2)])
    with pytest.raises(InputDataError, match=r"^w2\.csv row 3, column 'feature': feature 0 given twice \(first in row 2\)"):
        read_reward_model(tmp_path, "w2.csv", "k", space)
    _write(tmp_path / "x.csv", ["step", "state", "reward"], [(0, 0, 1)])
    with pytest.raises(InputDataError, match=r"^x\.csv row 1: missing column\(s\) action; expected columns step, "
                                             r"state, action, reward or feature, weight"):
        read_reward_model(tmp_path, "x.csv", "k", space)
    _write(tmp_path / "p.csv", ["step", "state", "action", "reward"], [(0, 0, 0, 1)])
    with pytest.raises(InputDataError, match=r"^p\.csv: no row for \(step, state, action\) \(0, 0, 1\)"):
        read_reward_model(tmp_path, "p.csv", "k", tab)
    rng = np.random.default_rng(5)  # a generic tabular reward is outside a 2-feature span
    _write(tmp_path / "o.csv", ["step", "state", "action", "reward"],
           [(h, s, a, rng.random()) for h, s, a in itertools.product(range(H), range(S), range(A))])
    with pytest.raises(InputDataError, match=r"^o\.csv: "):
        read_reward_model(tmp_path, "o.csv", "k", space)
