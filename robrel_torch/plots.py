"""Figures (matplotlib, imported lazily; written as PNG): the paper's road figures for any small bundle.

- :func:`plot_feasible_set`: feasible grid points in a 3-parameter reward space with marked
  rewards (r*, r_hat_m, r_hat_M, the robust reward), as the paper's figure 1 (right).
- :func:`plot_item_maps`: the item map of each environment (``maps.csv`` of the road bundle).
- :func:`plot_pdsm_trajectories`: the iterates ``r_hat_{m,k}``, ``r_hat_{M,k}`` and the
  objective over iterations (appendix G.3).
- :func:`plot_assertions`: model selection (appendix E.1), the interval ``[m, M]`` of each assertion.
- :func:`plot_query_curves`: active query selection (appendix E.2), the uninformativeness after each
  query for several strategies.
"""

from __future__ import annotations

from collections.abc import Mapping as MappingABC
from pathlib import Path
from typing import Mapping, Sequence

import torch
from torch import Tensor

from .errors import InputDataError
from .io.csv_table import read_table
from .model.path_input import as_path
from .model.scalar_input import check_int
from .model.tensor_input import as_real_tensor
from .solvers.result import BoundResult

__all__ = ["plot_feasible_set", "feasible_set_figure", "plot_item_maps", "plot_pdsm_trajectories", "plot_assertions",
           "plot_query_curves", "MARKER_STYLES"]

ITEM_LETTERS = ("B", "S", "T", "N")
LANE_LETTERS = ("L", "C", "R")
#: The most steps :func:`read_item_maps` reads without a ``horizon`` (one text cell per step and lane is drawn).
MAX_MAP_STEPS = 1000


# ---------------------------------------------------------------------- argument checks
def _where(function: str, name: str) -> str:
    return f"{function}: {name}"


def _text(value: object, function: str, name: str) -> str:
    if not isinstance(value, str):
        raise InputDataError(f"{_where(function, name)}: expected a string, got {type(value).__name__}")
    return value


def _names(value: object, function: str, name: str, count: int | None = None) -> list[str]:
    """A sequence of strings (``count`` of them when given); a bare string is not one."""
    ok = isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value)
    if not ok or (count is not None and len(value) != count):  # type: ignore[arg-type]
        what = f"{count} strings" if count is not None else "a list of strings"
        raise InputDataError(f"{_where(function, name)}: expected {what}, got {value!r}")
    return list(value)  # type: ignore[arg-type]


def _mapping(value: object, function: str, name: str, *, empty: bool = False) -> Mapping:
    if not isinstance(value, MappingABC) or not all(isinstance(k, str) for k in value):
        raise InputDataError(f"{_where(function, name)}: expected a mapping from names (strings), got "
                             f"{type(value).__name__}")
    if not value and not empty:
        raise InputDataError(f"{_where(function, name)}: expected at least one entry, got none")
    return value


def _finite(values: object, function: str, name: str, shape: tuple[int, ...] | None = None) -> Tensor:
    """Finite numbers as a float64 CPU tensor (of ``shape`` when given; ``-1`` is any length)."""
    t = as_real_tensor(values, _where(function, name))
    if not bool(torch.isfinite(t).all()):
        raise InputDataError(f"{_where(function, name)}: expected finite real numbers")
    t = t.detach().to("cpu", torch.float64)
    if shape is not None and (t.dim() != len(shape) or any(w not in (-1, n) for n, w in zip(t.shape, shape))):
        want = "(" + ", ".join("n" if w == -1 else str(w) for w in shape) + ("," if len(shape) == 1 else "") + ")"
        raise InputDataError(f"{_where(function, name)}: expected shape {want}, got {tuple(t.shape)}")
    return t


