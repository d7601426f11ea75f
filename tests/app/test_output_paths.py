"""Output paths of the command: a missing folder is an error naming it (exit 2, nothing created, nothing
solved), a file where a folder should be says "is not a folder", reports get the usual mode (umask)."""

import os

import pytest

from app_helpers import run


@pytest.mark.parametrize("opt,what", [("--json", "the report"), ("--csv", "the CSV report")])
def test_a_missing_parent_folder_is_an_error(problem, tmp_path, capsys, monkeypatch, opt, what):
    import robrel_torch.io.named_audits as batch

    monkeypatch.setattr(batch, "solve_audits", lambda *a, **k: pytest.fail("solved before checking the outputs"))
    target = tmp_path / "nowhere" / "deeper" / "r.out"
    rc, out, err = run(capsys, "audit", problem.path, opt, target, "--quiet")
    assert rc == 2
    assert err.strip().splitlines() == [f"robrel: error: cannot write {what} {target}: the folder {target.parent} "
                                        "does not exist (create it first)"]
    assert not (tmp_path / "nowhere").exists()


@pytest.mark.parametrize("opt,what", [("--json", "the report"), ("--csv", "the CSV report")])
def test_a_file_as_parent_is_not_a_folder(problem, tmp_path, capsys, opt, what):
    (tmp_path / "afile").write_text("x")
    target = tmp_path / "afile" / "r.out"
    rc, _, err = run(capsys, "audit", problem.path, opt, target, "--quiet")
    assert rc == 2
    assert err.strip().splitlines()[-1] == (f"robrel: error: cannot write {what} {target}: {tmp_path / 'afile'} "
                                            "is not a folder")
    assert (tmp_path / "afile").read_text() == "x"


@pytest.mark.parametrize("umask", [0o022, 0o027])
def test_reports_get_the_umask_mode(problem, tmp_path, capsys, umask):
    old = os.umask(umask)
    try:
        rc, _, _ = run(capsys, "audit", problem.path, "--method", "lp", "--quiet", "--json", tmp_path / "r.json",
                       "--csv", tmp_path / "r.csv")
    finally:
        os.umask(old)
    assert rc == 0
    for name in ("r.json", "r.csv"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~umask, name


def test_plot_out_folders(feature_problem, tmp_path, capsys):
    missing = tmp_path / "nowhere" / "figs"
    rc, _, err = run(capsys, "plot", feature_problem.path, "--out", missing, "--method", "lp")
    assert rc == 2 and err.strip().splitlines()[-1] == (
        f"robrel: error: cannot write the figures folder {missing}: the folder {missing.parent} does not exist "
        "(create it first)")
    assert not missing.parent.exists()
    (tmp_path / "afile").write_text("x")
    rc, _, err = run(capsys, "plot", feature_problem.path, "--out", tmp_path / "afile", "--method", "lp")
    assert rc == 2 and err.strip().splitlines()[-1].endswith(f"{tmp_path / 'afile'} is not a folder")
    # a new folder in an existing one is created (and only that one)
    rc, out, _ = run(capsys, "plot", feature_problem.path, "--out", tmp_path / "figs", "--method", "lp",
                     "--grid-step", "0.25")
    assert rc == 0 and (tmp_path / "figs" / "feasible_set.png").stat().st_size > 1000
