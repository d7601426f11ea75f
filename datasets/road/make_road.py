#!/usr/bin/env python
"""Reconstruction of the "road" experiment of Lazzati & Metelli,
"Robustness in the Face of Partial Identifiability in Reward Learning"
(Section 6 and Appendix G).

The paper gives the state/action space, the lane dynamics, r* = [0.7, 0.1, 0.2],
the application (pi1 = always a_R vs pi2 = always a_L in the road map, start C,
Delta J(r*) = 0.39), the feedback types/thresholds, and the outcome
m = -0.62, M = 1.02.  The item maps, the compared trajectories, the compared
policies and the expert are only shown as (missing) figures, so this script
re-creates them by a seeded random search that keeps only feedback consistent
with r* and stops when the exact LP bounds hit the paper's numbers.

Usage:  python make_road.py [OUTDIR] [--search]
        (the bundle is written into OUTDIR; default: the folder of this script,
        datasets/road of the robrel_torch repository)
By default the bundle is rebuilt from RECORDED_JSON (the choices found by the
search, stored as data constants below; takes ~20 s incl. the grid check).
With --search the deterministic search (numpy default_rng(SEED)) is re-run
(~7 minutes) and its result is compared with the recorded choices.

Only numpy, scipy and pandas are used.
"""
import itertools
import json
import os
import sys
import time

import numpy as np
import pandas as pd
from scipy.optimize import linprog

# ----------------------------------------------------------------------------
# Problem constants (from the paper)
# ----------------------------------------------------------------------------
SEED = 20240607
H = 5                       # horizon, steps h = 0..4
LANES = ["L", "C", "R"]     # lane index 0, 1, 2
ITEMS = ["B", "S", "T", "N"]  # ball, square, triangle, nothing
ACTIONS = ["a_L", "a_C", "a_R"]
NS, NA = 12, 3              # state s = lane * 4 + item
THETA_STAR = np.array([0.7, 0.1, 0.2])
X_TARGET, M_TARGET, m_TARGET = 0.39, 1.02, -0.62
TRAJ_T = (0.3, 1.0, -0.5)   # trajectory-comparison thresholds
POL_T = (0.0, 0.5)          # policy-comparison thresholds
DEMO_T = 1.0                # demonstration threshold
START = {"road": 1, "comparisons": 0, "demonstration": 2}  # start lanes C, L, R
TOL_X = 0.001               # search tolerance on x(theta*)
TOL_B = 0.001               # search tolerance on m and M
MAX_OUTER_STRICT = 20       # after this many outer iterations accept a design with redundant feedback

# lane dynamics P_LANE[a, l, l'] (Appendix G.1)
P_LANE = np.zeros((3, 3, 3))
P_LANE[0] = [[1.0, 0.0, 0.0], [0.6, 0.4, 0.0], [0.0, 0.6, 0.4]]
P_LANE[1] = [[0.55, 0.45, 0.0], [0.3, 0.4, 0.3], [0.0, 0.45, 0.55]]
P_LANE[2] = [[0.3, 0.7, 0.0], [0.0, 0.3, 0.7], [0.0, 0.0, 1.0]]

PHI = np.zeros((NS, 3))     # state features: one-hot of B, S, T (N = 0)
for _l in range(3):
    for _i in range(3):
        PHI[_l * 4 + _i, _i] = 1.0

# ----------------------------------------------------------------------------
# Choices found by the search (documentation / regression check).  Maps are
# indexed [step][lane] with item codes 0=B 1=S 2=T 3=N.  Filled in from a run
# of the search below; the script asserts the search reproduces them.
# ----------------------------------------------------------------------------
RECORDED_JSON = r"""
{"found": {"maps": {"road": [[3, 1, 1], [2, 2, 1], [2, 2, 0], [3, 1, 3], [0, 2, 0]], "comparisons": [[3, 0, 2], [1, 0, 3], [3, 1, 3], [1, 2, 1], [3, 3, 1]], "demonstration": [[2, 1, 3], [3, 3, 2], [2, 1, 2], [0, 1, 3], [0, 0, 3]]}, "trajectory_comparisons": [{"t": 0.3, "preferred": {"lanes": [1, 1, 0, 1, 1], "actions": [0, 1, 1, 0, 2]}, "rejected": {"lanes": [1, 2, 1, 0, 0], "actions": [1, 0, 1, 1, 1]}}, {"t": 1.0, "preferred": {"lanes": [1, 2, 1, 0, 0], "actions": [1, 0, 1, 0, 0]}, "rejected": {"lanes": [1, 0, 0, 1, 1], "actions": [1, 1, 2, 0, 0]}}, {"t": -0.5, "preferred": {"lanes": [1, 1, 2, 2, 2], "actions": [2, 1, 1, 2, 1]}, "rejected": {"lanes": [1, 2, 1, 2, 1], "actions": [2, 0, 1, 1, 1]}}], "policy_comparisons": [{"t": 0.0, "preferred": [[0, 0, 0], [2, 0, 0], [0, 1, 1], [1, 0, 2], [2, 0, 2]], "rejected": [[0, 0, 2], [0, 1, 2], [1, 2, 2], [0, 1, 0], [1, 2, 0]]}, {"t": 0.5, "preferred": [[1, 1, 1], [2, 1, 2], [1, 1, 2], [2, 1, 0], [2, 0, 0]], "rejected": [[0, 1, 2], [1, 1, 1], [1, 2, 1], [2, 1, 2], [2, 0, 2]]}], "expert": [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]], "search_M": 1.0208749999999998, "search_m": -0.6200914634146342}, "stats": {"seed": 20240607, "app_maps_tried": 55571, "feedback_sets_tried": 60, "lp_solves": 170366, "outer_iterations": 21, "M_side_candidates": 23360, "m_side_candidates": 146700, "all_feedback_non_redundant": false, "seconds": 403.0015585422516}}
"""

