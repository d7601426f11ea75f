"""The framework's feedback types (bad demonstrations, BTL bands and equalities, fractional comparisons, segments,
the optimal expert) in every solver, against an exact reference LP built independently of the library's.

The reference (scipy HiGHS) writes every constraint as explicit rows: a demonstration by enumerating every
deterministic policy ``pi`` (``J*(r) = max_pi <d^pi, r>``, so ``J*(r) - <d^E, r> <= t`` is the rows
``<d^pi - d^E, r> <= t``; a bad one, ``<d^E, r> - min_pi <d^pi, r> <= t``, the rows ``<d^E - d^pi, r> <= t``);
occupancies of those policies by a plain forward loop; comparisons as dense indicator rows.  The library's LP must
match it to 1e-7 (both exact; HiGHS' tolerances); PDSM and PDHG within ``0.01 H`` as in their own tests.
"""

import itertools

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from robrel_torch import Demonstration, FeasibleSet, PolicyComparison, RewardSpace, Trajectory, TrajectoryComparison
from robrel_torch.model.btl import BTLPolicyComparison, BTLTrajectoryComparison
from robrel_torch.model.feedback import trajectory_occupancy
from robrel_torch.solvers.lp import lp_bounds, slater_slack
from robrel_torch.solvers.pdhg import PDHGConfig, pdhg_bounds
from robrel_torch.solvers.pdsm import PDSMConfig, pdsm_bounds
from robrel_torch.testing import random_mdp, random_policy, sample_trajectories

H, S, A = 3, 3, 2


def _occupancy(mdp, pi):
    """A plain forward loop: ``d_0(s, a) = mu(s) pi_0(a|s)``, ``d_{h+1}(s') = sum d_h(s, a) p_h(s'|s, a)``."""
    d = torch.zeros(H, S, A, dtype=torch.float64)
    mass = mdp.initial.clone()
    for h in range(H):
        d[h] = mass[:, None] * pi[h]
        if h < H - 1:
            mass = torch.einsum("sa,sat->t", d[h], mdp.transitions[h])
    return d


def _deterministic_occupancies(mdp):
    """``(A^(H S), H, S, A)``: the occupancy of every deterministic policy."""
    out = []
    for acts in itertools.product(range(A), repeat=H * S):
        pi = torch.nn.functional.one_hot(torch.tensor(acts).reshape(H, S), A).to(torch.float64)
        out.append(_occupancy(mdp, pi))
    return torch.stack(out)


def _segment_row(traj):
    """Indicator row ``(H, S, A)`` of a whole trajectory or a segment (steps ``start .. start + L - 1``)."""
    row = torch.zeros(H, S, A, dtype=torch.float64)
    for j in range(traj.horizon):
        row[traj.first_step + j, int(traj.states[j]), int(traj.actions[j])] += 1.0
    return row


def _reference_bounds(space, c, rows, rhs):
    """``min`` and ``max`` of ``<c, r>`` over ``{theta in box: rows r(theta) <= rhs}``, ``rows (n, H, S, A)``."""
    phi = torch.eye(H * S * A, dtype=torch.float64) if space.features is None else space.features.reshape(H * S * A, -1)
    Ath = (torch.stack(rows).reshape(len(rows), -1) @ phi).numpy()
    cth = (c.reshape(-1) @ phi).numpy()
    bounds = list(zip(space.lower.numpy(), space.upper.numpy()))
    out = []
    for sign in (1.0, -1.0):
        res = linprog(sign * cth, A_ub=Ath, b_ub=np.asarray(rhs), bounds=bounds, method="highs")
        assert res.status == 0
        out.append(sign * res.fun)
    return out


class Case:
    """A small random problem: a space, the target reward, feedback whose reference rows are kept alongside."""

    def __init__(self, seed, features=None):
        g = torch.Generator().manual_seed(seed)
        self.g = g
        if features is None:
            self.space = RewardSpace.tabular(H, S, A)
        else:
            self.space = RewardSpace.linear(torch.rand(H, S, A, features, generator=g, dtype=torch.float64) / features)
        self.theta = torch.rand(self.space.dim, generator=g, dtype=torch.float64)
        self.r = self.space.reward(self.theta)
        self.env = random_mdp(S, A, H, generator=g)
        self.c = _occupancy(self.env, random_policy(S, A, H, generator=g)) - _occupancy(
            self.env, random_policy(S, A, H, generator=g))
        self.rows, self.rhs = [], []

    def policy_occupancy(self, mdp=None):
        return _occupancy(mdp or self.env, random_policy(S, A, H, generator=self.g))

    def demonstration(self, sign, margin):
        """A demonstration in a fresh MDP, ``t`` = the target reward's value + ``margin`` (so it stays feasible)."""
        mdp = random_mdp(S, A, H, generator=self.g)
        d = self.policy_occupancy(mdp)
        Jall = _deterministic_occupancies(mdp)
        vals = (Jall * self.r).sum((-3, -2, -1))
        gap = float(vals.max() - (d * self.r).sum()) if sign > 0 else float((d * self.r).sum() - vals.min())
        t = gap + margin
        for dpi in Jall:
            self.rows.append(sign * (dpi - d))
            self.rhs.append(t)
        return Demonstration(mdp, d, t, sign=sign)

    def reference(self):
        return _reference_bounds(self.space, self.c, self.rows, self.rhs)


