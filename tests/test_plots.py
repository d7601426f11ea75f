"""The feasible-set figure: the marked rewards, the robust one above all, stay visible inside the point cloud."""

import pytest
import torch

pytest.importorskip("matplotlib")
np = pytest.importorskip("numpy")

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