def _limits(limits: object, function: str) -> tuple[list[float], list[float]]:
    """``(lower, upper)``, three finite numbers each, ``lower < upper``."""
    if not (isinstance(limits, (list, tuple)) and len(limits) == 2):
        raise InputDataError(f"{function}: limits: expected (lower, upper), three numbers each, got {limits!r}")
    lower, upper = (_finite(v, function, f"limits[{i}]", (3,)) for i, v in enumerate(limits))
    if not bool((lower < upper).all()):
        raise InputDataError(f"{function}: limits: expected lower < upper on every axis, got {lower.tolist()} and "
                             f"{upper.tolist()}")
    return lower.tolist(), upper.tolist()


def _bound_result(value: object, function: str, name: str) -> BoundResult:
    if not isinstance(value, BoundResult):
        raise InputDataError(f"{_where(function, name)}: expected a BoundResult, got {type(value).__name__}")
    if value.value.numel() != 1:
        raise InputDataError(f"{_where(function, name)}: expected the result of a single audit, got a batch of "
                             f"shape {tuple(value.value.shape)}")
    return value


def _pyplot():
    try:
        import matplotlib
    except ImportError:  # pragma: no cover - exercised only without the plots extra
        raise InputDataError("figures need matplotlib: pip install 'robrel_torch[plots]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _item_grids(maps: object) -> dict[str, Tensor]:
    """``{environment: (H, 3)}`` integer grids with items in ``0..3`` (B, S, T, N), at least one step each."""
    fn = "plot_item_maps"
    grids = {}
    for name, grid in _mapping(maps, fn, "maps").items():
        g = _finite(grid, fn, f"maps[{name!r}]", (-1, 3))
        if g.shape[0] == 0 or not bool(((g == g.round()) & (g >= 0) & (g <= 3)).all()):
            raise InputDataError(f"{fn}: maps[{name!r}]: expected at least one step of items 0..3 (B, S, T, N)")
        grids[name] = g.to(torch.int64)
    return grids


def _start_lanes(starts: object) -> dict[str, int]:
    """``{environment: lane}``, lanes ``0..2`` (L, C, R); ``None`` is none."""
    if starts is None:
        return {}
    return {n: check_int(lane, f"plot_item_maps: starts[{n!r}]", low=0, high=2)
            for n, lane in _mapping(starts, "plot_item_maps", "starts", empty=True).items()}


def _bands(bands: object, lines: Mapping[str, list[float]]) -> dict[str, tuple[list[float], list[float]]]:
    """``{strategy: (low, high)}`` for strategies of ``lines``, two equally long sequences each; ``None`` is none."""
    fn = "plot_query_curves"
    if bands is None:
        return {}
    out = {}
    for name, band in _mapping(bands, fn, "bands", empty=True).items():
        if name not in lines:
            raise InputDataError(f"{fn}: bands[{name!r}]: no such curve (curves: {', '.join(lines)})")
        if not (isinstance(band, (list, tuple)) and len(band) == 2):
            raise InputDataError(f"{fn}: bands[{name!r}]: expected (low, high), got {type(band).__name__}")
        lo, hi = (_finite(v, fn, f"bands[{name!r}][{i}]", (-1,)).tolist() for i, v in enumerate(band))
        if len(lo) != len(hi):
            raise InputDataError(f"{fn}: bands[{name!r}]: low has {len(lo)} values and high {len(hi)}")
        out[name] = (lo, hi)
    return out


#: How :func:`plot_feasible_set` marks a reward: colour, marker, size.  Markers are drawn above the point
#: cloud, in this order; ``robust`` last, on top, a large black star edged in white.
MARKER_STYLES = {"r*": ("red", "o", 70), "r_hat_m": ("blue", "v", 70), "r_hat_M": ("green", "^", 70),
                 "robust": ("black", "*", 260)}


def plot_feasible_set(feasible: Tensor, markers: Mapping[str, Tensor], path: str | Path, *,
                      axis_names: Sequence[str] = ("B", "S", "T"), title: str = "feasible set",
                      max_points: int = 20000,
                      limits: tuple[Sequence[float], Sequence[float]] = ((0, 0, 0), (1, 1, 1))) -> Path:
    """3-D scatter of feasible points ``(F, 3)`` with labelled marker rewards ``(3,)`` in the box ``limits``
    (lower, upper); returns the PNG path.

    The markers (:data:`MARKER_STYLES`) are drawn on top of the cloud, the robust reward last, so a
    reward inside the feasible set stays visible.
    """
    out = as_path(path, "plot_feasible_set: path")
    plt = _pyplot()
    fig, _ = feasible_set_figure(feasible, markers, axis_names=axis_names, title=title, max_points=max_points,
                                 limits=limits)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def feasible_set_figure(feasible: Tensor, markers: Mapping[str, Tensor], *, axis_names: Sequence[str] = ("B", "S", "T"),
                        title: str = "feasible set", max_points: int = 20000,
                        limits: tuple[Sequence[float], Sequence[float]] = ((0, 0, 0), (1, 1, 1))):
    """The figure of :func:`plot_feasible_set`: ``(figure, 3-D axes)`` (the caller closes it)."""
    fn = "plot_feasible_set"
    pts = _finite(feasible, fn, "feasible", (-1, 3))
    points = {n: _finite(v, fn, f"markers[{n!r}]").reshape(-1) for n, v in _mapping(markers, fn, "markers",
                                                                                     empty=True).items()}
    for n, th in points.items():
        if th.numel() != 3:
            raise InputDataError(f"{fn}: markers[{n!r}]: expected 3 reward parameters, got {th.numel()}")
    axis_names = _names(axis_names, fn, "axis_names", 3)
    title = _text(title, fn, "title")
    max_points = check_int(max_points, f"{fn}: max_points")
    (x0, y0, z0), (x1, y1, z1) = _limits(limits, fn)
    plt = _pyplot()
    if pts.shape[0] > max_points:
        idx = torch.randperm(pts.shape[0], generator=torch.Generator().manual_seed(0))[:max_points]
        pts = pts[idx]
    fig = plt.figure(figsize=(6, 5))
    # computed_zorder=False: draw in zorder (cloud, then markers) instead of by depth, which buries a
    # marker inside the cloud
    ax = fig.add_subplot(projection="3d", computed_zorder=False)
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=6, alpha=0.25, color="orange", label="feasible set",
               depthshade=False, zorder=1)
    order = sorted(points, key=lambda n: n == "robust")  # the robust reward last, on top
    for z, name in enumerate(order, start=3):
        color, marker, size = MARKER_STYLES.get(name, (None, "D", 70))
        th = points[name]
        ax.scatter([th[0]], [th[1]], [th[2]], s=size, color=color, marker=marker, label=name, depthshade=False,
                   edgecolors="white", linewidths=1.0, zorder=z)
    ax.set_xlabel(axis_names[0]); ax.set_ylabel(axis_names[1]); ax.set_zlabel(axis_names[2])
    ax.set_xlim(x0, x1); ax.set_ylim(y0, y1); ax.set_zlim(z0, z1)
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig, ax


