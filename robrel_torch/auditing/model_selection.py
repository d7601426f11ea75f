"""Model selection (the paper's appendix E.1): the same data audited under several assertions.

A feedback is a pair ``(Q_f, A_f)``: the observed quantity (a demonstration's occupancy, two
trajectories, two policies) and the assertion that ties it to the target reward (the expert is
optimal, ``t``-suboptimal; the preferred trajectory is better, better by a margin, ...).  The
assertion is a modelling choice; a more restrictive one gives a smaller feasible set, hence a
smaller uninformativeness, at the price of a larger (unknown) misspecification error, and an
assertion the data contradicts gives an empty feasible set.  :func:`compare_assertions` shows
what each choice buys: ``m``, ``M``, the uninformativeness ``(M - m) / 2`` and whether the set is
feasible (its Slater slack), one row per assertion.

The extension point is :class:`Assertion`: a name and a function that builds the feasible set
from the data.  The data is the feedback *as recorded*, a
:class:`~robrel_torch.model.feasible_set.FeasibleSet` holding every observed quantity (occupancies,
trajectories, thresholds as written); an assertion returns the feasible set it asserts.  The ones
here set thresholds: :func:`optimal_expert`, :func:`suboptimal_expert`, :func:`hard_comparisons`,
:func:`comparisons_with_margin`, :func:`relaxed_comparisons`, :func:`btl_comparisons` (every hard
label a Bradley-Terry label of probability at least ``q``), and :func:`as_recorded`; they compose
with :meth:`Assertion.then`.  Rows recorded as Bradley-Terry bands (a preference probability) keep
their own thresholds under every assertion.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import torch
from torch import Tensor

from ..errors import InputDataError, RobrelError
from ..model.btl import BTL_SIDES, btl_offset
from ..model.feasible_set import FeasibleSet, require_feasible_set
from ..model.tensor_input import is_real
from ..model.scalar_input import check_choice, check_real
from ..solvers.shared import check_objective
from ..solvers.table import METHODS, SolverConfig, check_config, choose_method
from .feasibility import EMPTY_SLACK, slater_slacks
from .pipeline import audit_objective

__all__ = ["Assertion", "AssertionRow", "ModelSelection", "as_recorded", "optimal_expert", "suboptimal_expert",
           "hard_comparisons", "comparisons_with_margin", "relaxed_comparisons", "btl_comparisons", "default_assertions",
           "compare_assertions"]


#: The label endings of a BTL band's two rows (model/btl.py ``band_labels``).
BTL_SUFFIXES = tuple(f"(BTL {side})" for side in BTL_SIDES)


@dataclass(frozen=True)
class Assertion:
    """A named modelling assertion: ``build(data) -> FeasibleSet`` (``data``: the feedback as recorded)."""

    name: str
    build: Callable[[FeasibleSet], FeasibleSet]

    def then(self, other: "Assertion") -> "Assertion":
        """Both assertions (``other`` applied after this one), named ``"self; other"``."""
        first, second = self.build, other.build
        return Assertion(f"{self.name}; {other.name}", lambda data: second(first(data)))


def _set_thresholds(data: FeasibleSet, *, demonstrations: float | None = None,
                    comparisons: float | None = None) -> FeasibleSet:
    """``data`` with every demonstration threshold and/or every hard (trajectory and policy) comparison threshold
    set; the two rows of a Bradley-Terry band (labels ``... (BTL lower)`` / ``(BTL upper)``) keep theirs."""
    if data.batch_shape != ():
        raise InputDataError("assertions take a single feasible set (the recorded feedback of one audit)")
    t = data.tensors
    if demonstrations is not None:
        t = replace(t, demo_t=torch.full_like(t.demo_t, float(demonstrations)))
    if comparisons is not None:
        value = float(comparisons)
        mD, mT, mP, _ = data.counts
        band = torch.tensor([str(label).endswith(BTL_SUFFIXES) for label in data.labels], dtype=torch.bool,
                            device=t.tc_t.device)
        tc_band, pc_band = band[mD:mD + mT], band[mD + mT:mD + mT + mP]
        t = replace(t, tc_t=torch.where(tc_band, t.tc_t, torch.full_like(t.tc_t, value)),
                    pc_t=torch.where(pc_band, t.pc_t, torch.full_like(t.pc_t, value)))
    return FeasibleSet.from_tensors(data.space, t, data.labels)


def as_recorded() -> Assertion:
    """The thresholds as recorded in the data (the bundle's ``t`` values)."""
    return Assertion("as recorded", lambda data: data)


def optimal_expert() -> Assertion:
    """Every demonstration is optimal: ``t = 0`` (the optimal expert never holds strictly: no Slater point)."""
    return Assertion("optimal expert", lambda data: _set_thresholds(data, demonstrations=0.0))


def suboptimal_expert(t: float) -> Assertion:
    """Every demonstration is ``t``-suboptimal: ``J*(r) - J^E(r) <= t``."""
    t = _non_negative(t, "suboptimal_expert: t")
    return Assertion(f"{t:g}-suboptimal expert", lambda data: _set_thresholds(data, demonstrations=t))


def hard_comparisons() -> Assertion:
    """Every comparison is a hard preference: the preferred return is at least the rejected one (``t = 0``)."""
    return Assertion("hard comparisons", lambda data: _set_thresholds(data, comparisons=0.0))


def comparisons_with_margin(margin: float) -> Assertion:
    """Every preferred return exceeds the rejected one by ``margin``: ``t = -margin``."""
    margin = _non_negative(margin, "comparisons_with_margin: margin")
    return Assertion(f"comparisons with margin {margin:g}", lambda data: _set_thresholds(data, comparisons=-margin))


def relaxed_comparisons(slack: float) -> Assertion:
    """Every preferred return is at least the rejected one minus ``slack``: ``t = slack`` (a noisy labeller)."""
    slack = _non_negative(slack, "relaxed_comparisons: slack")
    return Assertion(f"comparisons relaxed by {slack:g}", lambda data: _set_thresholds(data, comparisons=slack))


def btl_comparisons(probability: float = 0.75, temperature: float = 1.0) -> Assertion:
    """Every hard comparison is a Bradley-Terry label given with probability at least ``probability``:
    ``P(preferred > rejected) = sigmoid((G(preferred) - G(rejected)) / beta) >= q`` holds exactly when
    ``G(preferred) - G(rejected) >= beta * logit(q)``, a margin of ``beta logit(q)`` (``beta`` the temperature).
    Rows that already are BTL bands keep their own thresholds."""
    if not (is_real(probability) and 0.5 < probability < 1):
        raise InputDataError(f"btl_comparisons: probability must be in (0.5, 1), got {probability!r}")
    q = float(probability)
    check_real(temperature, "btl_comparisons: temperature")
    margin = float(btl_offset(torch.tensor([q], dtype=torch.float64), temperature)[0])
    return Assertion(f"BTL comparisons, P >= {q:.12g}", lambda data: _set_thresholds(data, comparisons=-margin))


def _non_negative(x: float, name: str) -> float:
    if not is_real(x):
        raise InputDataError(f"{name}: expected a number, got {x!r}")
    v = float(x)
    if not (math.isfinite(v) and v >= 0):
        raise InputDataError(f"{name}: expected a finite number >= 0, got {x!r}")
    return v


def default_assertions(data: FeasibleSet, *, suboptimal: Sequence[float] | None = None,
                       margins: Sequence[float] | None = None,
                       relaxations: Sequence[float] | None = None,
                       btl: Sequence[float] | None = None) -> list[Assertion]:
    """As recorded; with demonstrations, optimal and ``t``-suboptimal experts (default ``t`` = 0.1, 0.2, 0.4 of
    the return range ``H * (upper - lower)``); with comparisons, hard ones, with a margin (default 0.05 of the
    range), relaxed (default 0.1 of the range) and as Bradley-Terry labels of probability at least ``btl``
    (default 0.75, temperature 1)."""
    require_feasible_set(data, "default_assertions")
    for name, values in (("suboptimal", suboptimal), ("margins", margins), ("relaxations", relaxations),
                         ("btl", btl)):
        if values is not None and not isinstance(values, (list, tuple)):
            raise InputDataError(f"default_assertions: {name} must be a list of numbers, got {type(values).__name__}")
    scale = float(data.space.shape[0] * (data.space.upper - data.space.lower).max())
    out = [as_recorded()]
    if data.n_demonstrations:
        out.append(optimal_expert())
        out += [suboptimal_expert(t) for t in (suboptimal if suboptimal is not None else
                                               (0.1 * scale, 0.2 * scale, 0.4 * scale))]
    if data.n_trajectory_comparisons + data.n_policy_comparisons:
        out.append(hard_comparisons())
        out += [comparisons_with_margin(x) for x in (margins if margins is not None else (0.05 * scale,))]
        out += [relaxed_comparisons(x) for x in (relaxations if relaxations is not None else (0.1 * scale,))]
        out += [btl_comparisons(q) for q in (btl if btl is not None else (0.75,))]
    return out


@dataclass(frozen=True)
class AssertionRow:
    """One assertion's audit (plain floats; ``m``, ``M``, ``x_robust``, ``uninformativeness`` are NaN when the
    set is empty or the solve failed).

    Attributes:
        name: the assertion's name.
        feasible: its feasible set is non-empty (Slater slack ``>= EMPTY_SLACK``).
        slater_slack: the largest margin with which some reward satisfies every constraint
            (``< 0``: empty; ``~ 0``: feasible but not strictly).
        n_constraints: constraints of its feasible set.
        error: the message of a failed solve, else ``None``.
    """

    name: str
    feasible: bool
    slater_slack: float
    m: float
    M: float
    x_robust: float
    uninformativeness: float
    n_constraints: int
    error: str | None = None


@dataclass(frozen=True)
class ModelSelection:
    """The table of :func:`compare_assertions`: one :class:`AssertionRow` per assertion, in order."""

    rows: tuple[AssertionRow, ...]
    method: str
    seconds: float

    def table(self) -> str:
        """A readable table (one line per assertion)."""
        w = max(len("assertion"), *(len(r.name) for r in self.rows))
        out = [f"{'assertion':<{w}}  {'feasible':>8}  {'slack':>9}  {'m':>10}  {'M':>10}  {'uninformativeness':>17}"]
        for r in self.rows:
            if r.feasible and r.error is None:
                vals = f"{r.m:>10.4g}  {r.M:>10.4g}  {r.uninformativeness:>17.4g}"
            else:
                vals = f"{'-':>10}  {'-':>10}  {'-':>17}" + (f"  ({r.error})" if r.error else "")
            out.append(f"{r.name:<{w}}  {'yes' if r.feasible else 'EMPTY':>8}  {r.slater_slack:>9.3g}  {vals}")
        return "\n".join(out)


def compare_assertions(
    data: FeasibleSet,
    c: Tensor,
    assertions: Sequence[Assertion],
    *,
    method: str = "auto",
    config: SolverConfig | None = None,
    device: torch.device | str | None = None,
) -> ModelSelection:
    """Audit ``<c, r>`` (``c = d^pi1 - d^pi2`` or ``d^omega1 - d^omega2``, ``(H, S, A)``) under each assertion.

    Every assertion's feasible set gets its Slater slack (one exact LP each: the feasibility column);
    the non-empty ones are solved in stacked batches, one per distinct set of demonstrations (a batch
    shares them), by the one audit pipeline.  ``method="auto"`` is chosen once, for the largest set.
    A failing solve becomes the row's ``error``; the others are kept.

    Raises:
        InputDataError: no assertion, two with the same name, or a malformed ``c``.
    """
    require_feasible_set(data, "compare_assertions")
    if not isinstance(assertions, (list, tuple)) or not all(isinstance(a, Assertion) for a in assertions):
        raise InputDataError("compare_assertions: assertions must be a list of Assertion (as_recorded(), "
                             "suboptimal_expert(t), ..., or default_assertions(data))")
    check_choice(method, "method", METHODS)
    check_config(config)
    if not assertions:
        raise InputDataError("compare_assertions: give at least one assertion")
    names = [a.name for a in assertions]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise InputDataError(f"compare_assertions: two assertions are named {dup!r}")
    data = data if device is None else data.to(device)
    c = check_objective(data, c)
    t0 = time.perf_counter()
    sets = [a.build(data) for a in assertions]
    slacks = [float(slater_slacks(fs)[0]) + 0.0 for fs in sets]  # + 0.0: no "-0" in the table
    feasible = [xi >= EMPTY_SLACK for xi in slacks]
    live = [i for i, ok in enumerate(feasible) if ok]
    run = method if method != "auto" else choose_method(max((sets[i] for i in live), key=lambda fs: fs.n_constraints,
                                                            default=data), config)
    solved: dict[int, tuple[float, float] | str] = {}
    for group in _groups(sets, live):
        solved.update(_solve_group(sets, group, c, run, config))
    rows = tuple(_row(a.name, sets[i], slacks[i], feasible[i], solved.get(i)) for i, a in enumerate(assertions))
    return ModelSelection(rows=rows, method=run, seconds=time.perf_counter() - t0)


def _groups(sets: Sequence[FeasibleSet], live: Sequence[int]) -> list[list[int]]:
    """The live sets' indices grouped by equal demonstrations (what :meth:`FeasibleSet.stack` requires)."""
    groups: list[list[int]] = []
    for i in live:
        for g in groups:
            if sets[g[0]].tensors.same_shared(sets[i].tensors):
                g.append(i)
                break
        else:
            groups.append([i])
    return groups


def _solve_group(sets: Sequence[FeasibleSet], group: list[int], c: Tensor, method: str,
                 config: SolverConfig | None) -> dict[int, tuple[float, float] | str]:
    """``{index: (m, M)}`` of one stacked group, or ``{index: error message}``; a failed batch is solved one by one."""
    try:
        report = audit_objective(FeasibleSet.stack([sets[i] for i in group]), c, method=method, config=config,
                                 feasibility="skip")
    except RobrelError as exc:
        if len(group) == 1:
            return {group[0]: str(exc)}
        out: dict[int, tuple[float, float] | str] = {}
        for i in group:
            out.update(_solve_group(sets, [i], c, method, config))
        return out
    m, M = report.m.reshape(-1).tolist(), report.M.reshape(-1).tolist()
    return {i: (m[j], M[j]) for j, i in enumerate(group)}


def _row(name: str, fs: FeasibleSet, slack: float, feasible: bool, solved) -> AssertionRow:
    nan = math.nan
    if isinstance(solved, tuple):
        m, M = solved
        return AssertionRow(name, feasible, slack, m, M, (M + m) / 2, (M - m) / 2, fs.n_constraints)
    return AssertionRow(name, feasible, slack, nan, nan, nan, nan, fs.n_constraints,
                        solved if isinstance(solved, str) else None)

