import os
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from hypothesis import settings

from robrel_torch import Demonstration, FeasibleSet, PolicyComparison, RewardSpace, TrajectoryComparisons
from robrel_torch.auditing import pipeline
from robrel_torch.io import BundleSpec, trajectory_id, write_bundle
from robrel_torch.model.mdp import TabularMDP
from robrel_torch.testing import random_mdp, random_policy, sample_trajectories


# Property tests draw the same examples on every run (CI is reproducible: a red run is a real failure, not a
# draw); HYPOTHESIS_PROFILE=explore draws fresh ones, to search for new failures.
settings.register_profile("reproducible", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "reproducible"))


@pytest.fixture(autouse=True)
def _one_thread():
    # the CI machines have 2 shared cores: oversubscription makes tiny ops slow
    torch.set_num_threads(1)
    yield


# the thread-choice tests of auditing/threads and of robrel audit --threads
@pytest.fixture
def four_threads(monkeypatch):
    """The caller runs 4 intra-op threads, OMP_NUM_THREADS unset; restored afterwards."""
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    before = torch.get_num_threads()
    torch.set_num_threads(4)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def spy(monkeypatch):
    """``spy(module, name, what)``: ``module.name`` wrapped so that each call first appends
    ``what(*args, **kwargs)`` to the returned list, then runs the real function."""
    def install(module, name, what):
        seen, real = [], getattr(module, name)

        def wrapper(*a, **k):
            seen.append(what(*a, **k))
            return real(*a, **k)

        monkeypatch.setattr(module, name, wrapper)
        return seen
    return install


@pytest.fixture
def stage_layout(monkeypatch):
    """``stage_layout(columns)``: every dense stage continuation (``model/stage_product.py``) takes the column
    form (``columns=True``) or the rows, whatever this machine's vendor and the transitions' size."""
    from robrel_torch.model import stage_product

    def force(columns: bool) -> None:
        monkeypatch.setattr(stage_product, "CPU_VENDOR", "AuthenticAMD" if columns else "GenuineIntel")
        monkeypatch.setattr(stage_product, "COLUMN_FORM_FROM_BYTES", 0)
    return force


@pytest.fixture
def record_threads(monkeypatch):
    """The thread count each solve ran with."""
    seen = []
    real = pipeline.solve_bounds

    def solve(*a, **k):
        seen.append(torch.get_num_threads())
        return real(*a, **k)

    monkeypatch.setattr(pipeline, "solve_bounds", solve)
    return seen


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


# ---------------------------------------------------------------- imitation runs (skipped without the extra)
#: FrozenLake's behaviour policy: mostly down and right, so that some episodes reach the goal.
FROZEN_LAKE_POLICY = np.array([0.1, 0.4, 0.4, 0.1])  # left, down, right, up


def _imitation():
    pytest.importorskip("imitation", reason="the optional 'imitation' extra is not installed")
    from imitation.data import rollout
    from imitation.util.util import make_vec_env

    return rollout, make_vec_env


def random_fragments(trajectories, length: int, pairs: int, seed: int, log):
    """imitation's ``RandomFragmenter`` (seeded, logging to ``log``): ``pairs`` fragment pairs of ``length``."""
    pytest.importorskip("imitation", reason="the optional 'imitation' extra is not installed")
    from imitation.algorithms.preference_comparisons import RandomFragmenter

    return RandomFragmenter(rng=np.random.default_rng(seed), warning_threshold=0, custom_logger=log)(
        trajectories, length, pairs)