def plot_item_maps(maps: Mapping[str, Tensor], path: str | Path, *, starts: Mapping[str, int] | None = None) -> Path:
    """One panel per environment: items ``(H, 3)`` (step x lane, values 0..3 = B, S, T, N); ``starts`` marks the start lane."""
    out = as_path(path, "plot_item_maps: path")
    grids = _item_grids(maps)
    starts = _start_lanes(starts)
    plt = _pyplot()
    names = list(grids)
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.4), squeeze=False)
    palette = ["#d62728", "#1f77b4", "#2ca02c", "#f0f0f0"]
    from matplotlib.colors import ListedColormap

    for ax, name in zip(axes[0], names):
        grid = grids[name]
        H = grid.shape[0]
        ax.imshow(grid.flip(0).numpy(), cmap=ListedColormap(palette), vmin=0, vmax=3, aspect="auto")
        for h in range(H):
            for lane in range(3):
                ax.text(lane, H - 1 - h, ITEM_LETTERS[int(grid[h, lane])], ha="center", va="center", fontsize=11)
        if starts and name in starts:
            ax.add_patch(plt.Rectangle((starts[name] - 0.5, H - 1.5), 1, 1, fill=False, lw=2.5, color="k"))
        ax.set_xticks(range(3), LANE_LETTERS)
        ax.set_yticks(range(H), [str(H - 1 - h) for h in range(H)])
        ax.set_ylabel("step")
        ax.set_title(name)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_pdsm_trajectories(lo: BoundResult, hi: BoundResult, path: str | Path, *,
                           names: Sequence[str] | None = None) -> Path:
    """Iterates ``theta_k`` and objective over iterations for both bounds (2 x 2 panels)."""
    fn = "plot_pdsm_trajectories"
    lo, hi = _bound_result(lo, fn, "lo"), _bound_result(hi, fn, "hi")
    out = as_path(path, f"{fn}: path")
    if names is not None:
        names = _names(names, fn, "names")
    if lo.history is None or hi.history is None:
        raise InputDataError("plot_pdsm_trajectories: the results carry no history (LP results)")
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex="col")
    for col, (res, label) in enumerate(((lo, "m"), (hi, "M"))):
        h = res.history
        th = h.theta.reshape(h.theta.shape[0], -1)
        k = th.shape[1]
        for j in range(min(k, 10)):
            axes[0, col].plot(h.iteration, th[:, j], label=(names[j] if names and j < len(names) else f"theta[{j}]"))
        axes[0, col].set_title(f"iterates r_hat_{label},k ({res.method}, {res.iterations} iterations)")
        axes[0, col].legend(fontsize=8)
        axes[1, col].plot(h.iteration, h.objective, color="k")
        axes[1, col].axhline(float(res.value), color="tab:red", ls="--", label=f"returned {label}_hat = {float(res.value):.4f}")
        axes[1, col].set_xlabel("iteration")
        axes[1, col].set_ylabel("objective ΔJ")
        axes[1, col].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_assertions(selection, path: str | Path, *, title: str = "model selection",
                    xlabel: str = "J^pi1 - J^pi2") -> Path:
    """One row per assertion of a :class:`~robrel_torch.auditing.model_selection.ModelSelection`: the interval
    ``[m, M]``, the robust estimate, the uninformativeness as text; an empty feasible set is marked ``empty``."""
    from .auditing.model_selection import ModelSelection

    fn = "plot_assertions"
    if not isinstance(selection, ModelSelection):
        raise InputDataError(f"{fn}: selection: expected a ModelSelection (compare_assertions' result), got "
                             f"{type(selection).__name__}")
    out = as_path(path, f"{fn}: path")
    title, xlabel = _text(title, fn, "title"), _text(xlabel, fn, "xlabel")
    plt = _pyplot()
    rows = list(selection.rows)
    fig, ax = plt.subplots(figsize=(7.5, 0.45 * len(rows) + 1.4))
    for y, r in enumerate(reversed(rows)):
        if r.feasible and r.error is None:
            ax.plot([r.m, r.M], [y, y], color="tab:blue", lw=5, solid_capstyle="butt")
            ax.plot([r.x_robust], [y], "o", color="k", ms=5)
            ax.annotate(f"I = {r.uninformativeness:.3g}", (r.M, y), xytext=(6, -3), textcoords="offset points",
                        fontsize=8)
        else:
            ax.annotate("empty" if not r.feasible else "failed", (0.5, y), xycoords=("axes fraction", "data"),
                        color="tab:red", ha="center", va="center", fontsize=9)
    ax.set_yticks(range(len(rows)), [r.name for r in reversed(rows)])
    ax.set_xlabel(xlabel)
    ax.set_title(title, fontsize=10)
    ax.margins(x=0.15)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_query_curves(curves: Mapping[str, Sequence[float]], path: str | Path, *,
                      title: str = "uninformativeness after each query",
                      bands: Mapping[str, tuple[Sequence[float], Sequence[float]]] | None = None,
                      ylabel: str = "uninformativeness (M - m) / 2") -> Path:
    """The uninformativeness ``I`` after ``0, 1, 2, ...`` answered queries, one line per strategy (``bands``:
    optional ``(low, high)`` per strategy, drawn shaded, e.g. the spread over random seeds)."""
    fn = "plot_query_curves"
    out = as_path(path, f"{fn}: path")
    lines = {n: _finite(ys, fn, f"curves[{n!r}]", (-1,)).tolist() for n, ys in _mapping(curves, fn, "curves").items()}
    shades = _bands(bands, lines)
    title, ylabel = _text(title, fn, "title"), _text(ylabel, fn, "ylabel")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, ys in lines.items():
        line, = ax.plot(range(len(ys)), ys, marker="o", ms=3, label=name)
        if name in shades:
            lo, hi = shades[name]
            ax.fill_between(range(len(lo)), lo, hi, color=line.get_color(), alpha=0.15)
    ax.set_xlabel("queries answered")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def read_item_maps(path: str | Path, *, horizon: int | None = None) -> dict[str, Tensor]:
    """``maps.csv`` (columns ``environment, step, lane, item``; the road bundle's extra file) -> ``{env: (H, 3)}``.

    Each row gives the item (``0..3`` = B, S, T, N) at one step and lane (``0..2`` = L, C, R); a cell no row gives
    is ``N`` (no item), and a map has ``H`` = its last step + 1 steps.  Steps are ``0..horizon - 1`` (at most
    :data:`MAX_MAP_STEPS` without a ``horizon``); a cell given twice, an empty file, or a cell that is not an
    integer in its range is an :class:`~robrel_torch.errors.InputDataError` naming the file, row and column.
    """
    where = as_path(path, "read_item_maps: path")
    steps = MAX_MAP_STEPS if horizon is None else check_int(horizon, "read_item_maps: horizon")
    table = read_table(where, str(where), ("environment", "step", "lane", "item"))
    if not len(table):
        raise InputDataError(f"{where}: no rows; expected one row per environment, step and lane")
    cells: dict[str, dict[tuple[int, int], tuple[int, int]]] = {}
    for row, c in table.rows:
        env = table.text(row, c, "environment")
        key = (table.integer(row, c, "step", upper=steps, what="step"),
               table.integer(row, c, "lane", upper=3, what="lane"))
        item = table.integer(row, c, "item", upper=4, what="item")
        if key in cells.setdefault(env, {}):
            raise table.error(row, None, f"environment {env!r}, step {key[0]}, lane {key[1]} is given twice "
                                         f"(first at row {cells[env][key][0]})")
        cells[env][key] = (row, item)
    out = {}
    for env, given in cells.items():
        grid = torch.full((max(s for s, _ in given) + 1, 3), 3, dtype=torch.int64)
        for (step, lane), (_, item) in given.items():
            grid[step, lane] = item
        out[env] = grid
    return out


