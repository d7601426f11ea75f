"""``--scheduler`` of ``robrel audit`` and ``robrel audit-prefs`` (issue 19): the report a single process
writes, from a dask cluster.

References: the single-process run of the same command.  Tolerances: the LP gives m, M equal to 1e-9
(the same HiGHS solve of the same audit, on another process); the first-order PDSM to 0.01 H, the solver
tests' margin (its batched solve keeps each member's arithmetic, and the cluster solves the very chunks one
process solves, so in practice they agree to the last digit).  ``local:2`` is run once (the LP on 200 audits,
the issue's contract); the other runs connect to one ``LocalCluster`` by address, to keep the time bounded.
"""

import json
import sys

import pytest

from app_helpers import run

pytest.importorskip("dask.distributed")

from robrel_torch.io.generated_bundle import write_many_audits  # noqa: E402

H = 3


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return write_many_audits(tmp_path_factory.mktemp("sched") / "b200", 200, S=4, A=2, H=H, comparisons=(2, 6), seed=1)


@pytest.fixture(scope="module")
def address():
    from dask.distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    yield cluster.scheduler_address
    cluster.close()


def _audits(path):
    return json.loads(path.read_text())["audits"]


def _close(a, b, tol):
    assert [x["audit"] for x in a] == [y["audit"] for y in b]
    worst = max(max(abs(x["m"] - y["m"]), abs(x["M"] - y["M"])) for x, y in zip(a, b))
    assert worst <= tol, worst


def _without_timing(entry):
    return {k: v for k, v in entry.items() if k != "solver"}


def test_local_cluster_gives_the_single_process_report_lp(bundle, tmp_path, capsys):
    one, two = tmp_path / "one.json", tmp_path / "two.json"
    assert run(capsys, "audit", bundle, "--method", "lp", "--json", one, "--quiet")[0] == 0
    rc, _, err = run(capsys, "audit", bundle, "--method", "lp", "--json", two, "--quiet", "--scheduler", "local:2")
    assert rc == 0, err
    a, b = _audits(one), _audits(two)
    assert len(a) == 200
    _close(a, b, 1e-9)
    assert [_without_timing(x) for x in a] == [_without_timing(y) for y in b]


def test_a_scheduler_address_gives_the_single_process_report_pdsm(bundle, address, tmp_path, capsys):
    one, two = tmp_path / "one.json", tmp_path / "two.json"
    assert run(capsys, "audit", bundle, "--method", "pdsm", "--json", one, "--quiet")[0] == 0
    rc, _, err = run(capsys, "audit", bundle, "--method", "pdsm", "--json", two, "--quiet", "--scheduler", address)
    assert rc == 0, err
    _close(_audits(one), _audits(two), 0.01 * H)


def test_a_killed_cluster_run_resumes_to_the_same_report(bundle, address, tmp_path, capsys, monkeypatch):
    """Killed after the first chunk that comes back (whichever it is: the chunks are 64, 64, 64 and 8 audits and
    dask returns them in the order they finish), the journal holds exactly that chunk, and ``--resume`` sends only
    the others and writes the single-process report."""
    import robrel_torch.distributed as distributed

    full = tmp_path / "full.json"
    assert run(capsys, "audit", bundle, "--method", "pdsm", "--json", full, "--quiet")[0] == 0
    out = tmp_path / "r.json"
    real = distributed.solve_chunks
    first: list[int] = []

    def killed_after_one(client, chunks, task, job, on_chunk):
        assert sorted(len(c) for c in chunks) == [8, 64, 64, 64]

        def once(entries):
            first.append(len(entries))
            on_chunk(entries)
            raise KeyboardInterrupt
        return real(client, chunks, task, job, once)

    with monkeypatch.context() as m:
        m.setattr(distributed, "solve_chunks", killed_after_one)
        rc, _, err = run(capsys, "audit", bundle, "--method", "pdsm", "--json", out, "--quiet", "--scheduler", address)
    assert rc == 130 and not out.exists(), (rc, err)
    assert len(first) == 1 and first[0] in (8, 64), first
    journal = tmp_path / "r.json.partial.jsonl"
    lines = journal.read_text().splitlines()
    assert len(lines) == 1 + first[0], (first, len(lines))  # the header and the one chunk that came back
    sent = []
    monkeypatch.setattr(distributed, "solve_chunks",
                        lambda client, chunks, *a: sent.append(sum(len(c) for c in chunks)) or real(client, chunks, *a))
    rc, _, err = run(capsys, "audit", bundle, "--method", "pdsm", "--json", out, "--quiet", "--resume",
                     "--scheduler", address)
    assert rc == 0, err
    assert sent == [200 - first[0]]
    a, b = _audits(full), _audits(out)
    _close(a, b, 0.01 * H)
    assert not journal.exists()