def _check_lp(fs, case, tol=1e-7):
    lo, hi = lp_bounds(fs, case.c)
    m, M = case.reference()
    assert float(lo.value) == pytest.approx(m, abs=tol) and float(hi.value) == pytest.approx(M, abs=tol)
    assert float(lo.value) <= float((case.c * case.r).sum()) + 1e-9 <= float(hi.value) + 2e-9  # the target is inside
    return m, M


def _check_first_order(fs, case, m, M, methods=("pdsm", "pdhg")):
    for method in methods:
        if method == "pdsm":
            lo, hi = pdsm_bounds(fs, case.c, PDSMConfig(warn=False))
        else:
            lo, hi = pdhg_bounds(fs, case.c, PDHGConfig(warn=False))
        assert abs(float(lo.value) - m) <= 0.01 * H and abs(float(hi.value) - M) <= 0.01 * H, method
        assert float(lo.dual_bound) <= m + 1e-6 and float(hi.dual_bound) >= M - 1e-6, method


@pytest.mark.parametrize("seed, features", [(1, None), (3, 2)])
def test_bad_demonstrations_in_every_solver(seed, features):
    case = Case(seed=seed, features=features)
    demos = [case.demonstration(+1, 0.3), case.demonstration(-1, 0.05), case.demonstration(-1, 0.1)]
    fs = FeasibleSet(case.space, demos)
    assert fs.demo_sign.tolist() == [1.0, -1.0, -1.0]
    # the values are the definition: <d^E, r> - min_pi J^pi(r) - t for a bad one (brute force over policies)
    vals = fs.values(case.theta)
    bad = demos[1]
    brute = float((bad.expert_occupancy * case.r).sum() - (_deterministic_occupancies(bad.mdp) * case.r)
                  .sum((-3, -2, -1)).min()) - bad.t
    assert float(vals[1]) == pytest.approx(brute, abs=1e-12)
    m, M = _check_lp(fs, case)
    _check_first_order(fs, case, m, M)
    # the bad demonstrations are active: without them both bounds are looser
    lo0, hi0 = lp_bounds(FeasibleSet(case.space, demos[:1]), case.c)
    assert float(lo0.value) < m - 1e-3 and float(hi0.value) > M + 1e-3


def test_bad_demonstration_jvp_and_gradient_match_autograd():
    case = Case(seed=3)
    fs = FeasibleSet(case.space, [case.demonstration(-1, 0.1), case.demonstration(+1, 0.1)])
    theta = case.theta.clone().requires_grad_(True)
    w = torch.randn(case.space.dim, generator=case.g, dtype=torch.float64)
    vals = fs.values(theta)
    grads = torch.stack([torch.autograd.grad(vals[i], theta, retain_graph=True)[0] for i in range(2)])
    torch.testing.assert_close(fs.jvp(case.theta, w), grads @ w, rtol=0, atol=1e-12)
    torch.testing.assert_close(fs.gradient_norms(case.theta), grads.norm(dim=-1), rtol=0, atol=1e-12)
    eps = 1e-6  # a subgradient: finite differences agree where the optimal (worst) policy is unique
    fd = (fs.values(case.theta + eps * w) - fs.values(case.theta - eps * w)) / (2 * eps)
    torch.testing.assert_close(fd, grads @ w, rtol=0, atol=1e-6)


