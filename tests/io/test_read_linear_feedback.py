"""[[linear_feedback]] tables and their coefficient CSVs (per step, state, action or per feature): the rows equal
LinearFeedback built in Python, the report is the exact LP over them, bad input names the file, row and column."""

import json

import pytest
import torch

from robrel_torch import FeasibleSet, InputDataError, LinearFeedback, audit
from robrel_torch.app.cli import main
from robrel_torch.io import BundleSpec, read_bundle, write_bundle

from conftest import Problem


def _with_table(p, csv_text, table='coefficients = "lf.csv"\nt = 0.3', name="lf.csv"):
    (p.path / name).write_text(csv_text)
    man = (p.path / "bundle.toml").read_text() + f"\n[[linear_feedback]]\n{table}\n"
    (p.path / "bundle.toml").write_text(man)
    return p


def test_per_step_state_action_rows_in_a_tabular_bundle(tmp_path, capsys):
    # "r_0(1, 0) is worth at most 0.8 of trajectory logs-0": e_(0,1,0) - 0.8 d^omega <= 0.3
    p = Problem(tmp_path / "b")
    w = torch.zeros(3, 4, 2, dtype=torch.float64)
    w[0, 1, 0] += 1.0
    for h in range(3):
        w[h, int(p.st[0, h]), int(p.ac[0, h])] -= 0.8
    rows = "".join(f"{h},{s},{a},{float(w[h, s, a])!r}\n" for h, s, a in w.nonzero().tolist())
    _with_table(p, "step,state,action,coefficient\n" + rows)
    b = read_bundle(p.path)
    lf = LinearFeedback.from_reward_coefficients(p.space, w.unsqueeze(0), torch.tensor([0.3]))
    for name in ("a", "b"):
        fs = b.audits[name]
        assert fs.labels[-1] == "linear feedback 1" and fs.n_linear_feedback == 1
        torch.testing.assert_close(fs.lf_coef, lf.coefficients, rtol=0, atol=0)
        assert fs.lf_t.tolist() == [0.3]
    rc = main(["audit", str(p.path), "--json", "-", "--quiet", "--method", "lp"])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0
    for entry in rep["audits"]:
        fs = p.feasible_set(entry["audit"])
        direct = audit(FeasibleSet(fs.space, [_demo(p)], _tcs(fs), [_pc(p)], linear_feedback=lf), p.d1, p.d2,
                       method="lp")
        assert entry["m"] == pytest.approx(float(direct.m), abs=1e-9)
        assert entry["M"] == pytest.approx(float(direct.M), abs=1e-9)