@pytest.fixture(scope="session")
def frozen_lake():
    """Deterministic FrozenLake-v1 with a TimeLimit of H = 8: the reference model and reward (17 states, the last
    absorbing), and 150 episodes from imitation's ``generate_trajectories`` (short ones end in a hole or the goal)."""
    rollout, make_vec_env = _imitation()
    import gymnasium as gym

    from robrel_torch.finite_sample.forward_model import toy_text_mdp

    H = 8
    env = gym.make("FrozenLake-v1", is_slippery=False, max_episode_steps=H)
    mdp, reward = toy_text_mdp(env, H)
    rng = np.random.default_rng(0)
    venv = make_vec_env("FrozenLake-v1", rng=rng, n_envs=1, max_episode_steps=H,
                        env_make_kwargs={"is_slippery": False})

    def policy(obs, state, starts):
        return rng.choice(4, size=len(obs), p=FROZEN_LAKE_POLICY), None

    trajs = rollout.generate_trajectories(policy, venv, rollout.make_min_episodes(150), rng=rng)
    pi = torch.as_tensor(FROZEN_LAKE_POLICY, dtype=torch.float64).expand(H, mdp.S, 4).contiguous()
    return SimpleNamespace(H=H, S=mdp.S, A=mdp.A, env=env, venv=venv, mdp=mdp, reward=reward, trajectories=trajs,
                           policy=pi, terminal_cells=(5, 7, 11, 12, 15))


@pytest.fixture(scope="session")
def seals_random():
    """seals Random-v0: 16 states seen as 5-dim vectors (its observation_matrix), 3 actions, H = 20, reward
    ``r(s)`` of the current state; 30 episodes of imitation's random rollouts."""
    rollout, make_vec_env = _imitation()
    pytest.importorskip("seals")
    import gymnasium as gym

    env = gym.make("seals/Random-v0")
    u = env.unwrapped
    S, A, H = u.state_dim, u.action_dim, u.horizon
    p = torch.as_tensor(u.transition_matrix, dtype=torch.float64)
    p = p / p.sum(-1, keepdim=True)  # float32 rows, renormalised in float64
    mu = torch.as_tensor(u.initial_state_dist, dtype=torch.float64)
    mdp = TabularMDP(p.expand(H, S, A, S).contiguous(), mu / mu.sum())
    reward = torch.as_tensor(u.reward_matrix, dtype=torch.float64)[None, :, None].expand(H, S, A).contiguous()
    rng = np.random.default_rng(1)
    venv = make_vec_env("seals/Random-v0", rng=rng, n_envs=1)
    venv.action_space.seed(1)  # imitation's random policy (policy=None) samples the action space: seed it too
    trajs = rollout.generate_trajectories(None, venv, rollout.make_min_episodes(30), rng=rng)
    return SimpleNamespace(H=H, S=S, A=A, env=env, venv=venv, mdp=mdp, reward=reward, trajectories=trajs)


def replicate_random_fragmenter(trajectories, fragment_length, num_pairs, seed):
    """``(2 * num_pairs, 2)`` (episode, start) of imitation's ``RandomFragmenter(rng=default_rng(seed))``, by
    replaying its draws (an independent reference for the start steps)."""
    r = np.random.default_rng(seed)
    keep = [i for i, t in enumerate(trajectories) if len(t) >= fragment_length]
    w = np.array([len(trajectories[i]) for i in keep], dtype=np.float64)
    out = []
    for _ in range(2 * num_pairs):
        e = keep[int(r.choice(len(keep), p=w / w.sum()))]
        out.append((e, int(r.integers(0, len(trajectories[e]) - fragment_length, endpoint=True))))
    return np.array(out)


@pytest.fixture(scope="session")
def fragmenter_draws():
    """:func:`replicate_random_fragmenter`, as a fixture."""
    return replicate_random_fragmenter


@pytest.fixture(scope="session")
def quiet(tmp_path_factory):
    """An imitation logger that writes nothing (imitation's default makes a folder of logs in /tmp per object)."""
    pytest.importorskip("imitation", reason="the optional 'imitation' extra is not installed")
    from imitation.util import logger

    return logger.configure(tmp_path_factory.mktemp("imitation-logs"), format_strs=[])


def wrong_argument_cases(cases):
    """Parametrize a test over a table of ``(expected message part, call)`` cases of wrong arguments (the
    ``test_*_arguments`` files); each case's id is its index and the start of its message."""
    return pytest.mark.parametrize("expected, build", cases, ids=[f"{i}-{c[0][:30]}" for i, c in enumerate(cases)])


def assert_names_argument(expected, build, *args):
    """``build(*args)`` raises an ``InputDataError`` whose message contains ``expected``."""
    from robrel_torch.errors import InputDataError

    with pytest.raises(InputDataError) as info:
        build(*args)
    assert expected in str(info.value)
