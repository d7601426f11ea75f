"""solvers/pdhg_members.py: columns() on dataclasses and plain objects, Outcome.write / fill against hand-indexed
full-batch tensors."""

import dataclasses
from types import SimpleNamespace

import torch

from robrel_torch.solvers.pdhg_members import Outcome, columns


@dataclasses.dataclass
class _D:
    a: torch.Tensor
    b: torch.Tensor
    tag: str


class _Plain:
    def __init__(self, a, b):
        self.a, self.b, self.tag = a, b, "x"


def test_columns_cuts_named_tensors_along_the_audit_axis():
    a = torch.arange(24.0).reshape(2, 4, 3)
    b = torch.arange(8.0).reshape(2, 4)
    local = torch.tensor([3, 1])
    for obj in (_D(a, b, "x"), _Plain(a, b)):
        out = columns(obj, local, ("a",))
        assert type(out) is type(obj) and out is not obj and out.tag == "x"
        assert torch.equal(out.a, torch.stack([a[:, 3], a[:, 1]], 1)) and out.b is b
        assert obj.a is a  # the original is untouched


def test_outcome_write_and_fill():
    n, B, k, ny = 2, 3, 2, 4
    g = torch.Generator().manual_seed(0)
    out = Outcome(n, B, k, ny, torch.float64, "cpu")
    c = torch.randn(k, generator=g, dtype=torch.float64)
    D1 = torch.rand(1, B, ny, generator=g, dtype=torch.float64) + 0.5
    lp = SimpleNamespace(value=lambda th: (th * c).sum(-1), D1=D1)
    best = SimpleNamespace(theta=torch.randn(n, B, k, generator=g, dtype=torch.float64),
                           db=torch.randn(n, B, generator=g, dtype=torch.float64),
                           y=torch.randn(n, B, ny, generator=g, dtype=torch.float64),
                           viol=torch.rand(n, B, generator=g, dtype=torch.float64),
                           score=torch.rand(n, B, generator=g, dtype=torch.float64),
                           done=torch.tensor([[True, False, True], [False, False, True]]),
                           done_at=torch.tensor([[4, 0, 6], [0, 0, 8]]))
    iters = torch.full((n, B), 9, dtype=torch.int64)
    mask = torch.tensor([True, False, True])
    out.write(lp, best, mask, iters)
    assert torch.equal(out.theta[:, [0, 2]], best.theta[:, [0, 2]]) and bool((out.theta[:, 1] == 0).all())
    assert torch.allclose(out.value[:, [0, 2]], (best.theta[:, [0, 2]] * c).sum(-1), atol=1e-15)
    # dual points back in the original units: y * D1
    assert torch.allclose(out.y[:, [0, 2]], best.y[:, [0, 2]] * D1[:, [0, 2]], atol=1e-15)
    # a problem that met the rule keeps its iteration, one that did not gets the last one
    assert out.done_at[:, [0, 2]].tolist() == [[4, 6], [9, 8]] and out.done_at[:, 1].tolist() == [0, 0]
    assert torch.equal(out.db[:, [0, 2]], best.db[:, [0, 2]]) and torch.equal(out.viol[:, 2], best.viol[:, 2])
    out.members.keep(~mask)  # audit 1 still runs
    part = torch.full((n, 1, k), 7.0, dtype=torch.float64)
    full = out.fill(out.theta, part)
    assert torch.equal(full[:, 1], part[:, 0]) and torch.equal(full[:, [0, 2]], out.theta[:, [0, 2]])
    assert bool((out.theta[:, 1] == 0).all())  # fill works on a copy
