"""Which solver ``robrel audit`` / ``robrel plot`` run, and with which config.

The method: ``--method``, else the ``--settings`` file's ``method``, else the manifest's
``[solver] method``, else ``"auto"``: :func:`robrel_torch.solvers.table.choose_method` on the
bundle's largest audit.  The options (``iterations``, ``step_size``, ``radius``, ``time_limit``):
the manifest's, overridden by the settings file's, overridden by the command line's.  They map to
the config of the method that runs (:data:`METHOD_OPTIONS`); an option that method does not take
is an :class:`~robrel_torch.errors.InputDataError` naming where it was given (exit 2).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Mapping, Sequence

from ..errors import InputDataError
from ..model.scalar_input import is_choice

__all__ = ["METHODS", "METHOD_OPTIONS", "DEFAULT_CHUNK", "SolverPlan", "Option", "option_layer", "plan_solver",
           "make_config", "command_plan"]

#: ``--method`` values (the same as :data:`robrel_torch.solvers.table.METHODS`; kept here so that
#: building the parser does not import torch).
METHODS = ("auto", "lp", "pdsm", "pdhg", "cutting-plane")
#: The ``[solver]`` options each method takes.
METHOD_OPTIONS: Mapping[str, tuple[str, ...]] = {
    "lp": ("time_limit",),
    "pdsm": ("iterations", "step_size", "radius"),
    "pdhg": ("iterations", "time_limit"),
    "cutting-plane": ("time_limit",),
}
#: Audits per batched first-order solve (``--chunk-size``); a chunk is journaled and resumed as a whole.
DEFAULT_CHUNK = 64


@dataclass(frozen=True)
class Option:
    """A ``[solver]`` value and where it was given (``bundle.toml: solver.iterations``, ``--iterations``)."""

    value: Any
    source: str


@dataclass(frozen=True)
class SolverPlan:
    """The solver a command runs.

    Attributes:
        requested: the method asked for (``"auto"`` or a name).
        method: the method that runs (``"lp"``, ``"pdsm"`` or ``"pdhg"``).
        config: its config (``LPConfig``, ``PDSMConfig`` or ``PDHGConfig``).
        chunk_size: audits per batched solve, the unit of the journal (1 for the LP, which solves
            one audit at a time).
    """

    requested: str
    method: str
    config: Any
    chunk_size: int

    def settings(self) -> dict:
        """The journal's ``settings``: the method, every field of its config and (batched methods) the chunk size."""
        out: dict[str, Any] = {"method": self.method}
        for f in fields(self.config):
            v = getattr(self.config, f.name)
            out[f.name] = v if v is None or isinstance(v, (bool, int, float, str)) else str(v)
        if self.method != "lp":
            out["chunk_size"] = self.chunk_size
        return out


def option_layer(table: Mapping[str, Any], source) -> tuple[str | None, dict[str, Option]]:
    """``(method or None, {option: Option})`` of one ``[solver]`` table; ``source(key)`` names where a key was given."""
    options = {k: Option(v, source(k)) for k, v in table.items() if k != "method" and v is not None}
    return table.get("method"), options


def plan_solver(layers: Sequence[tuple[str | None, dict[str, Option]]], audits: Sequence,
                chunk_size: int | None = None) -> SolverPlan:
    """The :class:`SolverPlan` of option layers (lowest priority first) for a bundle's ``audits``
    (single feasible sets sharing the space and the demonstrations)."""
    requested = "auto"
    options: dict[str, Option] = {}
    for method, layer in layers:
        requested = method or requested
        options.update(layer)
    if not is_choice(requested, METHODS):
        raise InputDataError(f"method must be one of {METHODS}, got {requested!r}")
    method = requested if requested != "auto" else _auto(audits)
    config = make_config(method, options, chosen=requested == "auto")
    chunk = 1 if method == "lp" else (chunk_size or DEFAULT_CHUNK)
    return SolverPlan(requested, method, config, chunk)


def _auto(audits: Sequence) -> str:
    """``choose_method`` on the audit with the most trajectory comparisons (what a stacked batch pads to)."""
    from ..solvers.table import choose_method

    if not audits:
        return "lp"
    return choose_method(max(audits, key=lambda fs: fs.n_trajectory_comparisons))


def make_config(method: str, options: Mapping[str, Option], chosen: bool = False):
    """The config of ``method`` from ``options``; an option it does not take is an :class:`InputDataError`.

    ``chosen``: the method was chosen by ``"auto"`` (said in the error).
    """
    from ..solvers.lp import LPConfig
    from ..solvers.pdhg import PDHGConfig
    from ..solvers.pdsm import PDSMConfig

    takes = METHOD_OPTIONS[method]
    for name, opt in options.items():
        if name not in takes:
            how = f'method "{method}" (chosen by "auto" for this bundle)' if chosen else f'method "{method}"'
            others = [m for m, names in METHOD_OPTIONS.items() if name in names]
            raise InputDataError(f"{opt.source}: {how} takes no {name} (its options: {', '.join(takes)}); "
                                 f"{_and_list(others)} take{'s' if len(others) == 1 else ''} it")
    values = {name: opt.value for name, opt in options.items()}
    if method == "pdsm":
        return PDSMConfig.from_options(**values)
    if method == "cutting-plane":
        from ..solvers.cutting_plane import CuttingPlaneConfig

        return CuttingPlaneConfig(**values)
    return (PDHGConfig if method == "pdhg" else LPConfig)(**values)


def command_plan(bundle, settings: str | None, command_line: Mapping[str, Any],
                 chunk_size: int | None = None) -> SolverPlan:
    """The plan of a command: the manifest's ``[solver]``, then ``--settings TOML``, then ``command_line``
    (``{"method": ..., "iterations": ..., ...}``, ``None`` values ignored)."""
    from pathlib import Path

    from ..io.solver_table import read_solver_settings

    layers = [option_layer(bundle.solver, lambda k: f"bundle.toml: solver.{k}")]
    if settings is not None:
        layers.append(option_layer(read_solver_settings(Path(settings)), lambda k: f"{settings}: solver.{k}"))
    layers.append(option_layer(command_line, lambda k: "--" + k.replace("_", "-")))
    return plan_solver(layers, list(bundle.audits.values()), chunk_size)


def _and_list(names: list[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