@pytest.mark.parametrize("features", [None, 3])
def test_btl_bands_and_equalities(features):
    case = Case(seed=4, features=features)
    beta = 0.7
    st, ac = sample_trajectories(case.env, random_policy(S, A, H, generator=case.g), 8, generator=case.g)
    trajs = [Trajectory(st[i], ac[i]) for i in range(8)]
    bands = []
    for i, tau in zip(range(0, 8, 2), (0.05, 0.1, 0.2, 0.05)):
        w1, w2 = trajs[i], trajs[i + 1]
        q = float(torch.sigmoid((w1.ret(case.r) - w2.ret(case.r)) / beta))  # the judge's BTL probability
        bands.append(BTLTrajectoryComparison(w1, w2, q, beta, tau))
        g = _segment_row(w1) - _segment_row(w2)
        case.rows += [-g, g]
        case.rhs += [tau - beta * np.log(q / (1 - q)), tau + beta * np.log(q / (1 - q))]
    d1, d2 = case.policy_occupancy(), case.policy_occupancy()
    qp = float(torch.sigmoid(((d1 - d2) * case.r).sum() / beta))
    case.rows += [d2 - d1, d1 - d2]
    case.rhs += [0.1 - beta * np.log(qp / (1 - qp)), 0.1 + beta * np.log(qp / (1 - qp))]
    tcs = [row for b in bands for row in b.rows()]
    fs = FeasibleSet(case.space, (), tcs, list(BTLPolicyComparison(d1, d2, qp, beta, 0.1).rows()))
    assert bool(fs.contains(case.theta, 1e-9))
    m, M = _check_lp(fs, case)
    _check_first_order(fs, case, m, M)
    # equalities (tolerance 0): no strictly feasible reward, the LP still exact and PDHG still close
    with pytest.warns(UserWarning, match="equalities"):
        eq = [row for b in bands for row in BTLTrajectoryComparison(b.preferred, b.rejected, b.probability, beta).rows()]
    case.rows, case.rhs = case.rows[:8], [v - tau for v, tau in zip(case.rhs[:8], (0.05, 0.05, 0.1, 0.1, 0.2, 0.2,
                                                                                     0.05, 0.05))]
    fs_eq = FeasibleSet(case.space, (), eq)
    assert slater_slack(fs_eq).xi <= 1e-9
    m, M = _check_lp(fs_eq, case)
    _check_first_order(fs_eq, case, m, M, methods=("pdhg",))


def test_a_tie_is_an_equality_of_returns():
    case = Case(seed=5)
    st, ac = sample_trajectories(case.env, random_policy(S, A, H, generator=case.g), 2, generator=case.g)
    with pytest.warns(UserWarning, match="equalities"):
        lo, hi = BTLTrajectoryComparison(Trajectory(st[0], ac[0]), Trajectory(st[1], ac[1]), 0.5).rows()
    assert lo.t == 0.0 and hi.t == 0.0 and torch.equal(lo.preferred.states, hi.rejected.states)
    fs = FeasibleSet(case.space, (), [lo, hi])
    c = _segment_row(lo.preferred) - _segment_row(lo.rejected)  # the application G(w1) - G(w2): exactly 0
    lo_b, hi_b = lp_bounds(fs, c)
    assert abs(float(lo_b.value)) <= 1e-9 and abs(float(hi_b.value)) <= 1e-9


@pytest.mark.parametrize("alpha", [0.5, 0.9, 1.0])
def test_fractional_comparisons_of_policies_and_trajectories(alpha):
    case = Case(seed=6)
    ds = [case.policy_occupancy() for _ in range(4)]
    pcs = []
    for d1, d2 in ((ds[0], ds[1]), (ds[2], ds[3])):
        J1, J2 = float((d1 * case.r).sum()), float((d2 * case.r).sum())
        pref, rej = (d1, d2) if J1 >= alpha * J2 else (d2, d1)
        pcs.append(PolicyComparison(pref, rej, alpha=alpha))
        case.rows.append(alpha * rej - pref)
        case.rhs.append(0.0)
    st, ac = sample_trajectories(case.env, random_policy(S, A, H, generator=case.g), 2, generator=case.g)
    w = [Trajectory(st[i], ac[i]) for i in range(2)]
    i, j = (0, 1) if float(w[0].ret(case.r)) >= alpha * float(w[1].ret(case.r)) else (1, 0)
    pcs.append(PolicyComparison(trajectory_occupancy(w[i], (H, S, A)), trajectory_occupancy(w[j], (H, S, A)),
                                alpha=alpha))
    case.rows.append(alpha * _segment_row(w[j]) - _segment_row(w[i]))
    case.rhs.append(0.0)
    fs = FeasibleSet(case.space, (), (), pcs)
    m, M = _check_lp(fs, case)
    _check_first_order(fs, case, m, M)


