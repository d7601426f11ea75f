"""Report entries read back (`io/report_entry.entry_problem`): every entry the solvers write passes, and a journal
line that is JSON but not such an entry stops `robrel audit --resume` with one line naming the line and the key.

Before stop 38 such a line went into the report as it was: `"m": "abc"` ended the command in "internal error
ValueError: Unknown format code 'g'" after the report was written, a missing `"m"` in a `KeyError`, and `"m": NaN`
went into the report silently.
"""

import json
import math

import pytest

from robrel_torch.errors import InputDataError
from robrel_torch.io.journal import Journal, JournalError
from robrel_torch.io.named_audits import solve_audits, solve_reward_audits
from robrel_torch.io.report_entry import entry_problem
from robrel_torch.testing.random_problems import random_problem

P = random_problem(4, 2, 3, seed=0, features=3)


def _entries():
    """Entries of real solves: plain, certified, with estimates and reward models, relaxed, failed, rewards."""
    c = P.d_pi1 - P.d_pi2
    rewards = [("models/r.csv", P.theta_star)] if getattr(P, "theta_star", None) is not None else []
    out = solve_audits([("a", P.feasible_set)], c, method="lp", estimates=[0.0, 1.5], reward_models=rewards)
    out += solve_audits([("b", P.feasible_set)], c, method="pdsm", certify=True)
    out += solve_audits([("c", P.feasible_set)], c, method="pdhg")
    out += solve_reward_audits([("d", P.feasible_set)], method="lp", reward_models=rewards)
    return out


@pytest.fixture(scope="module")
def entries():
    return _entries()


def test_every_entry_the_solvers_write_passes(entries):
    assert [e["audit"] for e in entries] == ["a", "b", "c", "d"] and "certificate" in entries[1]
    for e in entries[:3]:
        assert entry_problem(e, "policy") is None and entry_problem(e, "trajectory") is None, e
    assert entry_problem(entries[3], "reward") is None
    error = {"audit": "e", "error": {"type": "InfeasibleFeedbackError", "message": "empty",
                                     "conflicting": ["demonstration 1", "preferences.csv row 2"]}}
    assert entry_problem(error, "policy") is None and entry_problem(error, "reward") is None
    relaxed = {**entries[0], "relaxation": {"mode": "uniform", "total": 0.5,
                                            "relaxed": [{"constraint": "preferences.csv row 2", "delta": 0.5}]}}
    assert entry_problem(relaxed, "policy") is None


def _edit(entry, key, value):
    out = json.loads(json.dumps(entry))
    *path, last = key.split(".")
    target = out
    for k in path:
        target = target[int(k)] if isinstance(target, list) else target[k]
    if value is KeyError:
        del target[last]
    else:
        target[int(last) if isinstance(target, list) else last] = value
    return out


@pytest.mark.parametrize("key,value,problem", [
    ("m", "abc", "'m': expected a finite number, got 'abc'"),
    ("m", math.nan, "'m': expected a finite number, got nan"),
    ("M", True, "'M': expected a finite number, got True"),
    ("m", KeyError, "missing 'm'"),
    ("zzz", 1, "unknown 'zzz'"),
    ("estimates", "x", "'estimates': expected a list, got str"),
    ("estimates.0.in_feasible_set", "yes", "'estimates': [0]: 'in_feasible_set': expected true or false, got 'yes'"),
    ("solver.iterations", -1, "'solver': 'iterations': expected a count or null, got -1"),
    ("reward_min", [], "'reward_min': expected a non-empty list of numbers, got an empty list"),
    ("reward_max.0", "a", "'reward_max': expected a finite number, got 'a'"),
    ("audit", 3, "'audit': expected a string, got 3"),
])
def test_a_damaged_entry_is_named(entries, key, value, problem):
    assert entry_problem(_edit(entries[0], key, value), "policy") == problem


def test_the_kind_of_entry_must_be_the_bundles(entries):
    assert entry_problem(entries[3], "policy").startswith("missing 'm', 'M'")
    assert entry_problem(entries[0], "reward").startswith("missing 'center'")
    assert entry_problem({"audit": "e", "error": "boom"}, "policy") == "'error': expected an object, got str"
    assert entry_problem([1], "policy") == "expected an object, got list"


def test_the_journal_refuses_a_damaged_entry_and_keeps_the_file(tmp_path, entries):
    from functools import partial

    journal = Journal(tmp_path / "r.json", "abc", {"method": "lp"}, check_entry=partial(entry_problem,
                                                                                      application="policy"))
    journal.start([entries[0], _edit(entries[0], "m", "abc")])
    journal.close()
    journal.unlock()
    text = journal.path.read_text()
    with pytest.raises(JournalError) as info:
        journal.load()
    assert str(info.value) == (f"{journal.path} line 3: not a report entry ('m': expected a finite number, got "
                               "'abc'; corrupted journal; delete it or run without --resume)")
    assert isinstance(info.value, InputDataError) and journal.path.read_text() == text  # nothing lost
    journal.unlock()
    plain = Journal(tmp_path / "r.json", "abc", {"method": "lp"})  # without a check: as before
    assert set(plain.load()) == {"a"}
    plain.unlock()


def test_robrel_audit_resume_refuses_a_damaged_journal_before_writing(tmp_path, monkeypatch, capsys):
    """The command: a run's journal (kept: `finish` patched not to remove it) with one entry damaged; `--resume`
    exits 2 with the line, writes no report and keeps the journal; undamaged, it resumes to the same report."""
    from robrel_torch.app.cli import main
    from test_kill_resume import many_audits

    bundle = many_audits(tmp_path / "b", n_audits=6)
    out = tmp_path / "r.json"
    argv = ["audit", str(bundle), "--json", str(out), "--quiet", "--method", "lp"]
    with monkeypatch.context() as patch:
        patch.setattr(Journal, "finish", lambda self: (self.close(), self.unlock()))
        assert main(argv) == 0
    report = json.loads(out.read_text())
    out.unlink()
    journal = out.with_name("r.json.partial.jsonl")
    lines = journal.read_text().splitlines()
    record = json.loads(lines[2])
    record["entry"]["M"] = "0.5"
    journal.write_text("\n".join([*lines[:2], json.dumps(record), *lines[3:]]) + "\n")
    capsys.readouterr()
    assert main(argv + ["--resume"]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"robrel: error: {journal} line 3: not a report entry ('M': expected a finite number, got '0.5'; corrupted "
        "journal; delete it or run without --resume)")
    assert not out.exists() and journal.read_text().splitlines()[2] == json.dumps(record)
    journal.write_text("\n".join(lines) + "\n")
    assert main(argv + ["--resume"]) == 0
    resumed = json.loads(out.read_text())
    assert [{k: v for k, v in e.items() if k != "solver"} for e in resumed["audits"]] == \
        [{k: v for k, v in e.items() if k != "solver"} for e in report["audits"]]
