"""ConstraintTensors: every generic operation is a loop over the fields, checked field by field.

References are written out per field from the definitions (padding with zeros, concatenation,
threshold shifts, masks), never by calling the operation under test again; values are compared
with the single sets' own values (1e-12: the same sums in another order).
"""

import dataclasses

import pytest
import torch

from robrel_torch import FeasibleSet, InputDataError
from robrel_torch.model.constraint_tensors import BLOCKS, ConstraintTensors, default_labels
from robrel_torch.testing import random_problem


def _sets(features=3):
    """Three single sets with one shared demonstration and different numbers of everything else."""
    base = random_problem(4, 2, 3, seed=0, features=features, demonstrations=1, trajectory_comparisons=0,
                          policy_comparisons=0).feasible_set
    out = []
    for s, (mT, mP, mL) in enumerate([(2, 1, 3), (4, 0, 1), (0, 2, 0)]):
        other = random_problem(4, 2, 3, seed=10 + s, features=features, demonstrations=0, trajectory_comparisons=mT,
                               policy_comparisons=mP, linear_feedback=mL).feasible_set
        out.append(base.concat(other))
    return out


def test_fields_describe_every_block_once():
    fs = dataclasses.fields(ConstraintTensors)
    assert {f.metadata["block"] for f in fs} == {b.name for b in BLOCKS}
    for b in BLOCKS:
        roles = [f.metadata["role"] for f in fs if f.metadata["block"] == b.name]
        assert roles.count("threshold") == 1, b
        assert all(f.name.startswith(b.name + "_") for f in fs if f.metadata["block"] == b.name)
    assert ConstraintTensors.field_names() == tuple(f.name for f in fs)
    assert default_labels((1, 0, 2, 1)) == ("demonstration 1", "policy comparison 1", "policy comparison 2",
                                            "linear feedback 1")


def test_stack_pads_with_null_rows_and_indexing_returns_each_set():
    sets = _sets()
    batch = FeasibleSet.stack(sets)
    counts = [s.counts for s in sets]
    most = [max(c[i] for c in counts) for i in range(4)]
    assert batch.counts == tuple(most) and batch.batch_shape == (3,)
    for f in dataclasses.fields(ConstraintTensors):
        x = getattr(batch.tensors, f.name)
        shared = f.metadata["block"] == "demo"
        for b, s in enumerate(sets):
            own = getattr(s.tensors, f.name)
            if shared:
                assert torch.equal(x, own), f.name  # one copy, equal in every set
                continue
            n = own.shape[0]
            assert torch.equal(x[b, :n].to(own.dtype), own), f.name  # its rows, then zeros
            assert bool((x[b, n:] == 0).all()), f.name
            item = getattr(batch[b].tensors, f.name)
            assert item.shape == own.shape and torch.equal(item.to(own.dtype), own), f.name
        assert batch[1].labels == sets[1].labels
    g = torch.Generator().manual_seed(1)
    theta = torch.rand(5, 3, 3, generator=g, dtype=torch.float64)
    vals = batch.values(theta)
    for b, s in enumerate(sets):
        real = torch.tensor([lab is not None for lab in batch.constraint_labels(b)])
        assert int(real.sum()) == s.n_constraints
        torch.testing.assert_close(vals[:, b][:, real], s.values(theta[:, b]), rtol=0, atol=1e-12)
        assert bool((vals[:, b][:, ~real] == 0).all())  # padding rows are exactly 0 <= 0
        torch.testing.assert_close(batch[b].values(theta[:, b]), s.values(theta[:, b]), rtol=0, atol=1e-12)
    labels = batch.constraint_labels(2)
    assert labels[-most[3]:] == (None,) * most[3]  # set 2 has no linear feedback: all padding


def test_concat_thresholds_to_select_are_fieldwise():
    a, b, _ = _sets()
    cat = a.concat(b.without_demonstrations())
    for f in dataclasses.fields(ConstraintTensors):
        x, y = getattr(a.tensors, f.name), getattr(b.without_demonstrations().tensors, f.name)
        assert torch.equal(getattr(cat.tensors, f.name), torch.cat([x, y])), f.name
    n = a.n_constraints
    delta = torch.arange(n, dtype=torch.float64) / 10
    shifted = a.with_thresholds(delta)
    torch.testing.assert_close(shifted.tensors.thresholds(), a.tensors.thresholds() + delta, rtol=0, atol=0)
    for f in dataclasses.fields(ConstraintTensors):
        if f.metadata["role"] != "threshold":
            assert getattr(shifted.tensors, f.name) is getattr(a.tensors, f.name)
    single = a.to(dtype=torch.float32)
    for f in dataclasses.fields(ConstraintTensors):
        x, y = getattr(a.tensors, f.name), getattr(single.tensors, f.name)
        want = x.to(torch.float32) if x.is_floating_point() else x
        assert y.dtype == want.dtype and torch.equal(y, want), f.name
    keep = torch.tensor([i % 2 == 1 for i in range(n)])
    sub = a.select(keep)
    theta = torch.rand(4, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    torch.testing.assert_close(sub.values(theta), a.values(theta)[:, keep], rtol=0, atol=1e-12)
    assert sub.labels == tuple(lab for lab, k in zip(a.labels, keep.tolist()) if k)


def test_without_demonstrations_keeps_the_linear_rows():
    batch = FeasibleSet.stack(_sets())
    lin = batch.without_demonstrations()
    assert lin.n_demonstrations == 0 and lin.counts[1:] == batch.counts[1:]
    assert lin.block_sizes == tuple((0, *bs[1:]) for bs in batch.block_sizes)
    assert lin.labels[0] == batch.labels[0][1:]
    theta = torch.rand(3, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    torch.testing.assert_close(lin.values(theta), batch.values(theta)[:, 1:], rtol=0, atol=0)
    assert lin[0].labels == batch[0].labels[1:]


def test_from_tensors_checks_shapes_and_tensors_are_read_only():
    fs = _sets()[0]
    bad = dataclasses.replace(fs.tensors, lf_coef=fs.lf_coef[:, :2])
    with pytest.raises(InputDataError, match=r"lf_coef has shape \(3, 2\), expected \(3, 3\)"):
        FeasibleSet.from_tensors(fs.space, bad)
    with pytest.raises(InputDataError, match="tc_preferred has dtype"):
        FeasibleSet.from_tensors(fs.space, dataclasses.replace(fs.tensors, tc_preferred=fs.tc_preferred.double()))
    with pytest.raises(InputDataError, match="expected 7 labels, got 1"):
        FeasibleSet.from_tensors(fs.space, fs.tensors, ["x"])
    same = FeasibleSet.from_tensors(fs.space, fs.tensors)
    assert same.labels == default_labels(fs.counts) and same.tensors is fs.tensors
    with pytest.raises(AttributeError, match="read-only"):
        fs.tc_t = fs.tc_t + 1
    with pytest.raises(AttributeError):
        fs.no_such_tensor
