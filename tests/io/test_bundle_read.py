import json

import pytest
import torch

from robrel_torch import audit
from robrel_torch.io.named_audits import solve_audits
from robrel_torch.app.cli import main
from robrel_torch.io import read_bundle
from robrel_torch.solvers.pdsm import PDSMConfig

from conftest import Problem


def _cli_report(capsys, path, *extra):
    rc = main(["audit", str(path), "--json", "-", "--quiet", *extra])
    out = capsys.readouterr().out
    return rc, json.loads(out)


@pytest.mark.parametrize("features", [False, True])
def test_round_trip_lp(tmp_path, capsys, features):
    p = Problem(tmp_path / "b", features=features)
    rc, rep = _cli_report(capsys, p.path, "--method", "lp")
    assert rc == 0
    assert [a["audit"] for a in rep["audits"]] == p.audit_names
    for a in rep["audits"]:
        direct = audit(p.feasible_set(a["audit"]), p.d1, p.d2, method="lp")
        assert a["m"] == pytest.approx(float(direct.m), abs=1e-9)
        assert a["M"] == pytest.approx(float(direct.M), abs=1e-9)
        assert a["m"] <= a["M"]


def test_read_bundle_objects(problem):
    b = read_bundle(problem.path)
    assert (b.H, b.S, b.A) == problem.shape
    assert torch.allclose(b.d1, problem.d1, atol=1e-12)
    assert torch.allclose(b.d2, problem.d2, atol=1e-12)
    assert torch.allclose(b.policies["pi1"], problem.pi1, atol=1e-12)
    assert torch.equal(b.datasets["logs"][0], problem.st)
    assert b.estimates == (0.1, -0.2)
    (src, theta), = b.reward_models
    assert src == "models/r.csv"
    assert torch.allclose(theta, problem.models["models/r.csv"].reshape(-1), atol=1e-15)
    fs = b.audits["a"]
    assert fs.labels[0] == "demonstration 1" and fs.labels[-1] == "policy comparison 1"
    assert fs.labels[1] == "preferences.csv row 2"  # the common row (empty audit) belongs to every audit
    assert b.audits["b"].labels[1] == "preferences.csv row 2"
    assert torch.allclose(b.environments["main"].transitions, problem.env.transitions, atol=1e-12)


def test_reward_models_and_feature_models(feature_problem, capsys):
    rc, rep = _cli_report(capsys, feature_problem.path, "--method", "lp")
    assert rc == 0
    est = rep["audits"][0]["estimates"]
    assert [e["source"] for e in est] == ["estimate", "estimate", "models/theta.csv"]
    theta = feature_problem.models["models/theta.csv"]
    c = feature_problem.d1 - feature_problem.d2
    x = float((c * feature_problem.space.reward(theta)).sum())
    assert est[2]["x"] == pytest.approx(x, abs=1e-12)
    assert isinstance(est[2]["in_feasible_set"], bool)
    assert len(rep["audits"][0]["reward_min"]) == 3  # theta of a feature reward


def test_batched_pdsm_matches_lp(problem):
    b = read_bundle(problem.path)
    audits = list(b.audits.items())
    cfg = PDSMConfig(iterations=4000, warn=False)
    pd = solve_audits(audits, b.c, method="pdsm", config=cfg)
    lp = solve_audits(audits, b.c, method="lp")
    for x, y in zip(pd, lp):
        assert x["solver"]["method"] == "pdsm" and y["solver"]["iterations"] is None
        assert abs(x["m"] - y["m"]) < 0.05 and abs(x["M"] - y["M"]) < 0.05


