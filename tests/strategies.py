"""Hypothesis strategies shared by the property tests."""

from hypothesis import strategies as st

from robrel_torch.testing import random_problem

#: Small random feasible sets of every kind: tabular or feature rewards, with or without demonstrations and
#: comparisons (``random_problem``'s default slack: every set has an interior).
small_random_problems = st.builds(
    lambda seed, S, A, H, feats, nd, nt, npc: random_problem(S, A, H, seed=seed, features=feats, demonstrations=nd,
                                                             trajectory_comparisons=nt, policy_comparisons=npc),
    seed=st.integers(0, 10**6), S=st.integers(2, 5), A=st.integers(1, 3), H=st.integers(1, 4),
    feats=st.sampled_from([None, 2, 3]), nd=st.integers(0, 2), nt=st.integers(0, 6), npc=st.integers(0, 2),
)
