import pytest
import torch

from robrel_torch import Demonstration, FeasibleSet, PolicyComparison, RewardSpace, TrajectoryComparisons
from robrel_torch.io import BundleSpec, trajectory_id, write_bundle
from robrel_torch.testing import random_mdp, random_policy, sample_trajectories


@pytest.fixture(autouse=True)
def _one_thread():
    # the CI machines have 2 shared cores: oversubscription makes tiny ops slow
    torch.set_num_threads(1)
    yield


def empirical(st, ac, S, A):
    n, H = st.shape
    d = torch.zeros(H, S, A, dtype=torch.float64)
    for i in range(n):
        for h in range(H):
            d[h, st[i, h], ac[i, h]] += 1.0 / n
    return d


class Problem:
    """A small problem built in Python, plus the bundle written from it."""

    def __init__(self, path, *, features=False, seed=0, audits=("a", "b"), bad_audit=None):
        g = torch.Generator().manual_seed(seed)
        H, S, A = 3, 4, 2
        self.shape = (H, S, A)
        self.env = random_mdp(S, A, H, generator=g)
        self.demo_env = random_mdp(S, A, H, generator=g)
        self.pi1 = random_policy(S, A, H, generator=g)
        self.pi2 = random_policy(S, A, H, generator=g)
        self.st, self.ac = sample_trajectories(self.env, self.pi1, 8, generator=g)
        if features:
            self.phi = torch.rand(H, S, A, 3, generator=g, dtype=torch.float64)
            self.space = RewardSpace.linear(self.phi, lower=torch.tensor([0.0, -0.5, 0.0]), upper=1.0)
            lower, upper = [0.0, -0.5, 0.0], [1.0, 1.0, 1.0]
            models = {"models/theta.csv": torch.tensor([0.5, 0.1, 0.2], dtype=torch.float64)}
        else:
            self.phi = None
            self.space = RewardSpace.tabular(H, S, A, lower=-1.0, upper=1.0)
            lower, upper = -1.0, 1.0
            models = {"models/r.csv": torch.rand(H, S, A, generator=g, dtype=torch.float64)}
        self.models = models
        # preferences: row 2.. ; common rows (audit empty) + per-audit rows
        prefs = [{"preferred": trajectory_id("logs", 0), "rejected": trajectory_id("logs", 1), "t": 0.5, "audit": ""}]
        per = {}
        for j, name in enumerate(audits):
            rows = [(2 + j, 3 + j, 0.2), (4, 5 + j, 0.0 if j == 0 else None)]
            if name == bad_audit:
                rows.append((6, 7, -100.0))
            per[name] = rows
        order = []
        for name in audits:
            for (i, k, t) in per[name]:
                prefs.append({"preferred": trajectory_id("logs", i), "rejected": trajectory_id("logs", k),
                              "t": t, "audit": name})
                order.append(name)
        self.prefs = prefs
        self.audit_names = list(audits)
        self.estimates = [0.1, -0.2]
        self.path = write_bundle(path, BundleSpec(
            environments={"main": self.env, "demo": self.demo_env}, policies={"pi1": self.pi1, "pi2": self.pi2},
            datasets={"logs": (self.st, self.ac)}, preferences=prefs,
            demonstrations=[{"expert": "logs", "environment": "demo", "t": 1.5}],
            policy_comparisons=[{"preferred": "pi1", "rejected": "pi2", "environment": "main", "t": 0.4}],
            application={"policy1": "pi1", "policy2": "logs", "environment": "main", "estimates": self.estimates},
            features=self.phi, lower=lower, upper=upper, reward_models=models))

    def feasible_set(self, audit):
        """The audit's feasible set built directly from the Python objects."""
        H, S, A = self.shape
        rows = [p for p in self.prefs if p["audit"] in ("", audit)]
        idx = lambda tid: int(tid.rsplit("-", 1)[1])
        pi = torch.tensor([idx(p["preferred"]) for p in rows])
        ri = torch.tensor([idx(p["rejected"]) for p in rows])
        t = torch.tensor([0.0 if p["t"] is None else p["t"] for p in rows], dtype=torch.float64)
        tcs = TrajectoryComparisons(self.st[pi], self.ac[pi], self.st[ri], self.ac[ri], t)
        demo = Demonstration(self.demo_env, empirical(self.st, self.ac, S, A), 1.5)
        pc = PolicyComparison(self.env.occupancy(self.pi1), self.env.occupancy(self.pi2), 0.4)
        return FeasibleSet(self.space, [demo], tcs, [pc])

    @property
    def d1(self):
        return self.env.occupancy(self.pi1)

    @property
    def d2(self):
        return empirical(self.st, self.ac, *self.shape[1:])


@pytest.fixture
def problem(tmp_path):
    return Problem(tmp_path / "bundle")


@pytest.fixture
def feature_problem(tmp_path):
    return Problem(tmp_path / "fbundle", features=True)