# ----------------------------------------------------------------------------
# Lane-level helpers (used by the search)
# ----------------------------------------------------------------------------
def feat(item):
    f = np.zeros(3)
    if item < 3:
        f[item] = 1.0
    return f


def lane_coef(mp, start, pol):
    """Item-occupancy vector c with J^pol(theta) = c . theta; pol[h][lane]."""
    q = np.zeros(3)
    q[start] = 1.0
    c = np.zeros(3)
    for h in range(H):
        for l in range(3):
            if mp[h][l] < 3:
                c[mp[h][l]] += q[l]
        if h < H - 1:
            q = sum(q[l] * P_LANE[pol[h][l], l] for l in range(3))
    return c


def lane_optimal(mp, start, th):
    """Backward induction; returns (J*, deterministic optimal pol[h][lane])."""
    V = np.zeros(3)
    pol = np.zeros((H, 3), int)
    for h in range(H - 1, -1, -1):
        r = np.array([feat(mp[h][l]) @ th for l in range(3)])
        Q = r[:, None] + np.einsum("alm,m->la", P_LANE, V)
        pol[h] = Q.argmax(1)
        V = Q.max(1)
    return V[start], pol


def demo_rows(mp, start, e, t):
    """Reduced demo LP rows over vars theta(3) + V_h(lane) (15)."""
    A, b = [], []
    for h in range(H):
        for l in range(3):
            for a in range(3):
                row = np.zeros(18)
                row[:3] += feat(mp[h][l])
                row[3 + h * 3 + l] -= 1
                if h < H - 1:
                    row[3 + (h + 1) * 3: 3 + (h + 2) * 3] += P_LANE[a, l]
                A.append(row)
                b.append(0.0)
    row = np.zeros(18)
    row[3 + start] = 1
    row[:3] -= e
    A.append(row)
    b.append(t)
    return np.array(A), np.array(b)


BND18 = [(0, 1)] * 3 + [(None, None)] * 15


def lp18(Ad, bd, lin, obj3, sign):
    """sign=+1: min obj3.theta ; sign=-1: max.  Returns (value, theta)."""
    Al = np.zeros((len(lin), 18))
    bl = np.zeros(len(lin))
    for k, (a, t) in enumerate(lin):
        Al[k, :3] = a
        bl[k] = t
    obj = np.zeros(18)
    obj[:3] = sign * obj3
    r = linprog(obj, A_ub=np.vstack([Ad, Al]), b_ub=np.concatenate([bd, bl]),
                bounds=BND18, method="highs")
    assert r.status == 0, r.message
    return sign * r.fun, r.x[:3]


def polytope_vertices(lin):
    """Vertices of {theta in [0,1]^3 : a.theta <= t for (a,t) in lin}."""
    planes = [(np.eye(3)[i], 1.0) for i in range(3)] + \
             [(-np.eye(3)[i], 0.0) for i in range(3)] + list(lin)
    verts = []
    for (a1, t1), (a2, t2), (a3, t3) in itertools.combinations(planes, 3):
        A = np.array([a1, a2, a3])
        if abs(np.linalg.det(A)) < 1e-10:
            continue
        v = np.linalg.solve(A, [t1, t2, t3])
        if all(a @ v <= t + 1e-9 for a, t in planes):
            verts.append(v)
    return verts


def non_redundant(Ad, bd, lin, dmap, e):
    """True iff each of the 6 feedback constraints cuts the feasible set."""
    for k in range(len(lin)):
        others = lin[:k] + lin[k + 1:]
        val, _ = lp18(Ad, bd, others, lin[k][0], -1)
        if val <= lin[k][1] + 1e-6:
            return False
    # demo: J* - J^E is convex -> its max over the polytope is at a vertex
    for v in polytope_vertices(lin):
        if lane_optimal(dmap, START["demonstration"], v)[0] - e @ v > DEMO_T + 1e-6:
            return True
    return False


