"""model/stage_product.py: the continuation of many stages at once in its two layouts, and the gate between them.

Both layouts are checked against numpy's einsum (float64 1e-12: sums of S products of numbers in [0, 1] and
[-3, 3]; float32 1e-4), and backward induction through either layout against the other; the gate takes the
column form only on the CPU, for a vendor of COLUMN_FORM_VENDORS, with few columns and large transitions."""

import numpy as np
import pytest
import torch

from robrel_torch.model import stage_product
from robrel_torch.model.mdp import backward_induction
from robrel_torch.model.stage_product import COLUMN_FORM_MAX_COLUMNS, column_form, distinct_bytes, stage_continuation
from robrel_torch.testing import random_problem


@pytest.mark.parametrize("columns", [True, False])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_both_layouts_against_einsum(stage_layout, columns, dtype, n):
    g = torch.Generator().manual_seed(n)
    P = torch.rand(5, 12, 4, generator=g, dtype=torch.float64)
    V = 6 * torch.rand(5, n, 4, generator=g, dtype=torch.float64) - 3
    stage_layout(columns)
    assert column_form(P, n) == columns
    out = stage_continuation(P.to(dtype), V.to(dtype))
    assert out.shape == (n, 5, 12) and out.is_contiguous() and out.dtype == dtype
    want = np.einsum("bxs,bns->nbx", P.to(dtype).double().numpy(), V.to(dtype).double().numpy())
    assert np.abs(out.double().numpy() - want).max() <= (1e-12 if dtype == torch.float64 else 1e-4)


def test_the_gate(monkeypatch):
    P = torch.zeros(3, 10, 5, dtype=torch.float64)  # 1,200 bytes
    monkeypatch.setattr(stage_product, "CPU_VENDOR", "AuthenticAMD")
    monkeypatch.setattr(stage_product, "COLUMN_FORM_FROM_BYTES", 1200)
    assert column_form(P, 1) and column_form(P, COLUMN_FORM_MAX_COLUMNS)
    assert not column_form(P, COLUMN_FORM_MAX_COLUMNS + 1)
    assert not column_form(P.float(), 2)  # 600 bytes
    assert column_form(P.float(), 2, transitions_bytes=1200)  # a stage of larger transitions
    assert not column_form(P, 2, transitions_bytes=1199)
    for vendor in ("GenuineIntel", None):
        monkeypatch.setattr(stage_product, "CPU_VENDOR", vendor)
        assert not column_form(P, 2)


def test_distinct_bytes_counts_an_expanded_axis_once():
    stage = torch.zeros(10, 5, dtype=torch.float64)  # 400 bytes
    assert distinct_bytes(stage) == 400
    assert distinct_bytes(stage.expand(3, 10, 5)) == 400  # a stationary stage axis: one stage's memory
    assert distinct_bytes(stage.expand(3, 10, 5).contiguous()) == 1200
    assert distinct_bytes(torch.zeros(4, 10, 5)[:, 2:7]) == 4 * 5 * 5 * 4  # a slice: its own elements


def test_the_gate_on_expanded_stationary_transitions(monkeypatch):
    """Backward induction over an expanded stationary tensor reads one stage's memory: the rows, not the column
    form that the expanded tensor's numel would choose; the same tensor made contiguous takes the columns."""
    from robrel_torch.model import mdp

    monkeypatch.setattr(mdp, "SHARED_ROWS_FROM", 0)
    monkeypatch.setattr(stage_product, "CPU_VENDOR", "AuthenticAMD")
    g = torch.Generator().manual_seed(3)
    p = torch.rand(6, 2, 6, generator=g, dtype=torch.float64)
    p = p / p.sum(-1, keepdim=True)
    P = p.expand(2, 5, 6, 2, 6)  # two MDPs (one law), five stages: numel 720 entries (5,760 bytes), 576 distinct bytes
    monkeypatch.setattr(stage_product, "COLUMN_FORM_FROM_BYTES", 1000)
    asked = []
    gate = stage_product.column_form
    monkeypatch.setattr(stage_product, "column_form", lambda *a: asked.append(gate(*a)) or asked[-1])
    r = torch.rand(2, 1, 5, 6, 2, generator=g, dtype=torch.float64)
    mu = torch.full((2, 6), 1 / 6, dtype=torch.float64)
    a = backward_induction(P, mu, r)
    assert asked and not any(asked)
    asked.clear()
    b = backward_induction(P.contiguous(), mu, r)
    assert asked and all(asked)
    assert torch.allclose(a.V, b.V, atol=1e-12, rtol=0) and torch.equal(a.policy, b.policy)


def test_backward_induction_the_same_through_either_layout(monkeypatch, stage_layout):
    """Backward induction of two rewards over two MDPs (the shared-rows path, forced at this size): the same values,
    action values and occupancies, the same policies; and the layout really was asked (a spy on the gate)."""
    from robrel_torch.model import mdp

    monkeypatch.setattr(mdp, "SHARED_ROWS_FROM", 0)
    pr = random_problem(S=7, A=3, H=4, seed=4, demonstrations=2)
    fs = pr.feasible_set
    r = torch.rand(2, 1, *fs.space.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    asked = []
    gate = stage_product.column_form
    monkeypatch.setattr(stage_product, "column_form", lambda *a: asked.append(gate(*a)) or asked[-1])
    outs = []
    for columns in (True, False):
        stage_layout(columns)
        outs.append(backward_induction(fs.demo_transitions, fs.demo_initial, r))
    assert True in asked and False in asked
    a, b = outs
    for name in ("V", "Q", "value", "occupancy"):
        assert torch.allclose(getattr(a, name), getattr(b, name), atol=1e-12, rtol=0), name
    assert torch.equal(a.policy, b.policy)
