import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from robrel_torch.cli import main

from conftest import Problem


def run(capsys, *argv):
    rc = main(list(map(str, argv)))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _sub(path, name, old, new, count=1):
    f = path / name
    text = f.read_text()
    assert old in text, (name, old)
    f.write_text(text.replace(old, new, count))


def _csv_edit(path, name, fn):
    f = path / name
    lines = f.read_text().splitlines()
    f.write_text("\n".join(fn(lines)) + "\n")


def _set_cell(row, col, value):
    def fn(lines):
        header = lines[0].split(",")
        cells = lines[row - 1].split(",")
        cells[header.index(col)] = value
        lines[row - 1] = ",".join(cells)
        return lines
    return fn


def _symlink_out(p):
    outside = p.parent / "outside.csv"
    outside.write_text((p / "env_main.csv").read_text())
    (p / "env_main.csv").unlink()
    os.symlink(outside, p / "env_main.csv")


# (name, mutation, substrings expected in the last stderr line)
BAD = [
    ("missing key", lambda p: _sub(p, "bundle.toml", "horizon = 3\n", ""), ["bundle.toml", "horizon", "missing"]),
    ("missing application", lambda p: _sub(p, "bundle.toml", "[application]", "[solver]\n[x_application]"),
     ["bundle.toml", "x_application", "unknown key"]),
    ("unknown top key", lambda p: _sub(p, "bundle.toml", "horizon = 3\n", "horizon = 3\ncolour = 1\n"),
     ["bundle.toml", "colour", "unknown key"]),
    ("unknown table key", lambda p: _sub(p, "bundle.toml", "[application]\n", "[application]\nfoo = 1\n"),
     ["bundle.toml", "application.foo", "unknown key"]),
    ("unknown demo key", lambda p: _sub(p, "bundle.toml", "t = 1.5", "t = 1.5\nweight = 2"),
     ["demonstration[0].weight", "unknown key"]),
    ("wrong format", lambda p: _sub(p, "bundle.toml", "robrel-bundle/1", "robrel-bundle/2"),
     ["bundle.toml", "format", "robrel-bundle/1"]),
    ("bad toml", lambda p: _sub(p, "bundle.toml", "horizon = 3", "horizon = = 3"), ["bundle.toml", "TOML"]),
    ("missing column", lambda p: _csv_edit(p, "trajectories.csv", lambda l: [",".join(x.split(",")[:4]) for x in l]),
     ["trajectories.csv", "row 1", "action", "missing"]),
    ("extra column", lambda p: _csv_edit(p, "policies.csv", lambda l: [l[0] + ",extra"] + [x + ",1" for x in l[1:]]),
     ["policies.csv", "row 1", "column 'extra'", "unknown column"]),
    ("non-integer id", lambda p: _csv_edit(p, "trajectories.csv", _set_cell(3, "state", "1.0")),
     ["trajectories.csv", "row 3", "column 'state'", "integer"]),
    ("text id", lambda p: _csv_edit(p, "env_main.csv", _set_cell(2, "action", "x")),
     ["env_main.csv", "row 2", "column 'action'", "integer"]),
    ("out of range id", lambda p: _csv_edit(p, "trajectories.csv", _set_cell(4, "action", "9")),
     ["trajectories.csv", "row 4", "column 'action'", "out of range"]),
    ("negative id", lambda p: _csv_edit(p, "policies.csv", _set_cell(2, "state", "-1")),
     ["policies.csv", "row 2", "column 'state'", "out of range"]),
    ("missing step", lambda p: _csv_edit(p, "trajectories.csv", lambda l: l[:2] + l[3:]),
     ["trajectories.csv", "row 2", "column 'step'", "lacks step"]),
    ("duplicate step", lambda p: _csv_edit(p, "trajectories.csv", _set_cell(3, "step", "0")),
     ["trajectories.csv", "row 3", "column 'step'", "twice"]),
    ("extra step", lambda p: _csv_edit(p, "trajectories.csv", lambda l: l[:4] + [l[3].replace(",logs-0,2,", ",logs-0,3,")] + l[4:]),
     ["trajectories.csv", "row 5", "column 'step'", "out of range"]),
    ("unknown policy", lambda p: _sub(p, "bundle.toml", 'policy1 = "pi1"', 'policy1 = "pi9"'),
     ["bundle.toml", "application.policy1", "unknown dataset or policy 'pi9'"]),
    ("unknown dataset", lambda p: _sub(p, "bundle.toml", 'expert = "logs"', 'expert = "logz"'),
     ["bundle.toml", "demonstration[0].expert", "logz"]),
    ("unknown environment", lambda p: _sub(p, "bundle.toml", 'environment = "demo"', 'environment = "mars"'),
     ["bundle.toml", "demonstration[0].environment", "unknown environment 'mars'"]),
    ("environment required", lambda p: _sub(p, "bundle.toml", 'estimates', 'x', 0) or
     _sub(p, "bundle.toml", 'policy2 = "logs"\nenvironment = "main"\n', 'policy2 = "logs"\n'),
     ["application.environment", "missing required key"]),
    ("unknown trajectory", lambda p: _csv_edit(p, "preferences.csv", _set_cell(3, "rejected", "nope")),
     ["preferences.csv", "row 3", "column 'rejected'", "unknown trajectory 'nope'"]),
    ("negative probability", lambda p: _csv_edit(p, "env_main.csv", _set_cell(2, "prob", "-0.1")),
     ["env_main.csv", "row 2", "column 'prob'", "non-negative"]),
    ("transitions not summing to 1", lambda p: _csv_edit(p, "env_demo.csv", _set_cell(2, "prob", "0.9")),
     ["env_demo.csv", "row 2", "column 'prob'", "sum to"]),
    ("policy not summing to 1", lambda p: _csv_edit(p, "policies.csv", _set_cell(2, "prob", "0.999")),
     ["policies.csv", "row 2", "column 'prob'", "summing to 1"]),
    ("initial not summing to 1", lambda p: _sub(p, "bundle.toml", "initial_state = ", "initial = [[0, 0.5]]\n#"),
     ["bundle.toml", "environment.main.initial", "sum to"]),
    ("nan cell", lambda p: _csv_edit(p, "env_main.csv", _set_cell(3, "prob", "nan")),
     ["env_main.csv", "row 3", "column 'prob'", "not finite"]),
    ("nan feature", lambda p: _csv_edit(p, "features.csv", _set_cell(3, "f1", "NaN")),
     ["features.csv", "row 3", "column 'f1'"]),
    ("empty cell", lambda p: _csv_edit(p, "trajectories.csv", _set_cell(2, "state", "")),
     ["trajectories.csv", "row 2", "column 'state'", "empty cell"]),
    ("empty preferred", lambda p: _csv_edit(p, "preferences.csv", _set_cell(2, "preferred", "")),
     ["preferences.csv", "row 2", "column 'preferred'", "empty cell"]),
    ("duplicate trajectory id", lambda p: _csv_edit(p, "trajectories.csv", lambda l: l + [
        x.replace("logs,logs-0,", "other,logs-0,") for x in l[1:4]]),
     ["trajectories.csv", "row 26", "column 'trajectory'", "logs-0", "unique"]),
    ("t not finite (csv)", lambda p: _csv_edit(p, "preferences.csv", _set_cell(2, "t", "inf")),
     ["preferences.csv", "row 2", "column 't'", "not finite"]),
    ("t not finite (manifest)", lambda p: _sub(p, "bundle.toml", "t = 1.5", "t = nan"),
     ["bundle.toml", "demonstration[0].t", "finite"]),
    ("not utf-8", lambda p: (p / "policies.csv").write_bytes((p / "policies.csv").read_bytes() + b"pi1,0,0,0,\xff\n"),
     ["policies.csv", "UTF-8"]),
    ("not a csv", lambda p: (p / "preferences.csv").write_bytes(b'preferred,rejected\n"logs-0,logs-1\n'),
     ["preferences.csv", "row", "CSV"]),
    ("path leaves bundle", lambda p: _sub(p, "bundle.toml", '"env_main.csv"', '"../env_main.csv"'),
     ["bundle.toml", "environment.main.transitions", "leaves the bundle"]),
    ("symlink leaves bundle", _symlink_out, ["bundle.toml", "environment.main.transitions", "leaves the bundle"]),
    ("name in both", lambda p: _csv_edit(p, "policies.csv", lambda l: l + [x.replace("pi1,", "logs,", 1) for x in l[1:] if x.startswith("pi1,")]),
     ["policies.csv", "'logs'", "trajectories.csv"]),
    ("duplicate transition", lambda p: _csv_edit(p, "env_main.csv", lambda l: l + [l[1]]),
     ["env_main.csv", "duplicate", "row 2"]),
    ("feature coverage", lambda p: _csv_edit(p, "features.csv", lambda l: l[:-1]),
     ["features.csv", "no row for", "(2, 3, 1)"]),
    ("bound list length", lambda p: _sub(p, "bundle.toml", "lower = [0.0, -0.5, 0.0]", "lower = [0.0]"),
     ["bundle.toml", "reward.lower", "3 entries"]),
    ("lower above upper", lambda p: _sub(p, "bundle.toml", "lower = [0.0, -0.5, 0.0]", "lower = [0.0, 2.0, 0.0]"),
     ["bundle.toml", "reward.lower", "exceeds"]),
    ("horizon type", lambda p: _sub(p, "bundle.toml", "horizon = 3", 'horizon = "3"'),
     ["bundle.toml", "horizon", "integer"]),
    ("missing file", lambda p: (p / "env_demo.csv").unlink(), ["bundle.toml", "environment.demo.transitions", "not found"]),
    ("reward model missing row", lambda p: _csv_edit(p, "models/theta.csv", lambda l: l[:-1]),
     ["models/theta.csv", "feature 2"]),
]


