"""``robrel plot``: the figures of one audit with the chosen solver (the road bundle's own run is in
tests/test_road.py)."""

import pytest

from app_helpers import _tetrahedron_bundle, run

pytest.importorskip("matplotlib")


def test_plot_with_each_method(feature_problem, tmp_path, capsys):
    out = tmp_path / "fig"
    rc, stdout, err = run(capsys, "plot", feature_problem.path, "--out", out, "--grid-step", "0.25", "--method", "lp")
    assert rc == 0, err
    assert stdout.splitlines() == [str(out / "feasible_set.png")]
    assert "no pdsm_trajectories.png: method lp records no iterates" in err
    rc, stdout, err = run(capsys, "plot", feature_problem.path, "--out", out, "--grid-step", "0.25",
                          "--method", "pdsm", "--iterations", "300", "--audit", "b")
    assert rc == 0, err
    assert stdout.splitlines() == [str(out / "pdsm_trajectories.png"), str(out / "feasible_set.png")]
    assert (out / "pdsm_trajectories.png").stat().st_size > 5000


@pytest.mark.parametrize("argv,needle", [
    (["--method", "lp", "--iterations", "10"], '--iterations: method "lp" takes no iterations'),
    (["--out", "{b}/fig"], "refusing to write inside the bundle directory"),
    (["--audit", "nope"], "--audit nope: no such audit (audits: a, b)"),
])
def test_plot_errors(feature_problem, capsys, argv, needle):
    argv = [a.format(b=feature_problem.path) for a in argv]
    rc, _, err = run(capsys, "plot", feature_problem.path, *(["--out", str(feature_problem.path.parent / "f")]
                                                           if "--out" not in argv else []), *argv)
    assert rc == 2 and needle in err.strip().splitlines()[-1], err
    assert not (feature_problem.path / "fig").exists()


def test_reward_kind_draws_the_centre(tmp_path, capsys):
    path = _tetrahedron_bundle(tmp_path / "tetra")
    rc, out, _ = run(capsys, "plot", path, "--out", tmp_path / "figs", "--method", "lp", "--grid-step", "0.1")
    assert rc == 0 and out.strip().splitlines() == [str(tmp_path / "figs" / "feasible_set.png")]
    assert (tmp_path / "figs" / "feasible_set.png").read_bytes()[:4] == b"\x89PNG"


def test_a_bundle_with_no_figure_to_draw_says_what_each_needs(problem, tmp_path, capsys):
    """A tabular bundle under the LP has no figure: the command once exited 0 having written nothing (and made an
    empty --out folder); now exit 2 with what each figure needs, and no folder left behind."""
    out = tmp_path / "figs"
    rc, stdout, err = run(capsys, "plot", problem.path, "--out", out, "--method", "lp")
    assert rc == 2 and stdout == "" and not out.exists()
    assert err.strip().splitlines()[-1] == (
        "robrel: error: no figure applies (method lp, tabular rewards): pdsm_trajectories.png needs --method pdsm; "
        "feasible_set.png needs rewards linear in 3 features; maps.png needs the bundle's maps.csv")
    rc, stdout, err = run(capsys, "plot", problem.path, "--out", out, "--method", "pdsm", "--iterations", "100")
    assert rc == 0 and stdout.splitlines() == [str(out / "pdsm_trajectories.png")]


def _road_copy(tmp_path, maps_row=None):
    import shutil
    from pathlib import Path

    road = tmp_path / "road"
    shutil.copytree(Path(__file__).resolve().parents[2] / "datasets" / "road", road)
    if maps_row is not None:
        lines = (road / "maps.csv").read_text().splitlines()
        lines[1] = maps_row
        (road / "maps.csv").write_text("\n".join(lines) + "\n")
    return road


@pytest.mark.parametrize("row,needle", [
    ("road,x,0,1", "maps.csv row 2, column 'step': expected step in 0..4 written as an integer, got 'x'"),
    ("road,1000000000,0,1", "maps.csv row 2, column 'step': step 1000000000 is out of range 0..4"),
    ("road,0,0,9", "maps.csv row 2, column 'item': item 9 is out of range 0..3"),
])
def test_a_bad_maps_csv_is_one_line_before_any_solve(tmp_path, capsys, row, needle):
    """A bad cell of the road bundle's maps.csv ended `robrel plot` in "internal error ValueError: invalid literal for
    int()" (or IndexError, or an allocation of 1e9 steps) after the solve and the grid; now it is read first, the
    line names the file, row and column, and `validate` reads it too."""
    road = _road_copy(tmp_path, row)
    out = tmp_path / "figs"
    rc, stdout, err = run(capsys, "plot", road, "--out", out, "--method", "lp")
    assert rc == 2 and stdout == "" and not out.exists()
    assert err.strip().splitlines()[-1] == f"robrel: error: {road / needle}"
    rc, _, err = run(capsys, "validate", road)
    assert rc == 2 and err.strip().splitlines()[-1] == f"robrel: error: {road / needle}"


def test_validate_names_the_maps_of_the_road_bundle(tmp_path, capsys):
    rc, out, _ = run(capsys, "validate", _road_copy(tmp_path))
    assert rc == 0 and "  maps (maps.csv, for robrel plot): road, comparisons, demonstration" in out.splitlines()
