"""The ``--resume`` journal (``FILE.partial.jsonl``, ``robrel-journal/1``) and atomic writes.

The command-level behaviour (kills at random points, disk full, read-only folders) is in
tests/test_kill_resume.py; these tests pin the class and the on-disk lines.
"""

import errno
import json
import os

import pytest

import robrel_torch.io.journal as journal_module
from robrel_torch.io.journal import (JOURNAL_FORMAT, Journal, JournalError, OutputError, atomic_write,
                                     check_writable, clean_temps)

SETTINGS = {"method": "lp", "solver": "auto", "time_limit": None}
E1 = {"audit": "a", "m": -0.5, "M": 0.25}
E2 = {"audit": "b", "error": {"type": "InfeasibleFeedbackError", "message": "empty"}}


def _journal(tmp_path, digest="abc", settings=SETTINGS):
    (tmp_path / "out").mkdir(exist_ok=True)  # a report's folder must exist (never created)
    return Journal(tmp_path / "out" / "r.json", digest, settings)


def test_on_disk_format_and_resume(tmp_path):
    j = _journal(tmp_path)
    assert j.path == tmp_path / "out" / "r.json.partial.jsonl"
    assert j.load() == {}  # no journal yet
    j.start()
    j.record(E1)
    j.record(E2)
    j.close()
    j.unlock()  # the run ends (its process exits): the next run may take the report
    lines = j.path.read_text().split("\n")
    assert lines == [json.dumps({"journal": JOURNAL_FORMAT, "bundle_sha256": "abc", "settings": SETTINGS}),
                     json.dumps({"entry": E1}), json.dumps({"entry": E2}), ""]
    again = _journal(tmp_path)
    assert again.load() == {"a": E1, "b": E2}
    again.start([E2])  # the kept entries only, rewritten atomically
    again.close()
    assert again.load() == {"b": E2}


def test_refuses_another_bundle_or_other_settings(tmp_path):
    j = _journal(tmp_path)
    j.start([E1])
    j.close()
    j.unlock()
    with pytest.raises(JournalError, match="refusing to resume: the bundle changed since the journal"):
        _journal(tmp_path, digest="other").load()
    with pytest.raises(JournalError, match=r'settings changed .*journal \{"method": "lp", .*now \{"method": "pdsm"'):
        _journal(tmp_path, settings={"method": "pdsm"}).load()


@pytest.mark.parametrize("tail,kept", [
    ('{"entry": {"audit": "b"', {"a"}),          # torn JSON without a newline: redone
    ('{"entry": {"audit": "b"}}', {"a"}),        # whole JSON but no final newline: redone too
    ('{"entry": {"audit": "b"}}\n', {"a", "b"}),
    ('{"entry": {"audit": "b"}}\n\n\n', {"a", "b"}),  # blank lines are ignored
])
def test_torn_last_line(tmp_path, tail, kept):
    j = _journal(tmp_path)
    j.start([E1])
    j.close()
    j.unlock()
    with open(j.path, "a") as f:
        f.write(tail)
    assert set(_journal(tmp_path).load()) == kept


def test_header_without_newline_is_kept(tmp_path):
    j = _journal(tmp_path)
    j.path.parent.mkdir(parents=True, exist_ok=True)
    j.path.write_text(json.dumps(j.header))
    assert j.load() == {}


@pytest.mark.parametrize("text,needle", [
    ('{"journal": "robrel-journal/1"}\nnot json\n{"entry": {"audit": "a"}}\n', "line 2: not a journal line"),
    ('{"journal": "robrel-journal/9"}\n', 'line 1: not a robrel journal (expected "journal": "robrel-journal/1")'),
    ('[1, 2]\n', "line 1: not a robrel journal"),
])
def test_corrupted_journal(tmp_path, text, needle):
    j = _journal(tmp_path)
    j.path.parent.mkdir(parents=True, exist_ok=True)
    j.path.write_text(text)
    with pytest.raises(JournalError) as info:
        j.load()
    assert needle in str(info.value) and str(j.path) in str(info.value)


def test_not_utf8(tmp_path):
    j = _journal(tmp_path)
    j.path.parent.mkdir(parents=True, exist_ok=True)
    j.path.write_bytes(b"\xff\xfe\n")
    with pytest.raises(JournalError, match="not UTF-8 text"):
        j.load()


def test_report_write_and_finish(tmp_path):
    j = _journal(tmp_path)
    stale = j.report.parent / ".r.json.x1.tmp"
    j.report.parent.mkdir(parents=True, exist_ok=True)
    stale.write_text("left by a killed run")
    j.start()
    assert not stale.exists()  # start() cleans the temporary files of both outputs
    j.write_report('{"format": "robrel-report/1"}\n')
    j.finish()
    assert sorted(q.name for q in j.report.parent.iterdir()) == ["r.json"]
    assert j.report.read_text() == '{"format": "robrel-report/1"}\n'
    j.finish()  # twice is fine


