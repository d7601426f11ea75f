"""broadcast_shapes: torch's rule without its symbolic-shape import (sympy), checked against torch itself."""

import random

import pytest
import torch

from robrel_torch import InputDataError
from robrel_torch.model.shapes import broadcast_shapes


def _random_shapes(rng):
    base = [rng.choice([1, 2, 3, 5]) for _ in range(rng.randint(0, 4))]
    shapes = []
    for _ in range(rng.randint(1, 4)):
        tail = base[rng.randint(0, len(base)):] if base else []
        shapes.append(tuple(1 if rng.random() < 0.3 else n for n in tail)
                      if rng.random() < 0.8 else tuple(rng.choice([1, 2, 4]) for _ in tail))
    return shapes


def test_agrees_with_torch():
    rng = random.Random(0)
    agreed = failed = 0
    for _ in range(800):
        shapes = _random_shapes(rng)
        try:
            want = torch.broadcast_shapes(*shapes)
        except RuntimeError:
            with pytest.raises(InputDataError, match="do not broadcast together"):
                broadcast_shapes(*shapes)
            failed += 1
            continue
        got = broadcast_shapes(*shapes)
        assert got == want and isinstance(got, torch.Size), shapes
        agreed += 1
    assert agreed > 200 and failed > 20  # both outcomes exercised


def test_examples():
    assert broadcast_shapes() == torch.Size([])
    assert broadcast_shapes((2,), (3, 1), (1, 1, 1)) == torch.Size([1, 3, 2])
    assert broadcast_shapes(torch.Size([4, 1]), ()) == torch.Size([4, 1])
    with pytest.raises(InputDataError, match=r"shapes \(2,\), \(3,\) do not broadcast"):
        broadcast_shapes((2,), (3,))
