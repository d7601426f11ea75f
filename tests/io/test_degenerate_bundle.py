"""Degenerate inputs through the bundle and the command: H=1, S=1, one action, identical
trajectories, no constraints, c = 0; the numbers match the closed form / the LP."""

from __future__ import annotations

import json

import pytest
import torch

from robrel_torch.app.cli import main
from robrel_torch.io import BundleSpec, read_bundle, trajectory_id, write_bundle
from robrel_torch.model.mdp import TabularMDP


def _audit(path, tmp_path, method, *extra):
    out = tmp_path / f"r_{method}.json"
    rc = main(["audit", str(path), "--method", method, "--json", str(out), "--quiet", *extra])
    return rc, json.loads(out.read_text()) if out.exists() else None


def _box(c, lo, hi):
    """Closed form without constraints: min / max of <c, r> over the box."""
    return float(torch.minimum(c * lo, c * hi).sum()), float(torch.maximum(c * lo, c * hi).sum())


def _bundle(tmp_path, H, S, A, *, prefs=(), same=False, pi2=None, lower=-1.0, upper=1.0, n=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    P = torch.rand(H, S, A, S, generator=g, dtype=torch.float64)
    env = TabularMDP(P / P.sum(-1, keepdim=True), torch.full((S,), 1.0 / S, dtype=torch.float64))
    pi = torch.rand(H, S, A, generator=g, dtype=torch.float64)
    pi = pi / pi.sum(-1, keepdim=True)
    st = torch.randint(0, S, (n, H), generator=g)
    ac = torch.randint(0, A, (n, H), generator=g)
    if same:
        st[:] = st[0]
        ac[:] = ac[0]
    pols = {"pi": pi, "pj": pi if pi2 is None else pi2}
    return write_bundle(tmp_path / "b", BundleSpec(
        environments={"e": env}, policies=pols, datasets={"d": (st, ac)}, preferences=list(prefs),
        application={"policy1": "pi", "policy2": "d", "environment": "e"}, lower=lower, upper=upper, shape=(H, S, A)))


@pytest.mark.parametrize("shape", [(1, 1, 1), (1, 3, 2), (3, 1, 2), (2, 2, 1)])
def test_no_constraints_closed_form(tmp_path, shape):
    path = _bundle(tmp_path, *shape)
    b = read_bundle(path)
    m, M = _box(b.c, -1.0, 1.0)
    for method in ("lp", "pdsm"):
        rc, rep = _audit(path, tmp_path, method)
        assert rc == 0
        a = rep["audits"][0]
        tol = 1e-9 if method == "lp" else 1e-3 * shape[0]
        assert abs(a["m"] - m) <= tol and abs(a["M"] - M) <= tol, (method, a["m"], m, a["M"], M)


def test_c_zero(tmp_path):
    """policy1 == policy2 (as a policy and as its own dataset): c = 0, m = M = 0."""
    path = _bundle(tmp_path, 2, 2, 2)
    man = path / "bundle.toml"
    man.write_text(man.read_text().replace('policy2 = "d"', 'policy2 = "pi"'))
    assert float(read_bundle(path).c.abs().max()) == 0.0
    for method in ("lp", "pdsm"):
        rc, rep = _audit(path, tmp_path, method)
        assert rc == 0 and abs(rep["audits"][0]["m"]) <= 1e-9 and abs(rep["audits"][0]["M"]) <= 1e-9


def test_identical_trajectories(tmp_path, capsys):
    """All trajectories identical: a comparison with t >= 0 is void; with t < 0 it is a one-node cycle."""
    ids = [trajectory_id("d", i) for i in range(3)]
    ok = [{"preferred": ids[0], "rejected": ids[1], "t": 0.0}, {"preferred": ids[1], "rejected": ids[2], "t": 0.3}]
    path = _bundle(tmp_path, 2, 2, 2, prefs=ok, same=True)
    b = read_bundle(path)
    m, M = _box(b.c, -1.0, 1.0)
    for method in ("lp", "pdsm"):
        rc, rep = _audit(path, tmp_path, method)
        assert rc == 0
        tol = 1e-9 if method == "lp" else 2e-3
        assert abs(rep["audits"][0]["m"] - m) <= tol and abs(rep["audits"][0]["M"] - M) <= tol
    bad = ok + [{"preferred": ids[2], "rejected": ids[0], "t": -0.1}]
    path = _bundle(tmp_path / "x", 2, 2, 2, prefs=bad, same=True)
    rc, rep = _audit(path, tmp_path, "lp")
    assert rc == 1
    err = rep["audits"][0]["error"]
    assert err["type"] == "InfeasibleFeedbackError"
    assert err["conflicting"] == ["preferences.csv row 4"]
    assert "cycle [preferences.csv row 4]" in err["message"]


def test_h1_s1_a1_with_comparisons(tmp_path):
    """H = S = A = 1: every trajectory is the same, every occupancy is 1, c = 0."""
    ids = [trajectory_id("d", i) for i in range(2)]
    path = _bundle(tmp_path, 1, 1, 1, prefs=[{"preferred": ids[0], "rejected": ids[1], "t": 0.0}], lower=0.0)
    for method in ("lp", "pdsm"):
        rc, rep = _audit(path, tmp_path, method)
        assert rc == 0 and rep["audits"][0]["m"] == pytest.approx(0, abs=1e-9)
        assert rep["audits"][0]["M"] == pytest.approx(0, abs=1e-9)
