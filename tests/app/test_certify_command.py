"""``robrel audit --certify``: each audit's ``"certificate"`` against the exact LP, certified losses, CSV, tables,
the journal's settings."""

import csv
import json

import pytest

from app_helpers import run
from conftest import Problem
from robrel_torch.solvers.lp import lp_bound

KEYS = ("m_lower", "m_upper", "M_lower", "M_upper")


@pytest.mark.parametrize("method", ["lp", "pdsm", "pdhg"])
def test_certify_json_keys_contain_the_exact_bounds(problem, tmp_path, capsys, method):
    out_json, out_csv = tmp_path / "r.json", tmp_path / "r.csv"
    rc, out, err = run(capsys, "audit", problem.path, "--certify", "--method", method, "--json", out_json,
                       "--csv", out_csv, "--quiet")
    assert rc == 0, err
    rep = json.loads(out_json.read_text())
    H = problem.shape[0]
    for a in rep["audits"]:
        assert set(a) == {"audit", "m", "M", "x_robust", "uninformativeness", "estimates", "solver",
                          "reward_min", "reward_max", "certificate"}
        ce = a["certificate"]
        assert tuple(ce) == KEYS and all(isinstance(ce[k], float) for k in KEYS)
        fs = problem.feasible_set(a["audit"])
        c = problem.d1 - problem.d2
        m, M = float(lp_bound(fs, c, "min").value), float(lp_bound(fs, c, "max").value)
        tol = 1e-7 * (1 + abs(m) + abs(M))  # HiGHS' tolerance
        assert ce["m_lower"] <= m + tol and ce["m_upper"] >= m - tol
        assert ce["M_lower"] <= M + tol and ce["M_upper"] >= M - tol
        assert ce["m_upper"] - ce["m_lower"] <= 0.01 * H and ce["M_upper"] - ce["M_lower"] <= 0.01 * H
        for e in a["estimates"]:  # the certified (outer) worst-case losses
            assert e["worst_case_loss"] == pytest.approx(max(e["x"] - ce["m_lower"], ce["M_upper"] - e["x"]))
    rows = list(csv.DictReader(out_csv.open()))
    assert list(rows[0]) == ["audit", "m", "M", "x_robust", "uninformativeness", "x", "source", "worst_case_loss",
                             "in_feasible_set", *KEYS]
    first = rep["audits"][0]
    assert float(rows[0]["m_lower"]) == first["certificate"]["m_lower"]
    assert float(rows[0]["worst_case_loss"]) == first["estimates"][0]["worst_case_loss"]
    assert "certified: m in [" in out and "certified worst-case loss" in out


def test_without_certify_nothing_changes_and_the_journal_knows(tmp_path, capsys, monkeypatch):
    p = Problem(tmp_path / "b", audits=("a", "b", "c"))
    out = tmp_path / "r.json"
    rc, stdout, _ = run(capsys, "audit", p.path, "--method", "lp", "--json", out, "--csv", tmp_path / "r.csv",
                        "--quiet")
    assert rc == 0 and "certified" not in stdout
    assert all("certificate" not in a for a in json.loads(out.read_text())["audits"])
    assert (tmp_path / "r.csv").read_text().splitlines()[0].endswith("worst_case_loss,in_feasible_set")
    # a certified run interrupted after one audit cannot be resumed without --certify (nor the reverse)
    import robrel_torch.io.named_audits as batch

    real = batch.solve_audits
    calls = []

    def stop_second(audits, *a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(audits, *a, **k)

    with monkeypatch.context() as m:
        m.setattr(batch, "solve_audits", stop_second)
        assert run(capsys, "audit", p.path, "--method", "pdsm", "--chunk-size", "1", "--certify", "--json", out,
                   "--quiet")[0] == 130
    rc, _, err = run(capsys, "audit", p.path, "--method", "pdsm", "--chunk-size", "1", "--json", out, "--quiet",
                     "--resume")
    assert rc == 2 and "settings changed" in err.strip().splitlines()[-1]
    rc, _, err = run(capsys, "audit", p.path, "--method", "pdsm", "--chunk-size", "1", "--certify", "--json", out,
                     "--quiet", "--resume")
    assert rc == 0, err
    assert all("certificate" in a for a in json.loads(out.read_text())["audits"])