@pytest.mark.parametrize("name,mutate,expected", BAD, ids=[b[0] for b in BAD])
def test_bad_input(tmp_path, capsys, name, mutate, expected):
    p = Problem(tmp_path / "b", features=True)
    mutate(p.path)
    rc, out, err = run(capsys, "audit", p.path, "--method", "lp", "--quiet")
    assert rc == 2, err
    last = err.strip().splitlines()[-1]
    assert "Traceback" not in err
    for s in expected:
        assert s in last, (s, last)
    rc2, _, err2 = run(capsys, "validate", p.path)
    assert rc2 == 2 and err2.strip().splitlines()[-1] == last


def test_debug_shows_traceback(tmp_path, capsys):
    p = Problem(tmp_path / "b")
    _sub(p.path, "bundle.toml", "horizon = 3\n", "")
    from robrel_torch.errors import InputDataError
    with pytest.raises(InputDataError):
        main(["audit", str(p.path), "--debug"])


@pytest.mark.parametrize("argv,needle", [
    (["audit", "{b}", "--resume"], "--resume needs --json FILE"),
    (["audit", "{b}", "--json", "-", "--csv", "-"], "stdout"),
    (["audit", "{b}", "--iterations", "0"], "--iterations"),
    (["audit", "{b}", "--method", "simplex"], "--method"),
    (["audit", "{b}", "--json", "{b}/report.json"], "inside the bundle"),
    (["frobnicate"], "invalid choice"),
    (["audit", "{b}/nope"], "not found"),
])
def test_usage_errors(problem, capsys, argv, needle):
    rc, out, err = run(capsys, *[a.format(b=problem.path) for a in argv])
    assert rc == 2
    assert needle in err.strip().splitlines()[-1]
    assert not (problem.path / "report.json").exists()


