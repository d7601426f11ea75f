"""preferences.csv with Bradley-Terry rows (probability, tolerance), the manifest's [feedback] temperature and BTL
[[policy_comparison]] tables: the audits equal feasible sets built directly in Python, and every bad input is one
clear error naming the file, row and column (or the manifest key)."""

import json
import re

import pytest
import torch

from robrel_torch import FeasibleSet, InputDataError, SlaterWarning, Trajectory, TrajectoryComparison, audit
from robrel_torch.app.cli import main
from robrel_torch.io import read_bundle
from robrel_torch.model.btl import BTLPolicyComparison, BTLTrajectoryComparison

from conftest import Problem

HEADER = "preferred,rejected,t,audit,probability,tolerance\n"
ROWS = ("logs-0,logs-1,0.5,,,\n"      # row 2: hard, every audit
        "logs-2,logs-3,,a,0.8,0.1\n"  # row 3: a band
        "logs-4,logs-5,,a,0.5,\n"     # row 4: a tie, an equality
        "logs-2,logs-4,0,b,,\n"       # row 5: hard
        "logs-6,logs-7,,b,0.3,0.05\n")  # row 6: a band


def _btl_bundle(tmp_path, rows=ROWS, header=HEADER, temperature="0.5", pc_extra=""):
    p = Problem(tmp_path / "b")
    (p.path / "preferences.csv").write_text(header + rows)
    man = (p.path / "bundle.toml").read_text()
    if pc_extra:
        man = man.replace('rejected = "pi2"\nenvironment = "main"\nt = 0.4', 'rejected = "pi2"\nenvironment = "main"\n'
                          + pc_extra)
    if temperature is not None:
        man += f"\n[feedback]\ntemperature = {temperature}\n"
    (p.path / "bundle.toml").write_text(man)
    return p


def _expected(p, beta, audit_rows):
    """The audit's feasible set from Python objects: hard rows and BTL bands in file order, then the shared rest."""
    traj = lambda i: Trajectory(p.st[i], p.ac[i])  # noqa: E731
    comps = []
    for i, k, t, q, tau in audit_rows:
        if q is None:
            comps.append(TrajectoryComparison(traj(i), traj(k), t))
        else:
            comps.extend(BTLTrajectoryComparison(traj(i), traj(k), q, beta, tau).rows(warn=False))
    return FeasibleSet(p.space, [_demo(p)], comps, [_pc(p)])


def _demo(p):
    from robrel_torch import Demonstration
    from conftest import empirical
    return Demonstration(p.demo_env, empirical(p.st, p.ac, *p.shape[1:]), 1.5)


def _pc(p):
    from robrel_torch import PolicyComparison
    return PolicyComparison(p.env.occupancy(p.pi1), p.env.occupancy(p.pi2), 0.4)