def _tcs(fs):
    from robrel_torch import TrajectoryComparisons
    H, S, A = fs.space.shape
    base = torch.arange(H) * S * A
    un = lambda idx: ((idx - base) // A, (idx - base) % A)  # noqa: E731
    (ps, pa), (rs, ra) = un(fs.tc_preferred), un(fs.tc_rejected)
    return TrajectoryComparisons(ps, pa, rs, ra, fs.tc_t)


def _demo(p):
    from robrel_torch import Demonstration
    from conftest import empirical
    return Demonstration(p.demo_env, empirical(p.st, p.ac, *p.shape[1:]), 1.5)


def _pc(p):
    from robrel_torch import PolicyComparison
    return PolicyComparison(p.env.occupancy(p.pi1), p.env.occupancy(p.pi2), 0.4)


def test_feature_rows_and_reward_rows_in_a_feature_bundle(tmp_path):
    p = Problem(tmp_path / "b", features=True)
    _with_table(p, "feature,coefficient\n0,1.0\n2,-0.5\n", name="per_feature.csv",
                table='coefficients = "per_feature.csv"')
    _with_table(p, "step,state,action,coefficient\n1,2,0,2.0\n", name="per_entry.csv",
                table='coefficients = "per_entry.csv"\nt = -0.1')
    fs = read_bundle(p.path).audits["a"]
    assert fs.labels[-2:] == ("linear feedback 1", "linear feedback 2")
    torch.testing.assert_close(fs.lf_coef[0], torch.tensor([1.0, 0.0, -0.5], dtype=torch.float64), rtol=0, atol=0)
    torch.testing.assert_close(fs.lf_coef[1], 2.0 * p.phi[1, 2, 0], rtol=0, atol=0)  # pulled back: Phi^T w
    assert fs.lf_t.tolist() == [0.0, -0.1]


def test_write_bundle_round_trips_linear_feedback_btl_rows_and_the_temperature(tmp_path):
    p = Problem(tmp_path / "src")
    w = torch.zeros(3, 4, 2, dtype=torch.float64)
    w[1, 2, 1], w[2, 0, 0] = 0.5, -1.25
    prefs = [dict(row) for row in p.prefs] + [{"preferred": "logs-1", "rejected": "logs-2", "audit": "a",
                                               "probability": 0.75, "tolerance": 0.125}]
    spec = BundleSpec(environments={"main": p.env, "demo": p.demo_env}, policies={"pi1": p.pi1, "pi2": p.pi2},
                      datasets={"logs": (p.st, p.ac)}, preferences=prefs,
                      application={"policy1": "pi1", "policy2": "logs", "environment": "main"},
                      lower=-1.0, upper=1.0, linear_feedback=[{"coefficients": w, "t": 0.25}],
                      feedback={"temperature": 2.0})
    b = read_bundle(write_bundle(tmp_path / "out", spec))
    assert b.temperature == 2.0 and b.linear_feedback is not None
    torch.testing.assert_close(b.linear_feedback.coefficients, w.reshape(1, -1), rtol=0, atol=0)
    fs = b.audits["a"]
    lab = [x for x in fs.labels if x.startswith("preferences.csv row 7")]
    assert lab == ["preferences.csv row 7 (BTL lower)", "preferences.csv row 7 (BTL upper)"]
    c = 2.0 * torch.logit(torch.tensor(0.75, dtype=torch.float64))
    i = fs.labels.index(lab[0]) - fs.n_demonstrations
    torch.testing.assert_close(fs.tc_t[i:i + 2], torch.stack([0.125 - c, 0.125 + c]), rtol=0, atol=1e-15)


@pytest.mark.parametrize("csv_text, table, message", [
    ("step,state,action,coefficient\n0,1,0,1\n0,1,0,2\n", None,
     "lf.csv row 3: duplicate (step, state, action) (0, 1, 0); first given in row 2"),
    ("step,state,action,coefficient\n3,1,0,1\n", None, "lf.csv row 2, column 'step': step 3 is out of range 0..2"),
    ("step,state,action,coefficient\n0,1,0,nan\n", None,
     "lf.csv row 2, column 'coefficient': expected a finite coefficient, got 'nan' (not finite)"),
    ("step,state,coefficient\n0,1,1\n", None, "lf.csv row 1: columns step, state, coefficient; expected columns "
                                              "step, state, action, coefficient"),
    ("feature,coefficient\n0,1\n", None, "lf.csv row 1: columns feature, coefficient give a row per feature, but the "
                                         "bundle has tabular rewards"),
    ("step,state,action,weight\n0,1,0,1\n", None, "lf.csv row 1: missing column(s) 'coefficient'"),
    ("step,state,action,coefficient\n", 'coefficients = "missing.csv"', "bundle.toml: linear_feedback[0].coefficients: file 'missing.csv' not found in the bundle"),
    ("step,state,action,coefficient\n", "t = 0.1", "bundle.toml: linear_feedback[0].coefficients: missing required key"),
    ("step,state,action,coefficient\n", 'coefficients = "lf.csv"\nalpha = 1',
     "bundle.toml: linear_feedback[0].alpha: unknown key; allowed keys: coefficients, t"),
    ("step,state,action,coefficient\n", 'coefficients = "lf.csv"\nt = "x"',
     "bundle.toml: linear_feedback[0].t: expected a number, got 'x'"),
])
def test_bad_linear_feedback_names_file_row_and_column(tmp_path, csv_text, table, message):
    p = Problem(tmp_path / "b")
    _with_table(p, csv_text, table or 'coefficients = "lf.csv"\nt = 0.3')
    with pytest.raises(InputDataError) as exc:
        read_bundle(p.path)
    assert str(exc.value).startswith(message)