def bundle_item_maps(root: str | Path, horizon: int) -> dict[str, Tensor] | None:
    """The item maps of the bundle at ``root`` (its extra ``maps.csv``, :func:`read_item_maps` with the bundle's
    ``horizon``); ``None`` when it has none."""
    path = Path(root) / "maps.csv"
    return read_item_maps(path, horizon=horizon) if path.is_file() else None


def bundle_figures(bundle, out: str | Path, *, audit: str | None = None, method: str = "auto", config=None,
                   grid_step: float = 0.02, threads: int | None = None) -> list[Path]:
    """Write the figures of one audit of a read bundle into ``out``; returns the PNG paths.

    The bounds come from :func:`~robrel_torch.solvers.table.solve_bounds` with ``method`` and
    ``config`` (a config names its method under ``"auto"``).  ``pdsm_trajectories.png`` (the
    iterates; PDSM only, the other solvers record none), ``feasible_set.png`` (3-parameter feature
    rewards only: grid points, the first reward model as ``r*``, the solver's ``r_hat_m``,
    ``r_hat_M`` and the robust reward) and ``maps.png`` (when the bundle has ``maps.csv``; start
    lanes read with the road encoding ``state = 4 * lane + item``).  ``threads``: intra-op threads of
    the solve and the grid (default: chosen by size, :func:`~robrel_torch.auditing.threads.choose_threads`).
    """
    from .auditing.threads import choose_threads, intra_op_threads

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    name = audit or next(iter(bundle.audits))
    if name not in bundle.audits:
        raise InputDataError(f"--audit {name}: no such audit (audits: {', '.join(bundle.audits)})")
    fs = bundle.audits[name]
    if isinstance(fs, Exception):
        raise InputDataError(f"audit {name}: {fs}")
    with intra_op_threads(choose_threads(fs, threads)):
        return _audit_figures(bundle, fs, out, method, config, grid_step)


