"""``robrel audit``: the report's schema, exit codes, outputs, ``--resume``, the solver choice."""

import json
from pathlib import Path

import pytest

from app_helpers import _sub, _tetrahedron_bundle, interrupt_after, run
from conftest import Problem


def test_cuda_absent(problem, capsys):
    import torch
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    rc, _, err = run(capsys, "audit", problem.path, "--device", "cuda")
    assert rc == 2 and "CUDA is not available" in err.strip().splitlines()[-1]


def test_one_empty_audit_exit_1(tmp_path, capsys):
    p = Problem(tmp_path / "b", bad_audit="b")
    for method in ("lp", "pdsm"):
        iterations = ["--iterations", "200"] if method == "pdsm" else []  # the LP takes no iterations
        rc, out, err = run(capsys, "audit", p.path, "--method", method, *iterations, "--json", "-", "--quiet")
        assert rc == 1
        rep = json.loads(out)
        good, bad = rep["audits"]
        assert good["audit"] == "a" and good["m"] <= good["M"]
        assert bad["audit"] == "b" and set(bad) == {"audit", "error"}
        assert bad["error"]["type"] == "InfeasibleFeedbackError"
        assert "preferences.csv row 7" in bad["error"]["message"]  # the impossible comparison (t = -100)
    rc, out, err = run(capsys, "validate", p.path, "--feasibility")
    assert rc == 1 and "EMPTY" in out and "preferences.csv row 7" in out


def test_json_and_csv_schema(feature_problem, tmp_path, capsys):
    out_json, out_csv = tmp_path / "out" / "r.json", tmp_path / "out" / "r.csv"
    out_json.parent.mkdir()
    rc, out, err = run(capsys, "audit", feature_problem.path, "--method", "pdsm", "--iterations", "100",
                       "--json", out_json, "--csv", out_csv, "--quiet")
    assert rc == 0
    assert "audit a" in out  # tables on stdout
    rep = json.loads(out_json.read_text())
    assert set(rep) == {"format", "bundle", "seconds", "audits"}
    assert rep["format"] == "robrel-report/1" and rep["bundle"] == str(feature_problem.path)
    assert isinstance(rep["seconds"], float)
    for a in rep["audits"]:
        assert set(a) == {"audit", "m", "M", "x_robust", "uninformativeness", "estimates", "solver",
                          "reward_min", "reward_max"}
        assert set(a["solver"]) == {"method", "iterations", "max_violation", "seconds"}
        assert a["solver"]["method"] == "pdsm" and isinstance(a["solver"]["iterations"], int)
        for k in ("m", "M", "x_robust", "uninformativeness"):
            assert isinstance(a[k], float)
        assert a["x_robust"] == pytest.approx((a["m"] + a["M"]) / 2)
        for e in a["estimates"]:
            assert set(e) == {"x", "source", "worst_case_loss", "in_feasible_set"}
            assert e["worst_case_loss"] == pytest.approx(max(e["x"] - a["m"], a["M"] - e["x"]))
        assert [e["in_feasible_set"] for e in a["estimates"]][:2] == [None, None]
    import csv
    rows = list(csv.DictReader(out_csv.open()))
    assert list(rows[0]) == ["audit", "m", "M", "x_robust", "uninformativeness", "x", "source",
                             "worst_case_loss", "in_feasible_set"]
    assert len(rows) == 2 * 3
    assert rows[2]["source"] == "models/theta.csv" and rows[2]["in_feasible_set"] in ("true", "false")
    assert float(rows[0]["m"]) == rep["audits"][0]["m"]
    leftovers = [q.name for q in out_json.parent.iterdir()]
    assert sorted(leftovers) == ["r.csv", "r.json"]


def test_json_stdout_only(problem, capsys):
    rc, out, err = run(capsys, "audit", problem.path, "--method", "lp", "--json", "-")
    assert rc == 0
    json.loads(out)  # stdout is only the JSON report
    assert "audit a" in err


def _snapshot(root: Path):
    return {q.relative_to(root): (q.stat().st_mtime_ns, q.read_bytes() if q.is_file() else None) for q in root.rglob("*")}