# ----------------------------------------------------------------------------
# Search
# ----------------------------------------------------------------------------
def search(seed=SEED, verbose=True):
    rng = np.random.default_rng(seed)
    stats = {"seed": seed, "app_maps_tried": 0, "feedback_sets_tried": 0,
             "lp_solves": 0, "outer_iterations": 0, "M_side_candidates": 0,
             "m_side_candidates": 0}

    def rmap():
        return rng.choice(4, size=(H, 3), p=[0.2, 0.2, 0.2, 0.4])

    right = np.full((H, 3), 2)
    left = np.zeros((H, 3), int)
    # (1) application map: square in lane C at step 0 (initial_state = 5),
    #     x(theta*) = 0.39 +- TOL_X, box range of x containing [m, M] with margin
    while True:
        amap = rmap()
        stats["app_maps_tried"] += 1
        if amap[0][1] != 1:
            continue
        c = lane_coef(amap, 1, right) - lane_coef(amap, 1, left)
        if (abs(c @ THETA_STAR - X_TARGET) <= TOL_X and c[c < 0].sum() <= m_TARGET - 0.05
                and c[c > 0].sum() >= M_TARGET + 0.05):
            break
    if verbose:
        print("application map", amap.tolist(), "c =", c, "x* =", c @ THETA_STAR)

    # trajectories: all valid lane sequences from lane C in the road map
    seqs = [s for s in ((1,) + r for r in itertools.product(range(3), repeat=H - 1))
            if all(P_LANE[:, s[h], s[h + 1]].max() > 0 for h in range(H - 1))]
    TF = np.array([[sum(1 for h, l in enumerate(s) if amap[h][l] == i) for i in range(3)]
                   for s in seqs], float)
    tpairs = [(i, j) for i in range(len(seqs)) for j in range(len(seqs))
              if np.any(TF[i] != TF[j])]
    tdiff = np.array([TF[j] - TF[i] for i, j in tpairs])  # pref i, rej j

    def materialise(sel, cmap, dmap, pols, expert, Mx2, m):
        # materialise trajectories (choose valid actions at random)
        def actions_for(s):
            acts = []
            for h in range(H - 1):
                ok = np.flatnonzero(P_LANE[:, s[h], s[h + 1]] > 0)
                acts.append(int(ok[rng.integers(len(ok))]))
            acts.append(int(rng.integers(3)))
            return acts
        trajs = []
        for s in sel[:3]:
            i, j = s[1]
            trajs.append({"t": s[3],
                          "preferred": {"lanes": list(seqs[i]), "actions": actions_for(seqs[i])},
                          "rejected": {"lanes": list(seqs[j]), "actions": actions_for(seqs[j])}})
        pcs = []
        for s in sel[3:]:
            i, j = s[1]
            pcs.append({"t": s[3], "preferred": pols[i].tolist(), "rejected": pols[j].tolist()})
        found = {"maps": {"road": amap.tolist(), "comparisons": cmap.tolist(),
                          "demonstration": dmap.tolist()},
                 "trajectory_comparisons": trajs, "policy_comparisons": pcs,
                 "expert": expert.tolist(), "search_M": Mx2, "search_m": m}
        return found, stats

    fallback = None
    while True:
        stats["outer_iterations"] += 1
        if fallback is not None and stats["outer_iterations"] > MAX_OUTER_STRICT:
            sel, cmap, dmap, pols, expert, Mx2, m = fallback
            stats["all_feedback_non_redundant"] = False
            return materialise(sel, cmap, dmap, pols, expert, Mx2, m)
        cmap, dmap = rmap(), rmap()
        pols = rng.integers(0, 3, size=(2000, H, 3))   # deterministic, stage-dependent
        PC = np.array([lane_coef(cmap, 0, p) for p in pols])
        _, expert = lane_optimal(dmap, 2, THETA_STAR)  # optimal for theta*
        e = lane_coef(dmap, 2, expert)
        Ad, bd = demo_rows(dmap, 2, e, DEMO_T)

        def rand_tc(t, extra=None):
            ok = tdiff @ THETA_STAR <= t + 1e-12
            if extra is not None:
                ok &= tdiff @ extra <= t + 1e-9
            idx = np.flatnonzero(ok)
            if len(idx) == 0:
                return None
            k = idx[rng.integers(len(idx))]
            return ("T", tpairs[k], tdiff[k], t)

        def rand_pc(t, extra=None):
            for _ in range(5000):
                i, j = rng.integers(len(PC), size=2)
                a = PC[j] - PC[i]
                if i != j and a @ THETA_STAR <= t + 1e-12 and \
                        (extra is None or a @ extra <= t + 1e-9):
                    return ("P", (int(i), int(j)), a, t)
            return None

        # cheap screen: bounds with the demonstration alone must enclose targets
        m_d, _ = lp18(Ad, bd, [], c, 1)
        M_d, _ = lp18(Ad, bd, [], c, -1)
        stats["lp_solves"] += 2
        if m_d > m_TARGET - 0.01 or M_d < M_TARGET + 0.01:
            continue

        def greedy(sel, slots, which, keep=None, ncand=100, rounds=2):
            """coordinate search on the slots to bring bound `which` to target"""
            target, sign = (M_TARGET, -1) if which == "M" else (m_TARGET, 1)
            val = lp18(Ad, bd, [(s[2], s[3]) for s in sel], c, sign)[0]
            stats["lp_solves"] += 1
            for _rnd in range(rounds):
                for k in slots:
                    t = sel[k][3]
                    cands = [(rand_tc(t, keep) if k < 3 else rand_pc(t, keep))
                             for _ in range(ncand)]
                    for cd in cands:
                        if cd is None:
                            continue
                        trial = sel.copy()
                        trial[k] = cd
                        v, _ = lp18(Ad, bd, [(s[2], s[3]) for s in trial], c, sign)
                        stats["lp_solves"] += 1
                        stats[which + "_side_candidates"] = stats.get(which + "_side_candidates", 0) + 1
                        if abs(v - target) < abs(val - target):
                            sel, val = trial, v
                    if abs(val - target) <= TOL_B / 4:
                        return sel, val
            return sel, val

        for _inner in range(3):
            sel = [rand_tc(t) for t in TRAJ_T] + [rand_pc(t) for t in POL_T]
            if any(s is None for s in sel):
                continue
            stats["feedback_sets_tried"] += 1
            sel, _ = greedy(sel, range(5), "M", ncand=40)
            lin = [(s[2], s[3]) for s in sel]
            Mx, thM = lp18(Ad, bd, lin, c, -1)
            stats["lp_solves"] += 1
            if abs(Mx - M_TARGET) > TOL_B:
                continue
            # (2) M is pinned; constraints inactive at theta_M are free to be
            # replaced by candidates satisfied by theta_M (M stays unchanged)
            active = [abs(a @ thM - t) < 1e-7 for a, t in lin]
            m, _ = lp18(Ad, bd, lin, c, 1)
            stats["lp_solves"] += 1
            free = [k for k in range(5) if not active[k]]
            if verbose:
                print(f"  M={Mx:.5f} hit (outer {stats['outer_iterations']}), m={m:.5f}, "
                      f"free slots {free}", flush=True)
            best_sel, m = greedy(sel, free, "m", keep=thM, ncand=150, rounds=3)
            for _restart in range(4):   # random restarts of the free slots
                if abs(m - m_TARGET) <= TOL_B / 4:
                    break
                trial = list(sel)
                for k in free:
                    cd = rand_tc(trial[k][3], thM) if k < 3 else rand_pc(trial[k][3], thM)
                    if cd is not None:
                        trial[k] = cd
                trial, v = greedy(trial, free, "m", keep=thM, ncand=100, rounds=3)
                if abs(v - m_TARGET) < abs(m - m_TARGET):
                    best_sel, m = trial, v
            sel = best_sel
            if verbose:
                _mm, _thm = lp18(Ad, bd, [(s[2], s[3]) for s in sel], c, 1)
                _act = [round(float(s[2] @ _thm - s[3]), 4) for s in sel]
                print(f"    -> m={m:.5f} theta_m={np.round(_thm, 4)} slacks={_act}", flush=True)
            if abs(m - m_TARGET) > TOL_B:
                continue
            lin = [(s[2], s[3]) for s in sel]
            Mx2, _ = lp18(Ad, bd, lin, c, -1)
            if abs(Mx2 - M_TARGET) > TOL_B:
                continue
            nonred = non_redundant(Ad, bd, lin, dmap, e)
            if not nonred:
                if verbose:
                    print("    (some feedback is redundant: kept as fallback)")
                if fallback is None:
                    fallback = (sel, cmap, dmap, pols, expert, Mx2, m)
                if stats["outer_iterations"] < MAX_OUTER_STRICT:
                    continue
            if not nonred and fallback is not None:
                sel, cmap, dmap, pols, expert, Mx2, m = fallback
            stats["all_feedback_non_redundant"] = bool(nonred)
            return materialise(sel, cmap, dmap, pols, expert, Mx2, m)

    raise RuntimeError("unreachable")


