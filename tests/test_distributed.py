import pytest

pytest.importorskip("dask.dataframe", reason="the dask extra is not installed")
pytest.importorskip("dask.distributed", reason="the dask extra is not installed")

from robrel_torch.io.named_audits import solve_audits  # noqa: E402
from robrel_torch.io import read_bundle  # noqa: E402

from conftest import Problem  # noqa: E402


def test_dask_local_cluster_matches_local_run(tmp_path):
    from robrel_torch.distributed import audit_bundle_distributed

    p = Problem(tmp_path / "b", audits=("a", "b", "c"))
    # the framework's feedback too: BTL rows (one common, one of audit b), the temperature, a linear-feedback table
    prefs = p.path / "preferences.csv"
    lines = prefs.read_text().splitlines()
    lines = [lines[0] + ",probability,tolerance"] + [x + ",," for x in lines[1:]]
    lines += ["logs-6,logs-7,,,0.7,0.5", "logs-1,logs-5,,b,0.4,0.25"]
    prefs.write_text("\n".join(lines) + "\n")
    (p.path / "lf.csv").write_text("step,state,action,coefficient\n0,1,0,1.0\n2,3,1,-0.5\n")
    (p.path / "bundle.toml").write_text((p.path / "bundle.toml").read_text()
                                        + '\n[feedback]\ntemperature = 0.5\n\n[[linear_feedback]]\ncoefficients = "lf.csv"\nt = 0.5\n')
    b = read_bundle(p.path)
    assert b.audits["b"].n_trajectory_comparisons == b.audits["a"].n_trajectory_comparisons + 2
    local = solve_audits(list(b.audits.items()), b.c, method="lp", certify=True)
    dist = audit_bundle_distributed(p.path, method="lp", n_workers=2, npartitions=2, certify=True)
    assert [e["audit"] for e in dist] == [e["audit"] for e in local] == ["a", "b", "c"]
    for x, y in zip(local, dist):
        assert abs(x["m"] - y["m"]) <= 1e-9 and abs(x["M"] - y["M"]) <= 1e-9
        assert set(x["certificate"]) == set(y["certificate"]) == {"m_lower", "m_upper", "M_lower", "M_upper"}
        assert all(abs(x["certificate"][k] - y["certificate"][k]) <= 1e-9 for k in x["certificate"])


def test_core_does_not_import_dask():
    import subprocess
    import sys
    code = ("import sys, robrel_torch, robrel_torch.app.cli, robrel_torch.io, robrel_torch.io.named_audits; "
            "assert not any(m == 'dask' or m.startswith('dask.') for m in sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.parametrize("kw, match", [
    ({"method": "simplex"}, "method must be one of"),
    ({"config": {"iterations": 10}}, "config: expected an LPConfig"),
    ({"certify": "yes"}, "certify must be true or false"),
    ({"npartitions": 0}, "npartitions must be a positive integer"),
])
def test_arguments_are_checked_before_any_worker_starts(tmp_path, monkeypatch, kw, match):
    """A wrong method or config had reached the workers, and came back as an exception from a task."""
    import dask.distributed

    from robrel_torch import InputDataError
    from robrel_torch.distributed import audit_bundle_distributed

    def no_cluster(*args, **kwargs):
        raise AssertionError("a cluster was started")

    monkeypatch.setattr(dask.distributed, "LocalCluster", no_cluster)
    p = Problem(tmp_path / "b", audits=("a", "b"))
    with pytest.raises(InputDataError, match=match):
        audit_bundle_distributed(p.path, n_workers=1, **kw)


@pytest.fixture(scope="module")
def inproc_client():
    from dask.distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None)
    client = Client(cluster)
    yield client
    client.close()
    cluster.close()


def _edited(tmp_path, edit):
    p = Problem(tmp_path / "b", audits=("a", "b"))
    prefs = p.path / "preferences.csv"
    prefs.write_bytes(edit(prefs.read_bytes().split(b"\n")))
    return p.path


@pytest.mark.parametrize("edit", [
    lambda L: b"\n".join(L[:3] + [L[3] + b"\xff"] + L[4:]),  # bytes that are not UTF-8
    lambda L: b"\n".join(L[:3] + [L[3] + b",extra"] + L[4:]),  # a row with a cell too many
    lambda L: b"",  # an empty file
    lambda L: b"\n".join(L[:2] + [b""] + L[2:4] + [L[4].replace(b"logs-", b"nowhere-", 1)] + L[5:]),  # blank line
], ids=["not-utf8", "ragged", "empty", "blank-line-then-unknown-id"])
def test_a_bad_preferences_file_gets_the_bundle_readers_error(tmp_path, inproc_client, edit):
    """The dask path read preferences.csv with pandas: bytes that are not UTF-8 raised a bare UnicodeDecodeError, a
    ragged row a ParserError, an empty file an EmptyDataError, and a blank line shifted every later row number by
    one.  Each error is now the bundle reader's, the same line naming the same row."""
    from robrel_torch.distributed import audit_bundle_distributed
    from robrel_torch.errors import InputDataError

    path = _edited(tmp_path, edit)
    with pytest.raises(InputDataError) as expected:
        read_bundle(path)
    with pytest.raises(InputDataError) as got:
        audit_bundle_distributed(path, method="lp", client=inproc_client)
    assert str(got.value) == str(expected.value)


def test_blank_lines_are_skipped_as_the_reader_skips_them(tmp_path, inproc_client):
    from robrel_torch.distributed import audit_bundle_distributed

    path = _edited(tmp_path, lambda L: b"\n".join(L[:2] + [b"", b"  ,  ,"] + L[2:]))
    b = read_bundle(path)
    local = solve_audits(list(b.audits.items()), b.c, method="lp")
    dist = audit_bundle_distributed(path, method="lp", client=inproc_client)
    assert [e["audit"] for e in dist] == [e["audit"] for e in local]
    assert all(abs(x["m"] - y["m"]) <= 1e-9 and abs(x["M"] - y["M"]) <= 1e-9 for x, y in zip(local, dist))
