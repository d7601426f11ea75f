"""trajectory_occupancy: the indicator occupancy of trajectories, against a loop and the return G."""

import pytest
import torch

from robrel_torch import InputDataError, Trajectory
from robrel_torch.model.trajectory_occupancy import trajectory_occupancy


def test_indicator_occupancy_matches_a_loop_and_gives_the_return():
    g = torch.Generator().manual_seed(0)
    H, S, A = 4, 3, 2
    st = torch.randint(S, (5, 2, H), generator=g)
    ac = torch.randint(A, (5, 2, H), generator=g)
    d = trajectory_occupancy(st, ac, (H, S, A))
    assert d.shape == (5, 2, H, S, A) and d.dtype == torch.float64
    loop = torch.zeros(5, 2, H, S, A, dtype=torch.float64)
    for i in range(5):
        for j in range(2):
            for h in range(H):
                loop[i, j, h, st[i, j, h], ac[i, j, h]] = 1.0
    assert torch.equal(d, loop)
    assert torch.equal(d.sum((-2, -1)), torch.ones(5, 2, H, dtype=torch.float64))  # an occupancy: each stage sums to 1
    r = torch.rand(H, S, A, generator=g, dtype=torch.float64)
    for i in range(5):  # <d^omega, r> is the return G(omega; r)
        G = Trajectory(st[i, 0], ac[i, 0]).ret(r)
        assert float((d[i, 0] * r).sum()) == pytest.approx(float(G), abs=1e-12)


@pytest.mark.parametrize("states,actions,match", [
    (torch.tensor([0, 3]), torch.tensor([0, 0]), r"state 3 at step 1 is out of range 0..2"),
    (torch.tensor([0, 1]), torch.tensor([0, -1]), r"action -1 at step 1 is out of range 0..1"),
    (torch.tensor([0, 1, 2]), torch.tensor([0, 1, 1]), r"states and actions must both have shape \(\*B, H=2\)"),
    (torch.tensor([0.0, 1.0]), torch.tensor([0, 1]), r"states must be integer indices"),
])
def test_bad_trajectories_are_named(states, actions, match):
    with pytest.raises(InputDataError, match="omega1: " + match):
        trajectory_occupancy(states, actions, (2, 3, 2), name="omega1")