def test_audit_prefs_on_a_cluster_gives_the_single_process_report(address, tmp_path, capsys):
    from test_audit_prefs_command import _log

    prefs, samples, *_ = _log(tmp_path, n=24)
    rows = [json.loads(line) for line in prefs.read_text().splitlines()]
    prefs.write_text("".join(json.dumps({**r, "audit": f"g{i % 5}"}) + "\n" for i, r in enumerate(rows)))
    one, two = tmp_path / "one.json", tmp_path / "two.json"
    assert run(capsys, "audit-prefs", prefs, "--samples", samples, "--json", one, "--quiet")[0] == 0
    rc, _, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--json", two, "--quiet",
                     "--scheduler", address)
    assert rc == 0, err
    a, b = _audits(one), _audits(two)
    assert [x["audit"] for x in a] == [f"g{i}" for i in range(5)]
    _close(a, b, 1e-9)


@pytest.mark.parametrize("command", ["audit", "audit-prefs"])
def test_without_the_dask_extra_the_option_says_how_to_install_it(command, bundle, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import dask.distributed raises ImportError
    argv = [bundle] if command == "audit" else [tmp_path / "p.jsonl", "--samples", tmp_path / "s.jsonl"]
    rc, _, err = run(capsys, command, *argv, "--scheduler", "local:2", "--quiet")
    assert rc == 2
    assert err.strip().splitlines()[-1] == "robrel: error: --scheduler needs the dask extra: pip install 'robrel_torch[dask]'"


@pytest.mark.parametrize("spec", ["local:0", "local:x", "nowhere", "a b:1", ":", "host:", ":8786", "tcp://:8786",
                                  "host:port", "host:0", "host:70000", "tcp://host:8786/x"])
def test_a_bad_scheduler_is_a_usage_error(spec, bundle, capsys):
    rc, _, err = run(capsys, "audit", bundle, "--scheduler", spec, "--quiet")
    assert rc == 2 and "--scheduler" in err and "Traceback" not in err


@pytest.mark.parametrize("spec", ["tcp://host:8786", "host:8786", "tls://10.0.0.1:8786", "[::1]:8786", "tcp://[::1]:8786/"])
def test_scheduler_addresses_parse(spec):
    from robrel_torch.app.scheduler_option import scheduler_spec

    sched = scheduler_spec(spec)
    assert sched.address == spec and sched.workers is None


def test_local_workers_are_at_most_the_cpus(bundle, capsys, monkeypatch, tmp_path):
    """``local:64`` on 2 CPUs had not started its cluster after 120 s, and ``local:1000000`` tried to start a
    million processes: N is at most the CPU count, for the command and for the API."""
    import os

    from robrel_torch import InputDataError
    from robrel_torch.app.scheduler_option import scheduler_spec
    from robrel_torch.distributed import audit_bundle_distributed

    monkeypatch.setattr(os, "cpu_count", lambda: 3)
    assert scheduler_spec("local:3").workers == 3 and scheduler_spec("local").workers == 3
    for spec in ("local:4", "local:1000000"):
        rc, _, err = run(capsys, "audit", bundle, "--scheduler", spec, "--quiet")
        assert rc == 2 and err.strip().splitlines()[-1].endswith(
            f"expected local:N with N at most 3 (the CPUs of this machine: a worker process per CPU), got '{spec}'")
    for n in (4, 0, True, 2.0):
        with pytest.raises(InputDataError, match=r"n_workers must be an integer in 1\.\.3"):
            audit_bundle_distributed(bundle, n_workers=n)