def test_resume(tmp_path, capsys, monkeypatch):
    p = Problem(tmp_path / "b", audits=("a", "b", "c"))
    snap = _snapshot(p.path)
    full = tmp_path / "full.json"
    assert run(capsys, "audit", p.path, "--method", "lp", "--json", full, "--quiet")[0] == 0
    out = tmp_path / "res" / "r.json"
    out.parent.mkdir()
    journal = out.parent / "r.json.partial.jsonl"
    with monkeypatch.context() as m:
        interrupt_after(m, 2)
        rc, _, err = run(capsys, "audit", p.path, "--method", "lp", "--json", out, "--quiet")
    assert rc == 130 and not out.exists()
    lines = journal.read_text().splitlines()
    assert len(lines) == 3  # header + 2 audits
    # a torn last line (the second audit half written) is redone; a stale temp file is cleaned up
    journal.write_text("\n".join(lines[:2]) + "\n" + lines[2][: len(lines[2]) // 2])
    (out.parent / ".r.json.abc.tmp").write_text("stale")
    calls = []
    import robrel_torch.io.named_audits as batch
    real = batch.solve_audits
    monkeypatch.setattr(batch, "solve_audits", lambda audits, *a, **k: calls.append([n for n, _ in audits]) or real(audits, *a, **k))
    rc, _, err = run(capsys, "audit", p.path, "--method", "lp", "--json", out, "--quiet", "--resume")
    assert rc == 0, err
    assert calls == [["b", "c"]]
    a, b = json.loads(full.read_text()), json.loads(out.read_text())
    for x, y in zip(a["audits"], b["audits"]):
        assert x["audit"] == y["audit"]
        assert abs(x["m"] - y["m"]) <= 1e-9 and abs(x["M"] - y["M"]) <= 1e-9
    assert sorted(q.name for q in out.parent.iterdir()) == ["r.json"]
    # nothing to resume is fine
    assert run(capsys, "audit", p.path, "--method", "lp", "--json", out, "--quiet", "--resume")[0] == 0
    assert _snapshot(p.path) == snap  # nothing written inside the bundle


def test_resume_refuses_changes(tmp_path, capsys, monkeypatch):
    p = Problem(tmp_path / "b", audits=("a", "b", "c"))
    out = tmp_path / "r.json"
    with monkeypatch.context() as m:
        interrupt_after(m, 1)
        assert run(capsys, "audit", p.path, "--method", "lp", "--json", out, "--quiet")[0] == 130
    rc, _, err = run(capsys, "audit", p.path, "--method", "pdsm", "--json", out, "--quiet", "--resume")
    assert rc == 2 and "settings changed" in err.strip().splitlines()[-1]
    _sub(p.path, "bundle.toml", "estimates = [0.1, -0.2]", "estimates = [0.1]")
    rc, _, err = run(capsys, "audit", p.path, "--method", "lp", "--json", out, "--quiet", "--resume")
    assert rc == 2 and "bundle changed" in err.strip().splitlines()[-1]
    assert (tmp_path / "r.json.partial.jsonl").exists() and not out.exists()



# ---------------------------------------------------------------------------------------- the solver
def _exact(path):
    """m, M of every audit by the exact LP (scipy HiGHS), by audit name."""
    from robrel_torch.io import read_bundle
    from robrel_torch.solvers.table import solve_bounds

    b = read_bundle(path)
    out = {}
    for name, fs in b.audits.items():
        lo, hi = solve_bounds(fs, b.c, method="lp")
        out[name] = (float(lo.value), float(hi.value))
    return out


def _report(capsys, path, *extra):
    rc, out, err = run(capsys, "audit", path, "--json", "-", "--quiet", *extra)
    assert rc == 0, err
    return json.loads(out)


def _assert_bounds(report, exact, method, tol):
    for a in report["audits"]:
        assert a["solver"]["method"] == method, a["solver"]
        m, M = exact[a["audit"]]
        assert abs(a["m"] - m) <= tol and abs(a["M"] - M) <= tol, (a["audit"], a["m"], m, a["M"], M)


#: PDHG stops when the weak-duality gap is below tol * H = 5e-3 * 3 and the violation below 2e-3 * 3;
#: its bounds on these problems are within 1.4e-3 of the LP's (measured), so 5e-3 * H is a safe bound.
PDHG_TOL = 5e-3 * 3
#: The adaptive PDSM stops at tol * H = 2e-3 * 3 (violation and gap): measured within 1.5e-4 here.
PDSM_TOL = 2e-3 * 3


@pytest.mark.parametrize("features", [False, True])
def test_method_pdhg_matches_the_lp(tmp_path, capsys, features):
    p = Problem(tmp_path / "b", features=features)
    _assert_bounds(_report(capsys, p.path, "--method", "pdhg"), _exact(p.path), "pdhg", PDHG_TOL)


def test_no_solver_table_runs_auto(problem, capsys):
    """The conftest bundle has no [solver] table: auto runs; on this small problem it picks the exact LP."""
    from robrel_torch.io import read_bundle
    from robrel_torch.solvers.table import choose_method

    b = read_bundle(problem.path)
    assert b.solver == {} and {choose_method(fs) for fs in b.audits.values()} == {"lp"}
    exact = _exact(problem.path)
    _assert_bounds(_report(capsys, problem.path), exact, "lp", 1e-9)
    _assert_bounds(_report(capsys, problem.path, "--method", "auto"), exact, "lp", 1e-9)


def test_solver_table_without_method_runs_auto(problem, capsys):
    """[solver] with options but no method: auto, and the options go to the chosen method's config."""
    with open(problem.path / "bundle.toml", "a") as f:
        f.write("[solver]\ntime_limit = 60.0\n")
    _assert_bounds(_report(capsys, problem.path), _exact(problem.path), "lp", 1e-9)


@pytest.mark.parametrize("chosen", ["pdsm", "pdhg"])
def test_auto_runs_what_choose_method_picks(problem, capsys, monkeypatch, chosen):
    """With the LP threshold at 0, auto picks PDSM (24 reward parameters <= 64), or PDHG when the
    PDSM threshold is 0 too; the report names it and its bounds match the LP's."""
    import robrel_torch.solvers.table as table

    exact = _exact(problem.path)
    monkeypatch.setattr(table, "AUTO_LP_LIMIT", 0)
    if chosen == "pdhg":
        monkeypatch.setattr(table, "AUTO_PDSM_PARAMETERS", 0)
    with open(problem.path / "bundle.toml", "a") as f:
        f.write("[solver]\niterations = 20000\n")  # taken by both first-order methods
    _assert_bounds(_report(capsys, problem.path), exact, chosen, PDHG_TOL if chosen == "pdhg" else PDSM_TOL)


@pytest.mark.parametrize("argv,table,needle", [
    (["--method", "lp", "--radius", "5"], "", '--radius: method "lp" takes no radius (its options: time_limit); '
                                              "pdsm takes it"),
    (["--method", "pdhg", "--step-size", "0.1"], "", '--step-size: method "pdhg" takes no step_size'),
    (["--method", "pdsm", "--time-limit", "5"], "", '--time-limit: method "pdsm" takes no time_limit '
                                                    "(its options: iterations, step_size, radius); lp, pdhg and cutting-plane take it"),
    ([], '[solver]\nmethod = "pdhg"\nradius = 2.0\n', 'bundle.toml: solver.radius: method "pdhg" takes no radius'),
    (["--method", "lp"], '[solver]\nmethod = "pdsm"\niterations = 100\n',
     'bundle.toml: solver.iterations: method "lp" takes no iterations'),
    ([], "[solver]\niterations = 100\n",
     'bundle.toml: solver.iterations: method "lp" (chosen by "auto" for this bundle) takes no iterations'),
    ([], "[solver]\ntol = 0.1\n", "bundle.toml: solver.tol: unknown key"),
    ([], '[solver]\nmethod = "simplex"\n', 'bundle.toml: solver.method: expected one of "auto", "lp", "pdsm", '
                                           '"pdhg"'),
])
def test_option_the_method_does_not_take(problem, capsys, argv, table, needle):
    """An option the chosen method does not take is one line naming where it was given; exit 2, nothing solved."""
    if table:
        with open(problem.path / "bundle.toml", "a") as f:
            f.write(table)
    rc, out, err = run(capsys, "audit", problem.path, "--quiet", "--json", problem.path.parent / "r.json", *argv)
    assert rc == 2 and out == ""
    assert needle in err.strip().splitlines()[-1], err
    assert not (problem.path.parent / "r.json").exists()
    assert not (problem.path.parent / "r.json.partial.jsonl").exists()


def test_settings_file_option_not_taken(problem, capsys, tmp_path):
    settings = tmp_path / "s.toml"
    settings.write_text('[solver]\nmethod = "lp"\nstep_size = 0.01\n')
    rc, _, err = run(capsys, "audit", problem.path, "--quiet", "--settings", settings)
    assert rc == 2
    assert err.strip().splitlines()[-1].startswith(f'robrel: error: {settings}: solver.step_size: method "lp" takes no')


def test_journal_settings_name_the_method_that_runs(problem, capsys, monkeypatch):
    """--resume across --method auto and the method auto picks is the same computation: allowed."""
    import robrel_torch.io.named_audits as batch

    out = problem.path.parent / "r.json"
    real = batch.solve_audits
    with monkeypatch.context() as m:
        interrupt_after(m, 1)
        assert run(capsys, "audit", problem.path, "--quiet", "--json", out, "--method", "lp")[0] == 130
    header = json.loads(out.with_name("r.json.partial.jsonl").read_text().splitlines()[0])
    assert header["settings"] == {"method": "lp", "solver": "auto", "time_limit": None, "feasibility_tolerance": 1e-10}
    calls = []
    monkeypatch.setattr(batch, "solve_audits", lambda a, *x, **k: calls.append([n for n, _ in a]) or real(a, *x, **k))
    assert run(capsys, "audit", problem.path, "--quiet", "--json", out, "--resume")[0] == 0
    assert calls == [["b"]]


@pytest.mark.parametrize("method", ["lp", "pdsm"])
def test_reward_kind_reports_the_chebyshev_centre_of_the_papers_example(tmp_path, capsys, method):
    path = _tetrahedron_bundle(tmp_path / "tetra")
    rc, out, _ = run(capsys, "audit", path, "--json", "-", "--quiet", "--method", method)
    assert rc == 0
    (e,) = json.loads(out)["audits"]
    tol = 1e-9 if method == "lp" else 3e-3
    assert e["center"] == pytest.approx([0.0, 0.0, 0.0], abs=tol)
    assert e["lower"] == pytest.approx([-1.0] * 3, abs=tol) and e["upper"] == pytest.approx([1.0] * 3, abs=tol)
    assert e["radius"] == pytest.approx(1.0, abs=tol) and e["diameter"] == pytest.approx(2.0, abs=2 * tol)
    assert e["center_in_feasible_set"] is False  # the centre lies outside the feasible set
    assert [x["source"] for x in e["estimates"]] == ["models/center.csv", "models/vertex.csv"]
    assert [x["worst_case_loss"] for x in e["estimates"]] == pytest.approx([1.0, 2.0], abs=2 * tol)
    assert [x["in_feasible_set"] for x in e["estimates"]] == [False, True]
    rc, out, err = run(capsys, "audit", path, "--csv", "-", "--quiet", "--method", method)
    assert rc == 0 and out.splitlines()[0] == "audit,m,M,x_robust,uninformativeness,x,source,worst_case_loss,in_feasible_set"
    assert out.splitlines()[1].startswith("default,,,,")
    assert "centre OUTSIDE the feasible set" in err


def test_trajectory_kind_audits_the_return_difference(problem, capsys):
    from robrel_torch import Trajectory
    from robrel_torch.auditing.trajectory_preference import audit_trajectories

    toml = problem.path / "bundle.toml"
    text = toml.read_text()
    start = text.index("[application]")
    end = text.index("\n[", start + 1)
    toml.write_text(text[:start] + '[application]\nkind = "trajectory"\ntrajectory1 = "logs-2"\n'
                    'trajectory2 = "logs-5"\nestimates = [0.25]\n' + text[end:])
    rc, out, _ = run(capsys, "audit", problem.path, "--json", "-", "--quiet", "--method", "lp")
    assert rc == 0
    for e in json.loads(out)["audits"]:
        rep = audit_trajectories(problem.feasible_set(e["audit"]), Trajectory(problem.st[2], problem.ac[2]),
                                 Trajectory(problem.st[5], problem.ac[5]), x=[0.25], method="lp")
        assert e["m"] == pytest.approx(float(rep.m), abs=1e-9) and e["M"] == pytest.approx(float(rep.M), abs=1e-9)
        assert e["estimates"][0]["worst_case_loss"] == pytest.approx(float(rep.estimate_losses[0]), abs=1e-9)
    rc, out, _ = run(capsys, "validate", problem.path)
    assert rc == 0 and "application: trajectory logs-2 vs logs-5, 1 estimate(s)" in out


def test_paper_schedule_warning_at_the_command(capsys):
    """The road example with the paper's settings is not converged after 300 iterations: the command says so."""
    settings = Path(__file__).resolve().parents[2] / "audits" / "road_paper_settings.toml"
    rc, _, err = run(capsys, "audit", "--settings", settings, "--iterations", "300", "--quiet")
    assert rc == 0
    assert "robrel: warning: PDSM (paper schedule, fixed step) after 300 iterations: max violation" in err
