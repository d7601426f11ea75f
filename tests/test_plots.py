"""The feasible-set figure: the marked rewards, the robust one above all, stay visible inside the point cloud."""

import pytest
import torch

pytest.importorskip("matplotlib")
np = pytest.importorskip("numpy")

from robrel_torch.errors import InputDataError  # noqa: E402
from robrel_torch.plots import MARKER_STYLES, feasible_set_figure, plot_feasible_set  # noqa: E402


def _pixel(fig, ax, point):
    """The RGB of the rendered figure where the 3-D ``point`` lands."""
    from mpl_toolkits.mplot3d import proj3d

    fig.canvas.draw()
    x, y, _ = proj3d.proj_transform(*point, ax.get_proj())
    px, py = ax.transData.transform((x, y))
    buf = np.asarray(fig.canvas.buffer_rgba())
    return buf[int(round(buf.shape[0] - py)), int(round(px))][:3]


def test_the_robust_marker_is_drawn_on_top_of_the_cloud():
    import matplotlib.pyplot as plt

    g = torch.linspace(0.3, 0.7, 12, dtype=torch.float64)
    cloud = torch.cartesian_prod(g, g, g)  # the robust reward at the centre of a dense cloud
    markers = {"robust": torch.tensor([0.5, 0.5, 0.5]), "r_hat_m": torch.tensor([0.3, 0.3, 0.3]),
               "r_hat_M": torch.tensor([0.7, 0.7, 0.7])}
    fig, ax = feasible_set_figure(cloud, markers)
    try:
        assert tuple(_pixel(fig, ax, (0.5, 0.5, 0.5))) == (0, 0, 0)  # black, not the orange of the cloud
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert labels[-1] == "robust"  # drawn last
        zorders = {c.get_label(): c.get_zorder() for c in ax.collections}
        assert zorders["robust"] == max(zorders.values()) > zorders["feasible set"]
    finally:
        plt.close(fig)
    # distinct markers
    assert len({style[1] for style in MARKER_STYLES.values()}) == len(MARKER_STYLES)


