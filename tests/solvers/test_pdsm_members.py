"""solvers/pdsm_members.py: Outcome.write / progress / state on a hand-built batch, against the full-batch tensors
assembled by hand (every chunk's cuts padded with zero rows to the most slots)."""

from types import SimpleNamespace

import math

import torch

from robrel_torch.solvers.pdsm_members import Outcome
from robrel_torch.solvers.pdsm_state import PDSMState

N, K, MD, NL = 4, 2, 1, 2


def _pb(n_active, C, seed):
    g = torch.Generator().manual_seed(seed)
    part = SimpleNamespace(nL=NL, cuts=torch.randn(n_active, C, K, generator=g, dtype=torch.float64),
                           cut_t=torch.randn(n_active, C, generator=g, dtype=torch.float64),
                           cut_demo=torch.randint(0, MD, (n_active, C), generator=g),
                           cut_norm=torch.rand(n_active, C, generator=g, dtype=torch.float64) + 1)
    best = SimpleNamespace(theta=torch.randn(n_active, K, generator=g, dtype=torch.float64),
                           dual=torch.randn(n_active, generator=g, dtype=torch.float64),
                           violation=torch.rand(n_active, generator=g, dtype=torch.float64),
                           lam=torch.rand(n_active, C + NL, generator=g, dtype=torch.float64))
    st = SimpleNamespace(omega=torch.rand(n_active, 1, generator=g, dtype=torch.float64) + 0.5)
    mult = torch.rand(n_active, MD + NL, generator=g, dtype=torch.float64)
    return part, best, st, mult


def test_outcome_writes_frozen_members_and_assembles_the_padded_state():
    objf = torch.zeros(N, K, dtype=torch.float64)
    part0 = _pb(N, 1, 0)[0]
    out = Outcome(SimpleNamespace(N=N, k=K, objf=objf, mD=MD, part=part0))
    assert bool((out.dual == -math.inf).all()) and bool((out.violation == math.inf).all())
    # first freeze: members 1 and 3 (of 0..3), with one cut slot
    part, best, st, mult = _pb(N, 1, 1)
    mask = torch.tensor([False, True, False, True])
    out.write(SimpleNamespace(part=part), st, best, mult, mask, it=10)
    out.members.keep(~mask)  # what the solver does next: compact to members 0, 2
    # progress: the active members' values scattered among the frozen ones'
    th_act = torch.full((2, K), 5.0, dtype=torch.float64)
    th, vio, dual = out.progress(th_act, torch.tensor([0.1, 0.2], dtype=torch.float64),
                                 torch.tensor([-1.0, -2.0], dtype=torch.float64))
    assert torch.equal(th[[0, 2]], th_act) and torch.equal(th[[1, 3]], best.theta[mask])
    assert vio.tolist()[0::2] == [0.1, 0.2] and torch.equal(dual[[1, 3]], best.dual[mask])
    assert bool((out.theta[[0, 2]] == 0).all())  # progress works on copies
    # second (final) write: the two left, with three cut slots
    part2, best2, st2, mult2 = _pb(2, 3, 2)
    out.write(SimpleNamespace(part=part2), st2, best2, mult2, torch.tensor([True, True]), it=25)
    assert out.iterations.tolist() == [25, 10, 25, 10]
    assert torch.equal(out.multipliers[[1, 3]], mult[mask]) and torch.equal(out.multipliers[[0, 2]], mult2)
    prev = PDSMState(*([torch.zeros(1)] * 7), n_tc=0, n_pc=0, objective=objf, dual_best=torch.zeros(1), iterations=7)
    s = out.state(objf, 3, 1, 25, prev)
    assert (s.n_tc, s.n_pc, s.iterations) == (3, 1, 32)
    assert s.cuts.shape == (N, 3, K) and s.lam.shape == (N, 3 + NL)
    # by hand: frozen members 1, 3 have their one cut then two zero slots (demo -1, norm 1)
    for j, i in enumerate([1, 3]):
        assert torch.equal(s.cuts[i, 0], part.cuts[mask][j, 0]) and bool((s.cuts[i, 1:] == 0).all())
        assert s.cut_demo[i].tolist()[1:] == [-1, -1] and s.cut_norm[i].tolist()[1:] == [1.0, 1.0]
        lm = best.lam[mask][j]
        assert torch.equal(s.lam[i], torch.cat([lm[:1], torch.zeros(2, dtype=torch.float64), lm[1:]]))
        assert float(s.dual_best[i]) == float(best.dual[mask][j])
        assert torch.equal(s.omega[i], st.omega[mask][j])
    for j, i in enumerate([0, 2]):
        assert torch.equal(s.cuts[i], part2.cuts[j]) and torch.equal(s.lam[i], best2.lam[j])
        assert torch.equal(s.cut_t[i], part2.cut_t[j]) and torch.equal(s.cut_demo[i], part2.cut_demo[j])


def test_write_with_an_empty_mask_changes_nothing():
    part, best, st, mult = _pb(N, 1, 3)
    out = Outcome(SimpleNamespace(N=N, k=K, objf=torch.zeros(N, K, dtype=torch.float64), mD=MD, part=part))
    out.write(SimpleNamespace(part=part), st, best, mult, torch.zeros(N, dtype=torch.bool), it=5)
    assert out.chunks == [] and bool((out.iterations == 0).all())
    s = out.state(torch.zeros(N, K, dtype=torch.float64), 0, 0, 5, None)
    assert s.cuts.shape == (N, 0, K) and s.iterations == 5