def test_atomic_write_failure_leaves_nothing(tmp_path, monkeypatch):
    target = tmp_path / "r.json"
    target.write_text("old")
    real = os.fdopen

    class Full:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, text):
            self.f.write(text[: len(text) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(journal_module.os, "fdopen", lambda *a, **k: Full(real(*a, **k)))
    with pytest.raises(OutputError) as info:
        atomic_write(target, "new text", "the report")
    assert str(info.value) == f"cannot write the report {target}: No space left on device"
    assert target.read_text() == "old" and sorted(q.name for q in tmp_path.iterdir()) == ["r.json"]


def test_check_writable_and_clean_temps(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(OutputError) as info:
        check_writable(tmp_path / "afile" / "r.csv", "the CSV report")
    assert str(info.value) == f"cannot write the CSV report {tmp_path / 'afile' / 'r.csv'}: {tmp_path / 'afile'} is not a folder"
    check_writable(tmp_path / "r.csv", "the CSV report")  # leaves no file
    assert sorted(q.name for q in tmp_path.iterdir()) == ["afile"]
    for name in (".r.csv.a.tmp", ".r.csv.b.tmp", ".other.tmp"):
        (tmp_path / name).write_text("")
    clean_temps(tmp_path / "r.csv")
    assert sorted(q.name for q in tmp_path.iterdir()) == [".other.tmp", "afile"]


@pytest.mark.parametrize("write", [
    lambda p: check_writable(p, "the report"),
    lambda p: atomic_write(p, "{}", "the report"),
])
def test_a_missing_folder_is_an_error_not_created(tmp_path, write):
    target = tmp_path / "missing" / "deeper" / "r.json"
    with pytest.raises(OutputError) as info:
        write(target)
    assert str(info.value) == (f"cannot write the report {target}: the folder {target.parent} does not exist "
                               "(create it first)")
    assert sorted(q.name for q in tmp_path.iterdir()) == []
    # a file further up is named as what is not a folder
    (tmp_path / "blocker").write_text("x")
    with pytest.raises(OutputError, match=f"{tmp_path / 'blocker'} is not a folder$"):
        write(tmp_path / "blocker" / "sub" / "r.json")


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_reports_get_the_usual_mode(tmp_path, umask):
    old = os.umask(umask)
    try:
        atomic_write(tmp_path / "r.json", "{}", "the report")
        (tmp_path / "plain").write_text("")  # what the user's shell would create
    finally:
        os.umask(old)
    mode = (tmp_path / "r.json").stat().st_mode & 0o777
    assert mode == 0o666 & ~umask == (tmp_path / "plain").stat().st_mode & 0o777


def test_one_run_at_a_time_writes_a_report(tmp_path):
    """A second run on the same report fails at once (it would replace the first's journal under it and delete its
    temporary files); the lock goes with finish() or unlock(), and with a failed load."""
    first = _journal(tmp_path)
    first.start([E1])
    second = _journal(tmp_path)
    with pytest.raises(OutputError, match="another robrel run is writing it"):
        second.load()
    with pytest.raises(OutputError, match="another robrel run is writing it"):
        second.start()
    assert first.load() == {"a": E1}  # the holder itself goes on
    first.close()
    first.write_report("{}\n")
    first.finish()
    assert not first.lock_path.exists() and not first.path.exists()
    second.start([E2])  # now free
    second.close()
    second.unlock()
    bad = _journal(tmp_path, digest="other")
    with pytest.raises(JournalError):
        bad.load()
    _journal(tmp_path).start()  # the failed load released the lock


def test_a_second_command_on_the_same_report_exits_2(tmp_path):
    """Two `robrel audit --json FILE` at once: the second exits 2 with one line, the first's journal untouched."""
    import subprocess
    import sys

    from robrel_torch.app.cli import main

    holder = _journal(tmp_path)  # stands for a run in progress on out/r.json
    holder.start([E1])
    out = tmp_path / "out" / "r.json"
    code = subprocess.run([sys.executable, "-m", "robrel_torch", "audit", "--json", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert code.returncode == 2 and "Traceback" not in code.stderr
    assert code.stderr.strip().splitlines()[-1].endswith("wait for it to finish, or give another --json")
    assert holder.load() == {"a": E1} and not out.exists()
    holder.close()
    holder.unlock()
    assert main(["audit", "--json", str(out), "--quiet"]) == 0 and out.exists()
    assert not holder.lock_path.exists()
