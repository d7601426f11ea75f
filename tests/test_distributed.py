import pytest

pytest.importorskip("dask.dataframe", reason="the dask extra is not installed")
pytest.importorskip("dask.distributed", reason="the dask extra is not installed")

from robrel_torch.io.named_audits import solve_audits  # noqa: E402
from robrel_torch.io import read_bundle  # noqa: E402

from conftest import Problem  # noqa: E402


def test_dask_local_cluster_matches_local_run(tmp_path):
    from robrel_torch.distributed import audit_bundle_distributed

    p = Problem(tmp_path / "b", audits=("a", "b", "c"))
    b = read_bundle(p.path)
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
