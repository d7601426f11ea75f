"""``robrel validate``: the summary of a valid bundle, and ``--feasibility``."""

from app_helpers import run
from conftest import Problem


def test_summary(feature_problem, capsys):
    rc, out, err = run(capsys, "validate", feature_problem.path)
    assert rc == 0 and err == ""
    lines = out.splitlines()
    assert lines[0] == f"bundle {feature_problem.path}: valid (robrel-bundle/1)"
    assert "  horizon H=3, states S=4, actions A=2" in lines
    assert "  reward: linear, 3 features, box [-0.5, 1]" in lines
    assert "  environments: main, demo" in lines and "  datasets: logs (8 trajectories)" in lines
    assert "  application: pi1 vs logs, 2 estimate(s), 1 reward model(s)" in lines
    assert lines[-3:] == ["  audits: 2",
                          "    a: 1 demonstration(s), 3 trajectory comparison(s), 1 policy comparison(s)",
                          "    b: 1 demonstration(s), 3 trajectory comparison(s), 1 policy comparison(s)"]


def test_feasibility(tmp_path, capsys):
    p = Problem(tmp_path / "b", bad_audit="b")
    rc, out, _ = run(capsys, "validate", p.path)
    assert rc == 0 and "EMPTY" not in out  # without --feasibility nothing is solved
    rc, out, _ = run(capsys, "validate", p.path, "--feasibility")
    a, b = out.splitlines()[-2:]
    assert rc == 1
    assert a.startswith("    a: ") and "-- feasible (Slater slack" in a
    assert b.startswith("    b: ") and "-- EMPTY feasible set:" in b and "preferences.csv row 7" in b
