"""Batch faults: a batch audit killed at random points and resumed gives the uninterrupted report;
output errors (read-only folder, disk full) are one clear line, exit 2, no partial file.

``ROBREL_KILL_POINTS`` sets the number of kills of the LP run (CI default 8; the issue's target
run used 24, see docs/trust.md).
"""

from __future__ import annotations

import errno
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from robrel_torch.app.cli import main
from robrel_torch.io import BundleSpec, trajectory_id, write_bundle
from robrel_torch.testing import random_mdp, random_policy, sample_trajectories

ROOT = Path(__file__).resolve().parents[1]
KILLS = int(os.environ.get("ROBREL_KILL_POINTS", "8"))
N_AUDITS = 30


def many_audits(path: Path, n_audits: int = N_AUDITS, seed: int = 0) -> Path:
    g = torch.Generator().manual_seed(seed)
    H, S, A = 4, 5, 3
    env = random_mdp(S, A, H, generator=g)
    pi1, pi2 = random_policy(S, A, H, generator=g), random_policy(S, A, H, generator=g)
    st, ac = sample_trajectories(env, pi1, 40, generator=g)
    rng = random.Random(seed)
    prefs = [{"preferred": trajectory_id("logs", 0), "rejected": trajectory_id("logs", 1), "t": 1.0, "audit": ""}]
    for j in range(n_audits):
        name = f"audit{j:02d}"
        for _ in range(4):
            i, k = rng.sample(range(40), 2)
            prefs.append({"preferred": trajectory_id("logs", i), "rejected": trajectory_id("logs", k),
                          "t": round(rng.uniform(0.2, 1.5), 3), "audit": name})
        if j == 7:  # an empty audit: a contradictory cycle, reported as an error entry
            prefs.append({"preferred": trajectory_id("logs", 1), "rejected": trajectory_id("logs", 0), "t": -1.5,
                          "audit": name})
    return write_bundle(path, BundleSpec(environments={"main": env}, policies={"pi1": pi1, "pi2": pi2},
                                         datasets={"logs": (st, ac)}, preferences=prefs,
                                         demonstrations=[{"expert": "logs", "environment": "main", "t": 2.0}],
                                         application={"policy1": "pi1", "policy2": "logs", "environment": "main",
                                                      "estimates": [0.0]}))


def _cmd(bundle: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "robrel_torch", "audit", str(bundle), "--json", str(out), "--quiet", *extra]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")


def _bounds(report: dict) -> list:
    return [(a["audit"], a.get("m"), a.get("M"), "error" in a) for a in report["audits"]]


def _same(a: dict, b: dict) -> None:
    assert [x[0] for x in _bounds(a)] == [x[0] for x in _bounds(b)]
    for (n, m1, M1, e1), (_, m2, M2, e2) in zip(_bounds(a), _bounds(b)):
        assert e1 == e2, n
        if not e1:
            assert abs(m1 - m2) <= 1e-9 and abs(M1 - M2) <= 1e-9, (n, m1, m2, M1, M2)


def _stamp(journal: Path):
    try:
        st_ = journal.stat()
        return (st_.st_ino, st_.st_mtime_ns, st_.st_size)
    except FileNotFoundError:
        return None


def _lines(journal: Path) -> int:
    """Lines in the journal, 0 when it is absent (a run that finished has removed it)."""
    try:
        return len(journal.read_bytes().splitlines())
    except FileNotFoundError:
        return 0


def _journal_started(journal: Path, proc, before=None) -> float:
    """Wait until the run has (re)written its journal header: the bundle is read, solving starts."""
    while proc.poll() is None:
        now = _stamp(journal)
        if now is not None and now != before:
            break
        time.sleep(0.002)
    return time.perf_counter()


