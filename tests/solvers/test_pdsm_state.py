"""solvers/pdsm_state.py: PDSMState.to moves every tensor field and keeps the counts."""

import dataclasses

import torch

from robrel_torch.solvers.pdsm_state import PDSMState


def _state():
    g = torch.Generator().manual_seed(0)
    N, k, C = 3, 2, 4
    return PDSMState(theta=torch.randn(N, k, generator=g), lam=torch.rand(N, C + 1, generator=g),
                     omega=torch.ones(N, 1), cuts=torch.randn(N, C, k, generator=g), cut_t=torch.zeros(N, C),
                     cut_demo=torch.full((N, C), -1), cut_norm=torch.ones(N, C), n_tc=1, n_pc=0,
                     objective=torch.randn(N, k, generator=g), dual_best=torch.full((N,), -1.0), iterations=17)


def test_to_moves_every_tensor_and_keeps_the_counts():
    st = _state()
    moved = st.to("meta")  # a device every build has: shows that each tensor field was moved
    for f in dataclasses.fields(PDSMState):
        a, b = getattr(st, f.name), getattr(moved, f.name)
        if torch.is_tensor(a):
            assert b.device.type == "meta" and b.shape == a.shape and b.dtype == a.dtype, f.name
        else:
            assert a == b, f.name
    back = st.to("cpu")
    assert all(torch.equal(getattr(st, f.name), getattr(back, f.name)) for f in dataclasses.fields(PDSMState)
               if torch.is_tensor(getattr(st, f.name)))
    assert back is not st and (back.n_tc, back.n_pc, back.iterations) == (1, 0, 17)