def test_btl_rows_are_the_bands_of_the_python_api(tmp_path, capsys):
    p = _btl_bundle(tmp_path)
    with pytest.warns(SlaterWarning, match=r"preferences.csv row 4: 1 BTL comparison"):
        b = read_bundle(p.path)
    assert b.temperature == 0.5 and list(b.audits) == ["a", "b"]
    want = {"a": [(0, 1, 0.5, None, None), (2, 3, None, 0.8, 0.1), (4, 5, None, 0.5, 0.0)],
            "b": [(0, 1, 0.5, None, None), (2, 4, 0.0, None, None), (6, 7, None, 0.3, 0.05)]}
    thetas = torch.rand(5, p.space.dim, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 2 - 1
    for name, rows in want.items():
        fs, ref = b.audits[name], _expected(p, 0.5, rows)
        torch.testing.assert_close(fs.values(thetas), ref.values(thetas), rtol=0, atol=1e-12)
    assert b.audits["a"].labels[1:6] == ("preferences.csv row 2", "preferences.csv row 3 (BTL lower)",
                                         "preferences.csv row 3 (BTL upper)", "preferences.csv row 4 (BTL lower)",
                                         "preferences.csv row 4 (BTL upper)")
    # the command's report is the exact LP over those sets
    rc = main(["audit", str(p.path), "--json", "-", "--quiet", "--method", "lp"])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0
    for entry in rep["audits"]:
        direct = audit(_expected(p, 0.5, want[entry["audit"]]), p.d1, p.d2, method="lp")
        assert entry["m"] == pytest.approx(float(direct.m), abs=1e-9)
        assert entry["M"] == pytest.approx(float(direct.M), abs=1e-9)


def test_temperature_defaults_to_one_and_policy_comparisons_take_a_probability(tmp_path):
    p = _btl_bundle(tmp_path, temperature=None, pc_extra="probability = 0.6\ntolerance = 0.2")
    b = read_bundle(p.path)
    assert b.temperature == 1.0
    fs = b.audits["a"]
    assert fs.n_policy_comparisons == 2 and fs.labels[-2:] == ("policy comparison 1 (BTL lower)",
                                                             "policy comparison 1 (BTL upper)")
    lo, hi = BTLPolicyComparison(p.env.occupancy(p.pi1), p.env.occupancy(p.pi2), 0.6, 1.0, 0.2).rows()
    torch.testing.assert_close(fs.pc_coef, torch.stack([lo.row(), hi.row()]), rtol=0, atol=1e-12)
    torch.testing.assert_close(fs.pc_t, torch.tensor([lo.t, hi.t], dtype=torch.float64), rtol=0, atol=1e-15)


def _first_error(path):
    with pytest.raises(InputDataError) as exc:
        read_bundle(path)
    return str(exc.value)


@pytest.mark.parametrize("row, message", [
    ("logs-2,logs-3,,a,1,0.1", "preferences.csv row 3, column 'probability': probability 1 is a certain preference: "
                               "write a hard row instead (probability empty)"),
    ("logs-2,logs-3,,a,0.0,", "preferences.csv row 3, column 'probability': probability 0.0 is a certain preference: "
                              "write a hard row instead (probability empty with preferred and rejected swapped)"),
    ("logs-2,logs-3,,a,1.5,", "preferences.csv row 3, column 'probability': expected a probability strictly between "
                              "0 and 1, got 1.5"),
    ("logs-2,logs-3,,a,often,", "preferences.csv row 3, column 'probability': expected a probability strictly "
                                "between 0 and 1, got 'often'"),
    ("logs-2,logs-3,0.2,a,0.7,", "preferences.csv row 3, column 't': must be empty in a BTL row"),
    ("logs-2,logs-3,,a,,0.1", "preferences.csv row 3, column 'tolerance': a tolerance belongs to a BTL row"),
    ("logs-2,logs-3,,a,0.7,-0.1", "preferences.csv row 3, column 'tolerance': expected a tolerance >= 0, got -0.1"),
    ("logs-2,logs-3,,a,0.7,inf", "preferences.csv row 3, column 'tolerance': expected a tolerance >= 0, got 'inf' "
                                 "(not finite)"),
])
def test_bad_btl_rows_name_file_row_and_column(tmp_path, row, message):
    p = _btl_bundle(tmp_path, rows="logs-0,logs-1,0.5,,,\n" + row + "\n")
    assert _first_error(p.path).startswith(message)


@pytest.mark.parametrize("table, message", [
    ("temperature = 0", "bundle.toml: feedback.temperature: expected a temperature > 0, got 0"),
    ('temperature = "hot"', "bundle.toml: feedback.temperature: expected a number, got 'hot'"),
    ("beta = 2", "bundle.toml: feedback.beta: unknown key; allowed keys: temperature"),
])
def test_bad_feedback_table(tmp_path, table, message):
    p = _btl_bundle(tmp_path, temperature=None)
    (p.path / "bundle.toml").write_text((p.path / "bundle.toml").read_text() + f"\n[feedback]\n{table}\n")
    assert _first_error(p.path).startswith(message)


@pytest.mark.parametrize("extra, message", [
    ("probability = 1.0", "bundle.toml: policy_comparison[0].probability: probability 1 is a certain preference: "
                          "write a hard comparison instead (no probability)"),
    ("probability = 1.2", "bundle.toml: policy_comparison[0].probability: expected a probability strictly between "
                          "0 and 1, got 1.2"),
    ("probability = 0.6\nt = 0.1", "bundle.toml: policy_comparison[0].t: a BTL comparison (probability given) takes "
                                   "no t"),
    ("tolerance = 0.1", "bundle.toml: policy_comparison[0].tolerance: a tolerance belongs to a BTL comparison"),
    ("probability = 0.6\ntolerance = -1", "bundle.toml: policy_comparison[0].tolerance: expected a tolerance >= 0, "
                                          "got -1"),
])
def test_bad_btl_policy_comparisons(tmp_path, extra, message):
    p = _btl_bundle(tmp_path, pc_extra=extra)
    assert _first_error(p.path).startswith(message)


def test_the_command_reports_a_bad_row_in_one_line(tmp_path, capsys):
    p = _btl_bundle(tmp_path, rows="logs-0,logs-1,,,1,\n")
    assert main(["audit", str(p.path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert re.fullmatch(r"robrel: error: preferences.csv row 2, column 'probability': probability 1 is a certain "
                        r"preference: write a hard row instead \(probability empty\)", err[-1])


@pytest.mark.parametrize("header, rows", [
    ("preferred,rejected\n", "logs-0,logs-1\nlogs-2,logs-3\n"),          # no t column: every threshold 0
    ("preferred,rejected,t\n", "logs-0,logs-1,\nlogs-2,logs-3,0.25\n"),  # an empty t cell: 0
])
def test_a_missing_or_empty_t_is_exactly_zero(tmp_path, header, rows):
    """``an empty t means 0`` (docs/bundle-format.md), the column left out as well: the thresholds read are exactly
    0 (and the written one exactly 0.25), not a nearby number."""
    p = Problem(tmp_path / "b", audits=())
    (p.path / "preferences.csv").write_text(header + rows)
    fs = read_bundle(p.path).audits["default"]
    want = [0.0, 0.0] if header.count(",") == 1 else [0.0, 0.25]
    assert fs.tc_t.tolist() == want