def _kill_and_resume(tmp_path: Path, bundle: Path, kills: int, extra: tuple[str, ...], seed: int) -> dict:
    ref = tmp_path / "ref" / "r.json"
    ref.parent.mkdir()
    ref_journal = ref.with_name(ref.name + ".partial.jsonl")
    proc = subprocess.Popen(_cmd(bundle, ref, *extra), env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    t_start = _journal_started(ref_journal, proc)
    span = time.perf_counter() - t_start if proc.wait() == 1 else pytest.fail("reference run failed")
    reference = json.loads(ref.read_text())
    out = tmp_path / "run" / "r.json"
    out.parent.mkdir()
    journal = out.with_name(out.name + ".partial.jsonl")
    rng = random.Random(seed)
    stats = {"kills": 0, "journaled_at_kill": [], "finished_early": 0, "solve_seconds": round(span, 3)}
    while stats["kills"] < kills:
        before = _stamp(journal)
        proc = subprocess.Popen(_cmd(bundle, out, "--resume", *extra), env=_env(), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        _journal_started(journal, proc, before)  # kill while solving, not while importing torch
        if rng.random() < 0.75:  # most kills after the first new entry (past the scipy import)
            n0 = _lines(journal)
            while proc.poll() is None and _lines(journal) <= n0:
                time.sleep(0.002)
        time.sleep(rng.uniform(0.0, span / 2))
        if proc.poll() is not None:  # finished before the kill: start over from scratch
            stats["finished_early"] += 1
            out.unlink()
            continue
        proc.send_signal(rng.choice([signal.SIGKILL, signal.SIGTERM]))
        proc.wait()
        stats["kills"] += 1
        stats["journaled_at_kill"].append(
            max(len(journal.read_text(errors="replace").splitlines()) - 1, 0) if journal.exists() else 0)
        assert not out.exists() or json.loads(out.read_text())  # never a torn report
    p = subprocess.run(_cmd(bundle, out, "--resume", *extra), env=_env(), capture_output=True, text=True)
    assert p.returncode == 1, p.stderr
    _same(reference, json.loads(out.read_text()))
    assert sorted(q.name for q in out.parent.iterdir()) == ["r.json"]  # no journal, no temp file
    return stats


def test_kill_resume_lp(tmp_path):
    bundle = many_audits(tmp_path / "bundle")
    stats = _kill_and_resume(tmp_path, bundle, KILLS, ("--method", "lp"), seed=1)
    assert stats["kills"] == KILLS
    print("kill points:", stats)


def test_kill_resume_pdsm_chunks(tmp_path):
    bundle = many_audits(tmp_path / "bundle", n_audits=12)
    extra = ("--method", "pdsm", "--iterations", "3000", "--chunk-size", "3")
    stats = _kill_and_resume(tmp_path, bundle, max(KILLS // 3, 2), extra, seed=2)
    print("kill points:", stats)


def test_partial_chunk_is_redone(tmp_path, capsys, monkeypatch):
    """A chunk journaled only in part is solved again as a whole (same batch, same result)."""
    import robrel_torch.io.named_audits as batch

    bundle = many_audits(tmp_path / "bundle", n_audits=5)
    out = tmp_path / "r.json"
    opts = ["--method", "pdsm", "--iterations", "500", "--chunk-size", "2", "--quiet", "--json", str(out)]
    assert main(["audit", str(bundle), *opts]) == 0
    ref = json.loads(out.read_text())
    journal = out.with_name(out.name + ".partial.jsonl")
    real = batch.solve_audits
    calls = []

    def stop_after(n):
        count = [0]

        def fake(audits, *a, on_entry=None, **k):
            def wrapped(e):
                on_entry(e)
                count[0] += 1
                if count[0] >= n:
                    raise KeyboardInterrupt
            return real(audits, *a, on_entry=wrapped, **k)
        return fake

    with monkeypatch.context() as m:
        m.setattr(batch, "solve_audits", stop_after(3))
        assert main(["audit", str(bundle), *opts]) == 130
    assert len(journal.read_text().splitlines()) == 1 + 3
    monkeypatch.setattr(batch, "solve_audits", lambda a, *x, **k: calls.append([n for n, _ in a]) or real(a, *x, **k))
    assert main(["audit", str(bundle), *opts, "--resume"]) == 0
    assert calls == [["audit02", "audit03"], ["audit04"]]
    _same(ref, json.loads(out.read_text()))


# ---------------------------------------------------------------------------------------- output errors
def _listing(d: Path) -> list[str]:
    return sorted(q.name for q in d.iterdir()) if d.exists() else []


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root ignores directory permissions")
def test_read_only_output_dir(tmp_path, capsys):
    bundle = many_audits(tmp_path / "bundle", n_audits=2)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        rc = main(["audit", str(bundle), "--method", "lp", "--json", str(ro / "r.json"), "--quiet"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and err[-1].startswith("robrel: error: cannot write") and "ermission" in err[-1]
        assert _listing(ro) == []
    finally:
        ro.chmod(0o755)


def test_output_parent_not_a_directory(tmp_path, capsys):
    bundle = many_audits(tmp_path / "bundle", n_audits=2)
    (tmp_path / "afile").write_text("x")
    what = {"--json": "the report", "--csv": "the CSV report"}
    for opt in ("--json", "--csv"):
        rc = main(["audit", str(bundle), "--method", "lp", opt, str(tmp_path / "afile" / "r.out"), "--quiet"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) >= 1 and err[-1].startswith("robrel: error: cannot write"), err
        assert err[-1] == f"robrel: error: cannot write {what[opt]} {tmp_path / 'afile' / 'r.out'}: " \
                          f"{tmp_path / 'afile'} is not a folder"
    assert (tmp_path / "afile").read_text() == "x"


def test_disk_full_on_report(tmp_path, capsys, monkeypatch):
    """ENOSPC while writing the report: exit 2, one line, no partial file; the journal keeps every
    solved audit, so --resume (disk freed) solves nothing again."""
    import robrel_torch.io.named_audits as batch
    import robrel_torch.io.journal as journal_module

    bundle = many_audits(tmp_path / "bundle", n_audits=3)
    out = tmp_path / "o" / "r.json"
    out.parent.mkdir()
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, text):
            if '"format": "robrel-report/1"' in text:
                self.f.write(text[: len(text) // 2])
                self.f.flush()
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return self.f.write(text)

        def __getattr__(self, k):
            return getattr(self.f, k)

    with monkeypatch.context() as m:
        m.setattr(journal_module.os, "fdopen", lambda *a, **k: Full(real_fdopen(*a, **k)))
        rc = main(["audit", str(bundle), "--method", "lp", "--json", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err[-1] == f"robrel: error: cannot write the report {out}: No space left on device"
    assert _listing(out.parent) == ["r.json.partial.jsonl"]  # no report, no temp file
    calls = []
    real = batch.solve_audits
    monkeypatch.setattr(batch, "solve_audits", lambda a, *x, **k: calls.append(a) or real(a, *x, **k))
    assert main(["audit", str(bundle), "--method", "lp", "--json", str(out), "--quiet", "--resume"]) == 0
    assert calls == [] and _listing(out.parent) == ["r.json"]


def test_disk_full_on_journal(tmp_path, capsys, monkeypatch):
    import robrel_torch.io.journal as journal_module

    bundle = many_audits(tmp_path / "bundle", n_audits=3)
    out = tmp_path / "o" / "r.json"
    out.parent.mkdir()
    real_open = open

    class Full:
        def __init__(self, f):
            self.f = f

        def write(self, _text):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __getattr__(self, k):
            return getattr(self.f, k)

    def bad_open(path, mode="r", *a, **k):
        f = real_open(path, mode, *a, **k)
        return Full(f) if str(path).endswith(".partial.jsonl") and "a" in mode else f

    monkeypatch.setattr(journal_module, "open", bad_open, raising=False)
    rc = main(["audit", str(bundle), "--method", "lp", "--json", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err[-1].startswith("robrel: error: cannot write the journal") and "No space" in err[-1]
    assert "r.json" not in _listing(out.parent)