def test_plot_feasible_set_writes_a_png(tmp_path):
    pts = torch.rand(50, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    out = plot_feasible_set(pts, {"robust": torch.tensor([0.5, 0.5, 0.5])}, tmp_path / "f.png")
    assert out.stat().st_size > 1000


# ---------------------------------------------------------------------- wrong arguments (stop 38)
# Each case raised a bare error before: `plot_feasible_set(None, ...)` "'NoneType' object has no attribute 'dim'",
# `plot_item_maps({"e": grid}, path, starts={"e": 7})` drew off the panel, `plot_query_curves("ab", path)` "'str'
# object has no attribute 'items'", a path of 3 "expected str, bytes or os.PathLike object, not int".
from robrel_torch.plots import (plot_assertions, plot_item_maps, plot_pdsm_trajectories,  # noqa: E402
                                plot_query_curves, read_item_maps)

from conftest import assert_names_argument, wrong_argument_cases  # noqa: E402

PTS = torch.rand(5, 3, generator=torch.Generator().manual_seed(0))
GRID = torch.zeros(2, 3, dtype=torch.int64)
CASES = [
    ("plot_feasible_set: feasible: expected a tensor of numbers", lambda p: plot_feasible_set(None, {}, p)),
    ("plot_feasible_set: feasible: expected shape (n, 3)", lambda p: plot_feasible_set(torch.ones(4, 2), {}, p)),
    ("plot_feasible_set: feasible: expected finite real numbers",
     lambda p: plot_feasible_set(torch.full((2, 3), float("nan")), {}, p)),
    ("plot_feasible_set: markers: expected a mapping", lambda p: plot_feasible_set(PTS, [PTS[0]], p)),
    ("plot_feasible_set: markers['r']: expected 3 reward parameters",
     lambda p: plot_feasible_set(PTS, {"r": torch.ones(2)}, p)),
    ("plot_feasible_set: axis_names: expected 3 strings", lambda p: plot_feasible_set(PTS, {}, p, axis_names="BST")),
    ("plot_feasible_set: title: expected a string", lambda p: plot_feasible_set(PTS, {}, p, title=None)),
    ("plot_feasible_set: max_points must be a positive integer", lambda p: plot_feasible_set(PTS, {}, p, max_points=0)),
    ("plot_feasible_set: limits: expected (lower, upper)", lambda p: plot_feasible_set(PTS, {}, p, limits=1.0)),
    ("plot_feasible_set: limits: expected lower < upper",
     lambda p: plot_feasible_set(PTS, {}, p, limits=((0, 0, 1), (1, 1, 1)))),
    ("plot_feasible_set: path: expected a path", lambda p: plot_feasible_set(PTS, {}, 3)),
    ("plot_item_maps: maps: expected a mapping", lambda p: plot_item_maps([GRID], p)),
    ("plot_item_maps: maps: expected at least one entry", lambda p: plot_item_maps({}, p)),
    ("plot_item_maps: maps['e']: expected shape (n, 3)", lambda p: plot_item_maps({"e": torch.zeros(2, 4)}, p)),
    ("plot_item_maps: maps['e']: expected at least one step of items 0..3",
     lambda p: plot_item_maps({"e": GRID + 4}, p)),
    ("plot_item_maps: starts['e'] must be an integer in [0, 2]", lambda p: plot_item_maps({"e": GRID}, p,
                                                                                            starts={"e": 7})),
    ("plot_pdsm_trajectories: lo: expected a BoundResult", lambda p: plot_pdsm_trajectories(None, None, p)),
    ("plot_assertions: selection: expected a ModelSelection", lambda p: plot_assertions([], p)),
    ("plot_query_curves: curves: expected a mapping", lambda p: plot_query_curves("ab", p)),
    ("plot_query_curves: curves['a']: expected finite real numbers", lambda p: plot_query_curves({"a": [1, np.inf]}, p)),
    ("plot_query_curves: curves['a']: expected a tensor of numbers", lambda p: plot_query_curves({"a": [1, None]}, p)),
    ("plot_query_curves: bands['b']: no such curve", lambda p: plot_query_curves({"a": [1]}, p,
                                                                                  bands={"b": ([0], [1])})),
    ("plot_query_curves: bands['a']: low has 1 values and high 2",
     lambda p: plot_query_curves({"a": [1]}, p, bands={"a": ([0], [1, 2])})),
    ("read_item_maps: path: expected a path", lambda p: read_item_maps(None)),
    ("read_item_maps: horizon must be a positive integer", lambda p: read_item_maps(p, horizon=0)),
]


@wrong_argument_cases(CASES)
def test_a_wrong_argument_is_an_input_data_error_naming_it(tmp_path, expected, build):
    assert_names_argument(expected, build, tmp_path / "f.png")
    assert not (tmp_path / "f.png").exists()


def _maps_csv(tmp_path, *rows):
    path = tmp_path / "maps.csv"
    path.write_text("environment,step,lane,item\n" + "".join(r + "\n" for r in rows))
    return path


def test_read_item_maps_fills_the_cells_no_row_gives_with_no_item(tmp_path):
    maps = read_item_maps(_maps_csv(tmp_path, "a,0,1,0", "a,2,2,2", "b,0,0,1"))
    assert torch.equal(maps["a"], torch.tensor([[3, 0, 3], [3, 3, 3], [3, 3, 2]]))
    assert torch.equal(maps["b"], torch.tensor([[1, 3, 3]]))


@pytest.mark.parametrize("row,message", [
    # each raised a bare ValueError / IndexError / RuntimeError, or (1e9) tried to allocate a grid of 1e9 steps,
    # or (0.5) was truncated to step 0
    ("a,x,0,1", "maps.csv row 3, column 'step': expected step in 0..4 written as an integer, got 'x'"),
    ("a,0.5,0,1", "maps.csv row 3, column 'step': expected step in 0..4 written as an integer, got '0.5'"),
    ("a,1000000000,0,1", "maps.csv row 3, column 'step': step 1000000000 is out of range 0..4"),
    ("a,-3,0,1", "maps.csv row 3, column 'step': step -3 is out of range 0..4"),
    ("a,0,7,1", "maps.csv row 3, column 'lane': lane 7 is out of range 0..2"),
    ("a,0,0,9", "maps.csv row 3, column 'item': item 9 is out of range 0..3"),
    ("a,,0,1", "maps.csv row 3, column 'step': empty cell, expected a value"),
    (",0,0,1", "maps.csv row 3, column 'environment': empty cell, expected a value"),
    ("a,0,1,2", "maps.csv row 3: environment 'a', step 0, lane 1 is given twice (first at row 2)"),
])
def test_read_item_maps_names_the_row_and_column_of_a_bad_cell(tmp_path, row, message):
    with pytest.raises(InputDataError) as info:
        read_item_maps(_maps_csv(tmp_path, "a,0,1,0", row), horizon=5)
    assert str(info.value) == f"{tmp_path / 'maps.csv'} row " + message.split(" row ", 1)[1]


def test_read_item_maps_refuses_an_empty_file_and_caps_the_steps_without_a_horizon(tmp_path):
    from robrel_torch.plots import MAX_MAP_STEPS

    with pytest.raises(InputDataError, match="no rows; expected one row per environment, step and lane"):
        read_item_maps(_maps_csv(tmp_path))
    with pytest.raises(InputDataError, match=f"step {MAX_MAP_STEPS} is out of range 0..{MAX_MAP_STEPS - 1}"):
        read_item_maps(_maps_csv(tmp_path, f"a,{MAX_MAP_STEPS},0,1"))
    assert read_item_maps(_maps_csv(tmp_path, f"a,{MAX_MAP_STEPS - 1},0,1"))["a"].shape == (MAX_MAP_STEPS, 3)


def test_plot_query_curves_draws_bands_and_item_maps_draw_start_lanes(tmp_path):
    out = plot_query_curves({"a": [1.0, 0.5], "b": np.array([1.0, 0.7])}, tmp_path / "q.png",
                            bands={"a": ([0.9, 0.4], [1.1, 0.6])})
    assert out.read_bytes()[:4] == b"\x89PNG"
    out = plot_item_maps({"e": GRID.float()}, tmp_path / "m.png", starts={"e": np.int64(2)})
    assert out.read_bytes()[:4] == b"\x89PNG"