def _audit_figures(bundle, fs, out: Path, method: str, config, grid_step: float) -> list[Path]:
    """The figures of :func:`bundle_figures` for the audit ``fs``."""
    from .auditing.discretization import grid_bounds
    from .solvers.table import solve_bounds

    c = bundle.d1 - bundle.d2
    if bundle.application == "reward":
        return _reward_figures(bundle, fs, out, method, config, grid_step)
    maps = bundle_item_maps(bundle.path, fs.space.shape[0])  # read before solving
    lo, hi = solve_bounds(fs, c, method=method, config=config)
    written = []
    if lo.history is not None and hi.history is not None:
        written.append(plot_pdsm_trajectories(lo, hi, out / "pdsm_trajectories.png"))
    if fs.space.dim == 3 and fs.space.features is not None:
        grid = grid_bounds(fs, c, step=grid_step, keep_points=True)
        markers = {}
        if bundle.reward_models:
            markers["r*"] = bundle.reward_models[0][1]
        markers.update({"r_hat_m": lo.theta, "r_hat_M": hi.theta, "robust": (lo.theta + hi.theta) / 2})
        written.append(plot_feasible_set(grid.feasible, markers, out / "feasible_set.png",
                                         title=f"feasible set (grid step {grid_step}), m={float(lo.value):.3f}, "
                                               f"M={float(hi.value):.3f}"))
    if maps is not None:
        starts = {n: int(bundle.environments[n].initial.argmax()) // 4 for n in maps if n in bundle.environments}
        starts = {n: lane for n, lane in starts.items() if lane < 3}  # the road's encoding: state = 4 * lane + item
        written.append(plot_item_maps(maps, out / "maps.png", starts=starts))
    return written


def _reward_figures(bundle, fs, out: Path, method: str, config, grid_step: float) -> list[Path]:
    """``[application] kind = "reward"``: ``feasible_set.png`` (3-parameter feature rewards) with the Chebyshev
    centre and the first reward model."""
    from .auditing.discretization import grid_bounds
    from .auditing.reward_deployment import deploy_reward

    if not (fs.space.dim == 3 and fs.space.features is not None):
        return []
    dep = deploy_reward(fs, method=method, config=config)
    grid = grid_bounds(fs, bundle.c, step=grid_step, keep_points=True)
    markers = {"r*": bundle.reward_models[0][1]} if bundle.reward_models else {}
    markers["robust"] = dep.center
    where = "inside" if bool(dep.center_in_feasible_set) else "outside"
    title = (f"feasible set (grid step {grid_step}); L_inf centre ({where}), radius {float(dep.radius):.3f}")
    limits = (fs.space.lower.tolist(), fs.space.upper.tolist())
    return [plot_feasible_set(grid.feasible, markers, out / "feasible_set.png", title=title, limits=limits,
                              axis_names=("theta_0", "theta_1", "theta_2"))]
