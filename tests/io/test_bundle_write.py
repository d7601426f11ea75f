"""``write_bundle(path, BundleSpec(...))``: the exact files written, and what reads back."""

import dataclasses

import pytest
import torch

from robrel_torch.errors import InputDataError
from robrel_torch.io import BundleSpec, read_bundle, trajectory_id, write_bundle
from robrel_torch.model.mdp import TabularMDP

MANIFEST = '''format = "robrel-bundle/1"
horizon = 2
states = 2
actions = 2

[reward]
features = "features.csv"
lower = [0.0, -1.0]
upper = 1.0

[environment.road]
transitions = "env_road.csv"
initial_state = 0

[environment."other map"]
transitions = "env_other_map.csv"
initial = [[0, 0.25], [1, 0.75]]

[application]
policy1 = "careful"
policy2 = "logged"
environment = "road"
estimates = [0.25]
reward_models = ["models/theta.csv"]

[[demonstration]]
expert = "logged"
environment = "road"
t = 0.5

[[policy_comparison]]
preferred = "careful"
rejected = "logged"
environment = "road"
t = 0.0

[solver]
method = "pdsm"
iterations = 300
'''


def _spec(**changes) -> BundleSpec:
    P = torch.tensor([[[[0.9, 0.1], [0.0, 1.0]], [[0.5, 0.5], [0.0, 1.0]]]] * 2, dtype=torch.float64)
    road = TabularMDP(P, torch.tensor([1.0, 0.0], dtype=torch.float64))
    other = TabularMDP(P, torch.tensor([0.25, 0.75], dtype=torch.float64))
    pi = torch.tensor([[[1.0, 0.0], [0.5, 0.5]]] * 2, dtype=torch.float64)
    st, ac = torch.tensor([[0, 0], [0, 1]]), torch.tensor([[0, 1], [1, 1]])
    spec = BundleSpec(
        environments={"road": road, "other map": other},
        application={"policy1": "careful", "policy2": "logged", "environment": "road", "estimates": [0.25]},
        policies={"careful": pi}, datasets={"logged": (st, ac)},
        preferences=[{"preferred": trajectory_id("logged", 0), "rejected": trajectory_id("logged", 1), "t": None},
                     {"preferred": "logged-1", "rejected": "logged-0", "t": 0.1, "audit": "monday"}],
        demonstrations=[{"expert": "logged", "environment": "road", "t": 0.5}],
        policy_comparisons=[{"preferred": "careful", "rejected": "logged", "environment": "road", "t": 0.0}],
        features=torch.arange(16, dtype=torch.float64).reshape(2, 2, 2, 2) / 16, lower=[0.0, -1.0], upper=1.0,
        reward_models={"models/theta.csv": torch.tensor([0.5, 0.25])}, solver={"method": "pdsm", "iterations": 300})
    return dataclasses.replace(spec, **changes)


def test_the_files_written(tmp_path):
    root = write_bundle(tmp_path / "b", _spec())
    assert root == tmp_path / "b"
    assert sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()) == [
        "bundle.toml", "env_other_map.csv", "env_road.csv", "features.csv", "models/theta.csv", "policies.csv",
        "preferences.csv", "trajectories.csv"]
    assert (root / "bundle.toml").read_text() == MANIFEST
    assert (root / "preferences.csv").read_text() == "preferred,rejected,t,audit\nlogged-0,logged-1,,\nlogged-1,logged-0,0.1,monday\n"
    assert (root / "trajectories.csv").read_text() == ("dataset,trajectory,step,state,action\nlogged,logged-0,0,0,0\n"
                                                       "logged,logged-0,1,0,1\nlogged,logged-1,0,0,1\nlogged,logged-1,1,1,1\n")
    assert (root / "models/theta.csv").read_text() == "feature,weight\n0,0.5\n1,0.25\n"
    assert (root / "env_road.csv").read_text().splitlines()[:3] == ["step,state,action,next_state,prob",
                                                                    "0,0,0,0,0.9", "0,0,0,1,0.1"]
    assert (root / "features.csv").read_text().splitlines()[1] == "0,0,0,0.0,0.0625"


def test_reads_back(tmp_path):
    spec = _spec()
    b = read_bundle(write_bundle(tmp_path / "b", spec))
    assert (b.H, b.S, b.A) == (2, 2, 2) and list(b.audits) == ["monday"]
    assert torch.equal(b.space.features, spec.features)
    assert b.space.lower.tolist() == [0.0, -1.0] and b.space.upper.tolist() == [1.0, 1.0]
    for name, env in spec.environments.items():
        assert torch.equal(b.environments[name].transitions, env.transitions)
        assert torch.equal(b.environments[name].initial, env.initial)
    assert torch.equal(b.policies["careful"], spec.policies["careful"])
    assert all(torch.equal(x, y) for x, y in zip(b.datasets["logged"], spec.datasets["logged"]))
    assert b.trajectory_ids == {"logged": ("logged-0", "logged-1")}
    assert b.audits["monday"].tc_t.tolist() == [0.0, 0.1]  # an empty t is 0
    assert b.estimates == (0.25,) and b.solver == {"method": "pdsm", "iterations": 300}
    (src, theta), = b.reward_models
    assert src == "models/theta.csv" and theta.tolist() == [0.5, 0.25]


def test_minimal_spec_and_tabular_models(tmp_path):
    """No environment (shape given), a dataset as both policies, a tabular reward model; no [reward], no [solver]."""
    st = torch.tensor([[1, 0, 2]])
    spec = BundleSpec(environments={}, application={"policy1": "d", "policy2": "d"}, datasets={"d": (st, st % 2)},
                      reward_models={"r.csv": torch.full((3, 3, 2), 0.5)}, shape=(3, 3, 2))
    root = write_bundle(tmp_path / "b", spec)
    assert (root / "bundle.toml").read_text() == ('format = "robrel-bundle/1"\nhorizon = 3\nstates = 3\nactions = 2\n\n'
                                                  '[application]\npolicy1 = "d"\npolicy2 = "d"\n'
                                                  'reward_models = ["r.csv"]\n')
    b = read_bundle(root)
    assert torch.equal(b.c, torch.zeros(3, 3, 2, dtype=torch.float64))
    assert torch.equal(b.reward_models[0][1], torch.full((18,), 0.5, dtype=torch.float64))


def test_spec_errors(tmp_path):
    with pytest.raises(InputDataError, match=r"give shape=\(H, S, A\) or at least one environment"):
        write_bundle(tmp_path / "a", BundleSpec(environments={}, application={}))
    with pytest.raises(InputDataError, match="non-finite number nan"):
        write_bundle(tmp_path / "b", _spec(solver={"step_size": float("nan")}))
    with pytest.raises(InputDataError, match="cannot write dict to TOML"):
        write_bundle(tmp_path / "c", _spec(solver={"x": {}}))
    with pytest.raises(dataclasses.FrozenInstanceError):
        _spec().shape = (1, 1, 1)