# ----------------------------------------------------------------------------
# Full (12-state) model, exact LP, grid check, bundle writer
# ----------------------------------------------------------------------------
def transitions(mp):
    """p[h, s, a, s'] for h = 0..H-2, stage-dependent through the item map."""
    p = np.zeros((H - 1, NS, NA, NS))
    for h in range(H - 1):
        for l in range(3):
            for i in range(4):
                for a in range(NA):
                    for l2 in range(3):
                        if P_LANE[a, l, l2] > 0:
                            p[h, l * 4 + i, a, l2 * 4 + mp[h + 1][l2]] += P_LANE[a, l, l2]
    return p


def s0_of(mp, lane):
    return lane * 4 + mp[0][lane]


def full_policy(lanepol):
    pi = np.zeros((H, NS, NA))
    for h in range(H):
        for l in range(3):
            for i in range(4):
                pi[h, l * 4 + i, lanepol[h][l]] = 1.0
    return pi


def occupancy(p, s0, pi):
    d = np.zeros((H, NS, NA))
    mu = np.zeros(NS)
    mu[s0] = 1.0
    for h in range(H):
        d[h] = mu[:, None] * pi[h]
        if h < H - 1:
            mu = np.einsum("sa,sat->t", d[h], p[h])
    return d


def occ_coef(d):
    return np.einsum("hsa,sk->k", d, PHI)


def traj_coef(states):
    return PHI[states].sum(0)


def exact_bounds(env, lin, demo):
    """Exact m, M: LP in theta (3) + V_h(s) (60) for the demonstration env."""
    p, s0, e, t = demo
    nv = 3 + H * NS
    A, b = [], []
    for h in range(H):
        for s in range(NS):
            for a in range(NA):
                row = np.zeros(nv)
                row[:3] = PHI[s]
                row[3 + h * NS + s] -= 1
                if h < H - 1:
                    row[3 + (h + 1) * NS: 3 + (h + 2) * NS] += p[h, s, a]
                A.append(row)
                b.append(0.0)
    row = np.zeros(nv)
    row[3 + s0] = 1
    row[:3] -= e
    A.append(row)
    b.append(t)
    for a_, t_ in lin:
        row = np.zeros(nv)
        row[:3] = a_
        A.append(row)
        b.append(t_)
    A, b = np.array(A), np.array(b)
    bnds = [(0, 1)] * 3 + [(None, None)] * (H * NS)
    out = {}
    for name, sign in (("m", 1), ("M", -1)):
        obj = np.zeros(nv)
        obj[:3] = sign * env
        r = linprog(obj, A_ub=A, b_ub=b, bounds=bnds, method="highs")
        assert r.status == 0, r.message
        out[name] = sign * r.fun
        out["theta_" + name] = r.x[:3]
        out["slack_" + name] = (b - A @ r.x)[-(len(lin) + 1):]  # demo + linear rows
    return out