def test_state_features_and_defaults(tmp_path, capsys):
    p = Problem(tmp_path / "b")
    # replace tabular rewards by state features (state, f0, f1) and bounds given as lists
    (p.path / "phi.csv").write_text("state,f1,f0\n0,0.5,1\n1,0.25,0\n2,1,0.5\n3,0,0\n")
    man = (p.path / "bundle.toml").read_text().replace("[reward]\nlower = -1.0\nupper = 1.0",
                                                       '[reward]\nfeatures = "phi.csv"\nlower = [0.0, -1.0]')
    (p.path / "bundle.toml").write_text(man.replace('reward_models = ["models/r.csv"]\n', ""))
    b = read_bundle(p.path)
    assert b.space.dim == 2
    assert torch.equal(b.space.features[2, 2, 1], torch.tensor([0.5, 1.0], dtype=torch.float64))
    assert b.space.upper.tolist() == [1.0, 1.0] and b.space.lower.tolist() == [0.0, -1.0]
    rc, rep = _cli_report(capsys, p.path, "--method", "lp")
    assert rc == 0


def test_stationary_transitions_and_initial_law(tmp_path):
    p = Problem(tmp_path / "b")
    S, A = 4, 2
    rows = ["state,action,next_state,prob"]
    for s in range(S):
        for a in range(A):
            rows.append(f"{s},{a},{(s + a) % S},0.75")
            rows.append(f"{s},{a},{(s + a + 1) % S},0.25")
    (p.path / "env_demo.csv").write_text("\n".join(rows) + "\n")
    man = (p.path / "bundle.toml").read_text()
    man = man.replace('transitions = "env_demo.csv"\ninitial_state = ', 'transitions = "env_demo.csv"\n# ')
    man = man.replace('transitions = "env_demo.csv"\n', 'transitions = "env_demo.csv"\ninitial = [[0, 0.5], [3, 0.5]]\n')
    (p.path / "bundle.toml").write_text(man)
    b = read_bundle(p.path)
    env = b.environments["demo"]
    assert torch.equal(env.transitions[0], env.transitions[2])
    assert env.initial.tolist() == [0.5, 0.0, 0.0, 0.5]


def test_default_audit_and_bom(tmp_path):
    p = Problem(tmp_path / "b")
    text = (p.path / "preferences.csv").read_text()
    lines = [",".join(l.split(",")[:3]) for l in text.splitlines()]
    (p.path / "preferences.csv").write_bytes(b"\xef\xbb\xbf" + ("\n".join(" " + l + " " for l in lines) + "\n").encode())
    b = read_bundle(p.path)
    assert list(b.audits) == ["default"]
    assert b.audits["default"].n_trajectory_comparisons == len(lines) - 1


def test_reader_writes_nothing(problem):
    before = {q: q.read_bytes() for q in problem.path.rglob("*") if q.is_file()}
    read_bundle(problem.path)
    after = {q: q.read_bytes() for q in problem.path.rglob("*") if q.is_file()}
    assert before == after


def test_a_left_out_t_is_exactly_zero_in_every_manifest_table(tmp_path):
    """``t`` left out of ``[[demonstration]]`` (an optimal expert), ``[[policy_comparison]]`` and
    ``[[linear_feedback]]`` reads as exactly 0, the documented default, not a number near it."""
    from robrel_torch.io.bundle_write import BundleSpec, write_bundle

    p = Problem(tmp_path / "b")
    man = (p.path / "bundle.toml").read_text()
    assert man.count("t = 1.5\n") == 1 and man.count("t = 0.4\n") == 1
    (p.path / "bundle.toml").write_text(man.replace("t = 1.5\n", "").replace("t = 0.4\n", ""))
    fs = read_bundle(p.path).audits["a"]
    assert fs.demo_t.tolist() == [0.0] and fs.pc_t.tolist() == [0.0]
    g = torch.ones(1, 3, 4, 2, dtype=torch.float64)
    path = write_bundle(tmp_path / "lf", BundleSpec(environments={"main": p.env}, policies={"pi1": p.pi1, "pi2": p.pi2},
                                                    application={"policy1": "pi1", "policy2": "pi2", "environment": "main"},
                                                    linear_feedback=[{"coefficients": g[0]}]))
    assert "t =" not in (path / "bundle.toml").read_text().split("[[linear_feedback]]")[1]
    assert read_bundle(path).audits["default"].lf_t.tolist() == [0.0]