def test_segments_at_different_starts():
    case = Case(seed=7)
    st, ac = sample_trajectories(case.env, random_policy(S, A, H, generator=case.g), 12, generator=case.g)
    comps = []
    for k, (L, s1, s2) in enumerate([(1, 0, 2), (2, 0, 1), (2, 1, 1), (1, 1, 1), (3, 0, 0), (1, 2, 0)]):
        a = Trajectory(st[2 * k, s1:s1 + L], ac[2 * k, s1:s1 + L], start=s1)
        b = Trajectory(st[2 * k + 1, s2:s2 + L], ac[2 * k + 1, s2:s2 + L], start=s2)
        pref, rej = (a, b) if float(a.ret(case.r)) >= float(b.ret(case.r)) else (b, a)
        comps.append(TrajectoryComparison(pref, rej, 0.05))
        case.rows.append(_segment_row(rej) - _segment_row(pref))
        case.rhs.append(0.05)
    fs = FeasibleSet(case.space, (), comps)
    rows, _ = fs.comparison_rows()
    torch.testing.assert_close(rows, torch.stack(case.rows).reshape(len(comps), -1), rtol=0, atol=0)
    torch.testing.assert_close(fs.gradient_norms(case.theta), rows.norm(dim=-1), rtol=0, atol=1e-12)
    m, M = _check_lp(fs, case)
    _check_first_order(fs, case, m, M)


def test_the_optimal_expert_has_no_slater_point_and_matches_the_reference():
    case = Case(seed=8)
    mdp = random_mdp(S, A, H, generator=case.g)
    Jall = _deterministic_occupancies(mdp)
    best = Jall[int((Jall * case.r).sum((-3, -2, -1)).argmax())]  # an optimal deterministic expert for r*
    demo = Demonstration.optimal(mdp, best)
    assert demo.t == 0.0 and demo.sign == 1
    case.rows += [d - best for d in Jall]
    case.rhs += [0.0] * len(Jall)
    fs = FeasibleSet(case.space, [demo])
    assert abs(slater_slack(fs).xi) <= 1e-9
    _check_lp(fs, case)


def test_bad_demonstrations_in_batches_and_on_sparse_transitions():
    case = Case(seed=1)
    demos = [case.demonstration(+1, 0.3), case.demonstration(-1, 0.05)]
    st, ac = sample_trajectories(case.env, random_policy(S, A, H, generator=case.g), 4, generator=case.g)
    w = [Trajectory(st[i], ac[i]) for i in range(4)]
    sets = [FeasibleSet(case.space, demos, [TrajectoryComparison(w[0], w[1], 1.0)]),
            FeasibleSet(case.space, demos, [TrajectoryComparison(w[2], w[3], 1.0), TrajectoryComparison(w[1], w[0], 1.0)])]
    batch = FeasibleSet.stack(sets)
    thetas = torch.rand(2, case.space.dim, generator=case.g, dtype=torch.float64)
    for sparse in (True, False):  # both storages of the transitions evaluate the same rows
        vals = batch.with_dynamics(sparse).values(thetas)
        for b in range(2):
            torch.testing.assert_close(vals[b, : sets[b].n_constraints], sets[b].values(thetas[b]), rtol=0, atol=1e-12)
    exact = [lp_bounds(s, case.c) for s in sets]
    c = case.c.expand(2, H, S, A)
    for lo, hi in (pdsm_bounds(batch, c, PDSMConfig(warn=False)), pdhg_bounds(batch, c, PDHGConfig(warn=False, sparse=True))):
        for b in range(2):
            assert abs(float(lo.value[b] - exact[b][0].value)) <= 0.01 * H
            assert abs(float(hi.value[b] - exact[b][1].value)) <= 0.01 * H


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_the_new_rows_on_cuda_match_cpu():
    case = Case(seed=1)
    demos = [case.demonstration(+1, 0.3), case.demonstration(-1, 0.05)]
    st, ac = sample_trajectories(case.env, random_policy(S, A, H, generator=case.g), 2, generator=case.g)
    seg = [TrajectoryComparison(Trajectory(st[0, 1:], ac[0, 1:], start=1), Trajectory(st[1, :2], ac[1, :2], start=0),
                                0.5)]
    band = BTLTrajectoryComparison(Trajectory(st[0], ac[0]), Trajectory(st[1], ac[1]), 0.6, 1.0, 0.3).rows()
    fs = FeasibleSet(case.space, demos, seg + list(band),
                     [PolicyComparison(case.policy_occupancy(), case.policy_occupancy(), 0.2, alpha=0.7)])
    gpu = fs.to("cuda")
    thetas = torch.rand(3, case.space.dim, generator=case.g, dtype=torch.float64)
    torch.testing.assert_close(gpu.values(thetas.cuda()).cpu(), fs.values(thetas), rtol=0, atol=1e-12)
    lo, hi = lp_bounds(fs, case.c)
    for lo_g, hi_g in (pdsm_bounds(gpu, case.c.cuda(), PDSMConfig(warn=False)),
                       pdhg_bounds(gpu, case.c.cuda(), PDHGConfig(warn=False))):
        assert abs(float(lo_g.value) - float(lo.value)) <= 0.01 * H
        assert abs(float(hi_g.value) - float(hi.value)) <= 0.01 * H
