"""robrel_torch.io.bundle: the Bundle record (its objective c and digest) and the format's fixed names."""

import dataclasses
import hashlib

import pytest
import torch

from robrel_torch.io import read_bundle
from robrel_torch.io.bundle import (DEFAULT_AUDIT, FORMAT, MANIFEST, MAX_REWARD_ENTRIES, MAX_TRANSITION_ENTRIES,
                                    POLICIES, PREFERENCES, TRAJECTORIES, Bundle)
from robrel_torch.model.rewards import RewardSpace


def test_fixed_names_are_the_documented_contract():
    # docs/bundle-format.md names these files and the format string
    assert (FORMAT, MANIFEST, TRAJECTORIES, POLICIES, PREFERENCES, DEFAULT_AUDIT) == (
        "robrel-bundle/1", "bundle.toml", "trajectories.csv", "policies.csv", "preferences.csv", "default")
    assert MAX_REWARD_ENTRIES == 2 ** 26 and MAX_TRANSITION_ENTRIES == 2 ** 28


def test_c_is_d1_minus_d2_of_the_written_objects(problem):
    b = read_bundle(problem.path)
    # reference: the conftest's loop-based empirical occupancy and the environment's exact one
    torch.testing.assert_close(b.c, problem.d1 - problem.d2, atol=1e-12, rtol=0)  # float64 round trip via repr
    assert (b.H, b.S, b.A) == problem.shape


def test_digest_is_sha256_over_the_files(problem):
    b = read_bundle(problem.path)
    h = hashlib.sha256()
    for p in sorted(q for q in problem.path.rglob("*") if q.is_file()):
        h.update(p.relative_to(problem.path).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    assert b.digest() == h.hexdigest()


def test_frozen_and_defaults(tmp_path):
    z = torch.zeros(1, 2, 2, dtype=torch.float64)
    d1 = z.clone()
    d1[0, 0, 1] = 1.0
    b = Bundle(tmp_path, 1, 2, 2, RewardSpace.tabular(1, 2, 2), {}, {}, {}, {}, {}, d1, z, (0.5,), (), {})
    assert b.application == "policy" and b.loss is None and b.temperature == 1.0
    assert b.linear_feedback is None and b.demonstrations == () and b.has_trajectories is False
    assert torch.equal(b.c, d1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        b.H = 2
