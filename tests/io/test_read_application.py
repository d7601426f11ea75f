"""[application] (io/read_application.py): kind "policy" (the default, unchanged), "trajectory" and "reward", and
errors naming the key."""

import pytest
import torch

from robrel_torch import InputDataError
from robrel_torch.io import BundleSpec, read_bundle, trajectory_id, write_bundle
from robrel_torch.model.trajectory_occupancy import trajectory_occupancy

from conftest import Problem


def test_kind_policy_is_the_default_and_reads_the_same(tmp_path):
    p = Problem(tmp_path / "b")
    plain = read_bundle(p.path)
    toml = p.path / "bundle.toml"
    toml.write_text(toml.read_text().replace("[application]\n", '[application]\nkind = "policy"\n', 1))
    explicit = read_bundle(p.path)
    assert plain.application == explicit.application == "policy" and plain.loss is None
    assert torch.equal(plain.d1, explicit.d1) and torch.equal(plain.d2, explicit.d2)
    assert plain.estimates == explicit.estimates and plain.reward_models[0][0] == explicit.reward_models[0][0]


def _trajectory_kind(p, w1="logs-0", w2="logs-3"):
    text = (p.path / "bundle.toml").read_text()
    start = text.index("[application]")
    end = text.index("\n[", start + 1) if "\n[" in text[start + 1:] else len(text)
    app = (f'[application]\nkind = "trajectory"\ntrajectory1 = "{w1}"\ntrajectory2 = "{w2}"\n'
           'estimates = [0.1]\nreward_models = ["models/r.csv"]\n')
    (p.path / "bundle.toml").write_text(text[:start] + app + text[end:])


def test_kind_trajectory_gives_the_indicator_occupancies(tmp_path):
    p = Problem(tmp_path / "b")
    _trajectory_kind(p)
    b = read_bundle(p.path)
    assert b.application == "trajectory" and b.estimates == (0.1,)
    assert torch.equal(b.d1, trajectory_occupancy(p.st[0], p.ac[0], p.shape))
    assert torch.equal(b.d2, trajectory_occupancy(p.st[3], p.ac[3], p.shape))
    assert set(b.audits) == set(p.audit_names)  # the feedback is read as before


def _reward_bundle(path, application):
    H, S, A = 1, 2, 1
    st = torch.tensor([[0], [1]])
    return write_bundle(path, BundleSpec(
        environments={}, application=application, datasets={"d": (st, torch.zeros_like(st))},
        preferences=[{"preferred": trajectory_id("d", 0), "rejected": trajectory_id("d", 1), "t": 0.0}],
        reward_models={"r.csv": torch.tensor([0.2, 0.4]).reshape(H, S, A)}, shape=(H, S, A)))


def test_kind_reward_reads_the_loss_and_the_reward_models(tmp_path):
    b = read_bundle(_reward_bundle(tmp_path / "b", {"kind": "reward", "loss": "linf"}))
    assert b.application == "reward" and b.loss == "linf" and b.estimates == ()
    assert torch.equal(b.c, torch.zeros(1, 2, 1, dtype=torch.float64))
    assert torch.allclose(b.reward_models[0][1], torch.tensor([0.2, 0.4], dtype=torch.float64))


@pytest.mark.parametrize("application,needle", [
    ({"kind": "rewards", "loss": "linf"}, 'application.kind: expected "policy", "trajectory" or "reward", got \'rewards\''),
    ({"kind": "reward"}, "application.loss: missing required key"),
    ({"kind": "reward", "loss": "l2"}, 'application.loss: expected "linf" (the only loss implemented), got \'l2\''),
    ({"kind": "reward", "loss": "linf", "estimates": [0.1]},
     'application.estimates: kind "reward" audits rewards, not numbers'),
    ({"kind": "reward", "loss": "linf", "policy1": "x"}, "application.policy1: unknown key; allowed keys: kind, loss, "
                                                         "reward_models"),
    ({"kind": "trajectory", "trajectory1": "d-0"}, "application.trajectory2: missing required key"),
    ({"kind": "trajectory", "trajectory1": "d-0", "trajectory2": "w9"},
     "application.trajectory2: unknown trajectory 'w9' (not in trajectories.csv)"),
    ({"kind": "trajectory", "trajectory1": "d-0", "trajectory2": "d-1", "environment": "e"},
     "application.environment: unknown key"),
    ({"kind": 3, "loss": "linf"}, "application.kind: expected a non-empty string, got 3"),
])
def test_bad_application_tables_name_the_key(tmp_path, application, needle):
    path = _reward_bundle(tmp_path / "b", application)
    with pytest.raises(InputDataError) as err:
        read_bundle(path)
    assert str(err.value).startswith("bundle.toml: ") and needle in str(err.value)


def test_trajectory_kind_without_trajectories_csv(tmp_path):
    path = _reward_bundle(tmp_path / "b", {"kind": "trajectory", "trajectory1": "d-0", "trajectory2": "d-1"})
    (path / "trajectories.csv").unlink()
    (path / "preferences.csv").unlink()
    with pytest.raises(InputDataError, match=r"application.trajectory1: unknown trajectory 'd-0' "
                                             r"\(trajectories.csv is absent\)"):
        read_bundle(path)
