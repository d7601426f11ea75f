"""Seeded random problems for tests and benchmarks (shipped in the package so that users can test with them)."""

from .families import FAMILIES, Family, family_problem
from .random_problems import RandomProblem, chain_mdp, random_mdp, random_policy, random_problem, sample_trajectories

__all__ = ["FAMILIES", "Family", "RandomProblem", "chain_mdp", "family_problem", "random_mdp", "random_policy",
           "random_problem", "sample_trajectories"]