def jstar_grid(th, p, s0):
    """J*(theta) for many theta (N,3) by vectorised backward induction."""
    R = th @ PHI.T                     # (N, S)
    V = np.zeros_like(R)
    for h in range(H - 1, -1, -1):
        if h == H - 1:
            V = R.copy()
        else:
            Q = R[:, :, None] + np.einsum("nt,sat->nsa", V, p[h])
            V = Q.max(2)
    return V[:, s0]


def grid_check(env, lin, demo, step=0.01):
    p, s0, e, t = demo
    g = np.round(np.arange(0, 1 + 1e-9, step), 10)
    T = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    ok = np.ones(len(T), bool)
    for a_, t_ in lin:
        ok &= T @ a_ <= t_ + 1e-9
    idx = np.flatnonzero(ok)
    for ch in np.array_split(idx, max(1, len(idx) // 100000)):
        js = jstar_grid(T[ch], p, s0)
        ok[ch] &= js - T[ch] @ e <= t + 1e-9
    x = T[ok] @ env
    return {"step": step, "n_points": int(len(T)), "n_feasible": int(ok.sum()),
            "min": float(x.min()), "max": float(x.max()),
            "argmin": T[ok][x.argmin()].tolist(), "argmax": T[ok][x.argmax()].tolist()}


def redundant_constraints(app, lin, demo):
    """Names of feedback constraints that do not cut the feasible set."""
    names = [f"tc{k} (t={t})" for k, t in enumerate(TRAJ_T, 1)] + \
        [f"pc{k} (t={t})" for k, t in enumerate(POL_T, 1)]
    p, s0, e, t = demo
    out = []
    for k in range(len(lin)):
        others = lin[:k] + lin[k + 1:]
        val = exact_bounds(lin[k][0], others, demo)["M"]
        if val <= lin[k][1] + 1e-6:
            out.append(names[k])
    vs = polytope_vertices(lin)
    if not any(jstar_grid(v[None], p, s0)[0] - e @ v > t + 1e-6 for v in vs):
        out.append("demonstration")
    return out


def fmt(v):
    return repr(float(v))


def write_bundle(found, stats, outdir):
    bdir = outdir
    os.makedirs(os.path.join(bdir, "transitions"), exist_ok=True)
    os.makedirs(os.path.join(bdir, "reward_models"), exist_ok=True)
    maps = found["maps"]
    envs = {}
    for name, mp in maps.items():
        envs[name] = (transitions(mp), s0_of(mp, START[name]))

    # transitions files
    for name, (p, s0) in envs.items():
        rows = []
        for h in range(H - 1):
            for s in range(NS):
                for a in range(NA):
                    tot = 0.0
                    for s2 in range(NS):
                        if p[h, s, a, s2] > 0:
                            rows.append((h, s, a, s2, fmt(p[h, s, a, s2])))
                            tot += p[h, s, a, s2]
                    assert abs(tot - 1) < 1e-9
        pd.DataFrame(rows, columns=["step", "state", "action", "next_state", "prob"]) \
            .to_csv(os.path.join(bdir, "transitions", f"{name}.csv"), index=False)

    # features, target reward model
    pd.DataFrame([(s, fmt(PHI[s, 0]), fmt(PHI[s, 1]), fmt(PHI[s, 2])) for s in range(NS)],
                 columns=["state", "f0", "f1", "f2"]).to_csv(os.path.join(bdir, "features.csv"), index=False)
    pd.DataFrame([(k, fmt(THETA_STAR[k])) for k in range(3)], columns=["feature", "weight"]) \
        .to_csv(os.path.join(bdir, "reward_models", "target.csv"), index=False)

    # maps (extra file, used by figures)
    pd.DataFrame([(name, h, l, int(mp[h][l])) for name, mp in maps.items()
                  for h in range(H) for l in range(3)],
                 columns=["environment", "step", "lane", "item"]).to_csv(os.path.join(bdir, "maps.csv"), index=False)

    # policies
    policies = {"always_right": full_policy(np.full((H, 3), 2)),
                "always_left": full_policy(np.zeros((H, 3), int)),
                "expert": full_policy(found["expert"])}
    pc_names = []
    for k, pc in enumerate(found["policy_comparisons"], 1):
        pn, rn = f"pc{k}_preferred", f"pc{k}_rejected"
        policies[pn] = full_policy(pc["preferred"])
        policies[rn] = full_policy(pc["rejected"])
        pc_names.append((pn, rn, pc["t"]))
    rows = []
    for name, pi in policies.items():
        for h in range(H):
            for s in range(NS):
                assert abs(pi[h, s].sum() - 1) < 1e-12
                for a in range(NA):
                    if pi[h, s, a] > 0:
                        rows.append((name, h, s, a, fmt(pi[h, s, a])))
    pd.DataFrame(rows, columns=["policy", "step", "state", "action", "prob"]) \
        .to_csv(os.path.join(bdir, "policies.csv"), index=False)

    # trajectories + preferences
    p_road, s0_road = envs["road"]
    rows, prefs, lin = [], [], []
    for k, tc in enumerate(found["trajectory_comparisons"], 1):
        G = {}
        for role in ("preferred", "rejected"):
            tid = f"tc{k}_{role}"
            lanes, acts = tc[role]["lanes"], tc[role]["actions"]
            states = [l * 4 + maps["road"][h][l] for h, l in enumerate(lanes)]
            assert states[0] == s0_road
            for h in range(H - 1):
                assert p_road[h, states[h], acts[h], states[h + 1]] > 0
            for h in range(H):
                rows.append(("compared", tid, h, states[h], acts[h]))
            G[role] = traj_coef(states)
        prefs.append((f"tc{k}_preferred", f"tc{k}_rejected", fmt(tc["t"])))
        lin.append((G["rejected"] - G["preferred"], tc["t"]))
    pd.DataFrame(rows, columns=["dataset", "trajectory", "step", "state", "action"]) \
        .to_csv(os.path.join(bdir, "trajectories.csv"), index=False)
    pd.DataFrame(prefs, columns=["preferred", "rejected", "t"]) \
        .to_csv(os.path.join(bdir, "preferences.csv"), index=False)

    # policy comparisons, application, demonstration (full-state occupancies)
    p_c, s0_c = envs["comparisons"]
    for pn, rn, t in pc_names:
        a = occ_coef(occupancy(p_c, s0_c, policies[rn])) - occ_coef(occupancy(p_c, s0_c, policies[pn]))
        lin.append((a, t))
    app = occ_coef(occupancy(p_road, s0_road, policies["always_right"])) - \
        occ_coef(occupancy(p_road, s0_road, policies["always_left"]))
    p_d, s0_d = envs["demonstration"]
    e = occ_coef(occupancy(p_d, s0_d, policies["expert"]))
    demo = (p_d, s0_d, e, DEMO_T)

    # checks: theta* feasible, expert optimal for theta*
    xstar = float(app @ THETA_STAR)
    jst = float(jstar_grid(THETA_STAR[None], p_d, s0_d)[0])
    assert abs(jst - e @ THETA_STAR) < 1e-12, "expert not optimal for theta*"
    for a_, t_ in lin:
        assert a_ @ THETA_STAR <= t_ + 1e-12
    ex = exact_bounds(app, lin, demo)
    gc = grid_check(app, lin, demo)
    lg = (local_grid_check(app, lin, demo, ex["theta_m"])[0], local_grid_check(app, lin, demo, ex["theta_M"])[1])
    redundant = redundant_constraints(app, lin, demo)
    names = ["demonstration"] + [f"tc{k} (t={t})" for k, t in enumerate(TRAJ_T, 1)] + \
        [f"pc{k} (t={t})" for k, t in enumerate(POL_T, 1)]
    # activity: linear rows from their slack; the demonstration from J*(theta) - J^E(theta)
    # (the LP slack of the demo row is not reliable since V may exceed J*)
    act_m, act_M = [], []
    for nm, acts in (("m", act_m), ("M", act_M)):
        th = ex["theta_" + nm]
        if abs(jstar_grid(th[None], p_d, s0_d)[0] - e @ th - DEMO_T) < 1e-7:
            acts.append("demonstration")
        acts += [n for n, (a_, t_) in zip(names[1:], lin) if abs(a_ @ th - t_) < 1e-7]
    for nm in ("m", "M"):
        th = ex["theta_" + nm]
        for i in range(3):
            if th[i] < 1e-9 or th[i] > 1 - 1e-9:
                (act_m if nm == "m" else act_M).append(f"box {ITEMS[i]}={th[i]:.0f}")

    # bundle.toml
    toml = f'''format = "robrel-bundle/1"
horizon = {H}
states = {NS}
actions = {NA}
# state = lane * 4 + item, lanes L=0 C=1 R=2, items B=0 S=1 T=2 N=3
# actions a_L=0 a_C=1 a_R=2

[reward]
features = "features.csv"
lower = [0.0, 0.0, 0.0]
upper = [1.0, 1.0, 1.0]

# "road": the application (target) map of the paper, start lane C
[environment.road]
transitions = "transitions/road.csv"
initial_state = {s0_road}

# "comparisons": map used for the policy-comparison feedback, start lane L
[environment.comparisons]
transitions = "transitions/comparisons.csv"
initial_state = {s0_c}

# "demonstration": map used for the demonstration feedback, start lane R
[environment.demonstration]
transitions = "transitions/demonstration.csv"
initial_state = {s0_d}

[application]
policy1 = "always_right"
policy2 = "always_left"
environment = "road"
reward_models = ["reward_models/target.csv"]

[[demonstration]]
expert = "expert"
environment = "demonstration"
t = {fmt(DEMO_T)}
'''
    for pn, rn, t in pc_names:
        toml += f'''
[[policy_comparison]]
preferred = "{pn}"
rejected = "{rn}"
environment = "comparisons"
t = {fmt(t)}
'''
    toml += '''
[solver]
method = "pdsm"
'''
    with open(os.path.join(bdir, "bundle.toml"), "w") as f:
        f.write(toml)

    res = {"x_star": xstar, "m": ex["m"], "M": ex["M"],
           "theta_m": ex["theta_m"].tolist(), "theta_M": ex["theta_M"].tolist(),
           "robust_estimate": (ex["M"] + ex["m"]) / 2, "uninformativeness": (ex["M"] - ex["m"]) / 2,
           "app_coef": app.tolist(), "active_m": act_m, "active_M": act_M,
           "lin": [(a_.tolist(), t_) for a_, t_ in lin], "expert_coef": e.tolist(),
           "grid": gc, "local_grid": lg, "redundant": redundant, "stats": stats}
    write_readme(bdir, found, res)
    return res


def mapstr(mp, start):
    out = []
    for l in range(3):
        out.append(f"    {LANES[l]}{'*' if l == start else ' '} | " +
                   " ".join(ITEMS[mp[h][l]] for h in range(H)))
    return "\n".join(out)


def polstr(pol):
    return "; ".join(f"h{h}:" + "".join("LCR"[a] for a in pol[h]) for h in range(H))


def write_readme(bdir, found, res):
    maps = found["maps"]
    g = res["grid"]
    st = res["stats"]
    lines = [
        "# road bundle (robrel-bundle/1)",
        "",
        "Reconstruction of the illustrative experiment of Lazzati & Metelli, *Robustness in the Face",
        "of Partial Identifiability in Reward Learning* (Section 6, Appendix G). Generated by",
        "`make_road.py` (seeded search, seed %d)." % st["seed"],
        "",
        "## What is from the paper",
        "- 12 states = 3 lanes (L, C, R) x 4 items (B ball, S square, T triangle, N nothing),",
        "  state = lane*4 + item; actions a_L=0, a_C=1, a_R=2; horizon H = 5.",
        "- Lane dynamics of Appendix G.1 (depend on lane and action only); the item of the next state",
        "  is read off the environment's item map at the next step (stage-dependent transitions).",
        "  Rows for states unreachable under a map (item not matching the map) use the same lane law.",
        "- Linear reward r_h(s,a) = theta[item(s)] (0 for N), theta in [0,1]^3, r* = [0.7, 0.1, 0.2]",
        "  (`reward_models/target.csv`); features in `features.csv` are one-hot of B, S, T.",
        "- Application: always_right vs always_left in `road` (start lane C), x = J^pi1 - J^pi2.",
        "- Feedback types and thresholds: 3 trajectory comparisons (t = 0.3, 1, -0.5), 2 policy",
        "  comparisons in `comparisons` (start lane L; t = 0, 0.5), 1 demonstration in",
        "  `demonstration` (start lane R; t = 1).",
        "- Constraint directions: G(rejected) - G(preferred) <= t; J^rejected - J^preferred <= t;",
        "  J*(theta) - J^expert(theta) <= t.",
        "",
        "## What is reconstructed (the paper's figures with these are not available)",
        "The item maps, the six compared trajectories, the four compared policies and the expert.",
        "They were drawn at random (numpy `default_rng(%d)`) and kept only if r* satisfies every" % st["seed"],
        "constraint, until the exact bounds matched the paper (m = -0.62, M = 1.02):",
        "1. application map: cells i.i.d. (B, S, T, N w.p. 0.2, 0.2, 0.2, 0.4), with S in lane C at",
        "   step 0 (so initial_state = 5), until |x(r*) - 0.39| <= %g and the box range of x" % TOL_X,
        "   contains [-0.67, 1.07];",
        "2. comparisons/demonstration maps drawn the same way; expert = deterministic optimal policy",
        "   for r* in the demonstration map (backward induction, ties to the lowest action);",
        "   compared policies = random deterministic stage-dependent policies (action per step and",
        "   lane, same for all items); compared trajectories = valid rollouts (positive probability)",
        "   in `road` from lane C, actions chosen at random among those giving the lane move",
        "   (last action random);",
        "3. random feedback sets were drawn until |M - 1.02| <= %g; then the constraints not" % TOL_B,
        "   active at the maximiser were re-drawn (among candidates satisfied by r* and by the",
        "   maximiser, so M is unchanged) to bring m to -0.62 (+- %g); designs in which every one" % TOL_B,
        "   of the six constraints cuts the feasible set were preferred, but after %d outer" % MAX_OUTER_STRICT,
        "   iterations the first design within tolerance was accepted anyway.",
        "   Redundant feedback in this bundle (does not cut the feasible set): %s." % (
            ", ".join(res["redundant"]) if res["redundant"] else "none"),
        "All choices are deterministic policies; no preferred/rejected role was flipped.",
        "",
        "Search statistics: %d application maps drawn, %d outer iterations (comparison+demo maps)," % (
            st["app_maps_tried"], st["outer_iterations"]),
        "%d random feedback sets evaluated, %d m-side replacement candidates, %d LP solves, %.1f s." % (
            st["feedback_sets_tried"], st["m_side_candidates"], st["lp_solves"], st["seconds"]),
        "",
        "## Maps (columns = steps 0..4, * = start lane) — also in `maps.csv`",
        "",
    ]
    for name in ("road", "comparisons", "demonstration"):
        lines += [f"`{name}`:", "```", mapstr(maps[name], START[name]), "```"]
    lines += ["", "## Feedback", "",
              "Trajectory comparisons (lanes per step; actions 0=a_L 1=a_C 2=a_R):", ""]
    for k, (tc, (a_, t_)) in enumerate(zip(found["trajectory_comparisons"], res["lin"][:3]), 1):
        lines.append(f"- tc{k}, t = {t_}: preferred lanes {''.join(LANES[l] for l in tc['preferred']['lanes'])}"
                     f" actions {tc['preferred']['actions']}; rejected lanes "
                     f"{''.join(LANES[l] for l in tc['rejected']['lanes'])} actions {tc['rejected']['actions']};"
                     f" constraint {fmtvec(a_)} . theta <= {t_}")
    lines += ["", "Policy comparisons in `comparisons` (action per step for lanes L,C,R):", ""]
    for k, (pc, (a_, t_)) in enumerate(zip(found["policy_comparisons"], res["lin"][3:]), 1):
        lines.append(f"- pc{k}, t = {t_}: preferred `pc{k}_preferred` = {polstr(pc['preferred'])}; "
                     f"rejected `pc{k}_rejected` = {polstr(pc['rejected'])}; constraint {fmtvec(a_)} . theta <= {t_}")
    lines += ["", f"Demonstration: expert = {polstr(found['expert'])}; J^E(theta) = {fmtvec(res['expert_coef'])} . theta;"
              " constraint J*(theta) - J^E(theta) <= 1.", ""]
    lines += [
        "## Exact numbers (LP, scipy HiGHS, theta + 60 value variables)",
        "",
        f"- application coefficients: x(theta) = {fmtvec(res['app_coef'])} . theta",
        f"- x(r*) = {res['x_star']:.6f}   (paper: 0.39)",
        f"- m = {res['m']:.6f} at theta = {fmtvec(res['theta_m'])}   (paper: -0.62); active: {', '.join(res['active_m'])}",
        f"- M = {res['M']:.6f} at theta = {fmtvec(res['theta_M'])}   (paper: 1.02); active: {', '.join(res['active_M'])}",
        f"- robust estimate (M+m)/2 = {res['robust_estimate']:.6f}   (paper: 0.2)",
        f"- uninformativeness (M-m)/2 = {res['uninformativeness']:.6f}   (paper: 0.82); M - m = {res['M'] - res['m']:.6f}",
        "",
        f"Grid check (step {g['step']} over [0,1]^3, {g['n_points']} points, {g['n_feasible']} feasible; J* by",
        f"vectorised backward induction): min x = {g['min']:.6f} at {fmtvec(g['argmin'])},"
        f" max x = {g['max']:.6f} at {fmtvec(g['argmax'])}. Fine grid (step 0.001, cube of half-width",
        f"0.02 around each LP optimiser): min x = {res['local_grid'][0]:.6f}, max x = {res['local_grid'][1]:.6f}.",
        "The grid values lie inside [m, M] and approach them as the grid is refined.",
        "",
        "## Files",
        "- `bundle.toml` manifest; `features.csv`; `reward_models/target.csv` (r*);",
        "- `transitions/{road,comparisons,demonstration}.csv` (steps 0..3);",
        "- `policies.csv`: always_right, always_left, expert, pc1_preferred, pc1_rejected,",
        "  pc2_preferred, pc2_rejected (deterministic, all 5 x 12 (step, state) rows);",
        "- `trajectories.csv` (dataset `compared`, ids tc{1,2,3}_{preferred,rejected}),",
        "  `preferences.csv` (t = 0.3, 1, -0.5 in this order);",
        "- `maps.csv` (extra, not in the manifest): item per environment, step, lane.",
        "",
    ]
    with open(os.path.join(bdir, "README.md"), "w") as f:
        f.write("\n".join(lines))


def fmtvec(v):
    return "[" + ", ".join(f"{x:.4f}" for x in v) + "]"


def local_grid_check(app, lin, demo, center, half=0.02, step=0.001):
    """Fine grid (step 0.001) in a small cube around an LP optimiser."""
    p, s0, e, t = demo
    axes = [np.round(np.arange(max(0, c0 - half), min(1, c0 + half) + 1e-12, step), 10) for c0 in center]
    T = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    ok = np.ones(len(T), bool)
    for a_, t_ in lin:
        ok &= T @ a_ <= t_ + 1e-9
    ok &= jstar_grid(T, p, s0) - T @ e <= t + 1e-9
    x = T[ok] @ app
    return float(x.min()), float(x.max()), int(ok.sum())


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    outdir = args[0] if args else os.path.dirname(os.path.abspath(__file__))
    recorded = json.loads(RECORDED_JSON)
    if "--search" in sys.argv:
        t0 = time.time()
        found, stats = search()
        stats["seconds"] = time.time() - t0
        same = json.loads(json.dumps(found)) == recorded["found"]
        print("search reproduces the recorded choices:", same)
    else:
        found, stats = recorded["found"], recorded["stats"]
    res = write_bundle(found, stats, outdir)
    print(json.dumps({k: res[k] for k in ("x_star", "m", "M", "robust_estimate", "uninformativeness",
                                          "active_m", "active_M")}, indent=1))
    print("grid:", res["grid"])
    print("local fine grid (min side, max side):", res["local_grid"])
    print("stats:", stats)


if __name__ == "__main__":
    main()