def test_cuda_absent(problem, capsys):
    import torch
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    rc, _, err = run(capsys, "audit", problem.path, "--device", "cuda")
    assert rc == 2 and "CUDA is not available" in err.strip().splitlines()[-1]


def test_lp_ignores_pdsm_options(problem, capsys):
    rc, out, err = run(capsys, "audit", problem.path, "--method", "lp", "--radius", "5", "--quiet")
    assert rc == 0 and "--radius ignored with --method lp" in err
    assert "audit a" in out and "audit b" in out


def test_one_empty_audit_exit_1(tmp_path, capsys):
    p = Problem(tmp_path / "b", bad_audit="b")
    for method in ("lp", "pdsm"):
        rc, out, err = run(capsys, "audit", p.path, "--method", method, "--iterations", "200", "--json", "-", "--quiet")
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


def _interrupt_after(monkeypatch, n):
    import robrel_torch.io.named_audits as batch
    real = batch.solve_audits

    def fake(*a, on_entry=None, **k):
        count = [0]

        def wrapped(e):
            on_entry(e)
            count[0] += 1
            if count[0] >= n:
                raise KeyboardInterrupt
        return real(*a, on_entry=wrapped, **k)
    monkeypatch.setattr(batch, "solve_audits", fake)


def test_resume(tmp_path, capsys, monkeypatch):
    p = Problem(tmp_path / "b", audits=("a", "b", "c"))
    snap = _snapshot(p.path)
    full = tmp_path / "full.json"
    assert run(capsys, "audit", p.path, "--method", "lp", "--json", full, "--quiet")[0] == 0
    out = tmp_path / "res" / "r.json"
    journal = out.parent / "r.json.partial.jsonl"
    with monkeypatch.context() as m:
        _interrupt_after(m, 2)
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
        _interrupt_after(m, 1)
        assert run(capsys, "audit", p.path, "--method", "lp", "--json", out, "--quiet")[0] == 130
    rc, _, err = run(capsys, "audit", p.path, "--method", "pdsm", "--json", out, "--quiet", "--resume")
    assert rc == 2 and "settings changed" in err.strip().splitlines()[-1]
    _sub(p.path, "bundle.toml", "estimates = [0.1, -0.2]", "estimates = [0.1]")
    rc, _, err = run(capsys, "audit", p.path, "--method", "lp", "--json", out, "--quiet", "--resume")
    assert rc == 2 and "bundle changed" in err.strip().splitlines()[-1]
    assert (tmp_path / "r.json.partial.jsonl").exists() and not out.exists()


def test_default_bundle(capsys):
    from robrel_torch.cli import default_bundle
    root = default_bundle()
    if (root / "bundle.toml").is_file():
        pytest.skip("the road example is present; exercised elsewhere")
    rc, _, err = run(capsys, "audit")
    assert rc == 2 and "bundled example not found at" in err.strip().splitlines()[-1]


def test_python_m(problem):
    r = subprocess.run([sys.executable, "-m", "robrel_torch", "validate", str(problem.path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "audits: 2" in r.stdout
