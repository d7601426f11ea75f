"""``preferences.csv`` -> the bundle's audits: one single :class:`FeasibleSet` per ``audit`` value.

Rows with an empty ``audit`` belong to every audit; without the column (or with every cell empty)
the bundle is one audit named ``default``.  Demonstrations, policy comparisons and linear feedback
belong to every audit.  Constraint labels: ``demonstration N``, ``preferences.csv row R``,
``policy comparison N``, ``linear feedback N``.

A row with a ``probability`` is a Bradley-Terry band
``|G(preferred) - G(rejected) - beta logit(probability)| <= tolerance`` (``beta`` the manifest's
``[feedback] temperature``): two constraints, ``preferences.csv row R (BTL lower)`` and
``(BTL upper)`` (:mod:`robrel_torch.model.btl`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import torch
from torch import Tensor

from ..model.btl import band_labels, btl_thresholds, warn_equalities
from ..model.feasible_set import FeasibleSet
from ..model.feedback import Demonstration, LinearFeedback, PolicyComparison, TrajectoryComparisons
from ..model.rewards import RewardSpace
from .bundle import DEFAULT_AUDIT, PREFERENCES, TRAJECTORIES
from .bundle_paths import fixed_file
from .csv_table import Table, read_table

__all__ = ["PREFERENCE_COLUMNS", "read_audits", "parse_preferences", "build_audits"]

#: The optional columns of ``preferences.csv`` (``preferred`` and ``rejected`` are required).
PREFERENCE_COLUMNS = ("t", "audit", "probability", "tolerance")


def read_audits(root: Path, space: RewardSpace, datasets: Mapping[str, tuple[Tensor, Tensor]],
                trajectory_index: Mapping[str, tuple[str, int]], has_trajectories: bool,
                demonstrations: tuple[Sequence[Demonstration], Sequence[str]],
                policy_comparisons: tuple[Sequence[PolicyComparison], Sequence[str]],
                preferences: bool = True, *, temperature: float = 1.0,
                linear_feedback: tuple[LinearFeedback | None, Sequence[str]] = (None, ())) -> dict[str, FeasibleSet]:
    """The audits of the bundle at ``root`` (``preferences=False``: ignore ``preferences.csv``).

    ``demonstrations``, ``policy_comparisons`` and ``linear_feedback`` are ``(items, labels)`` pairs;
    ``temperature`` is the BTL rows' ``beta``.
    """
    audits_rows: dict[str, list] = {}
    common: list = []
    path = fixed_file(root, PREFERENCES) if preferences else None
    if path is not None:
        t = read_table(path, PREFERENCES, ("preferred", "rejected"), PREFERENCE_COLUMNS)
        audits_rows, common = parse_preferences(t, trajectory_index, has_trajectories, temperature=temperature)
    return build_audits(space, datasets, *demonstrations, *policy_comparisons, audits_rows, common,
                        linear_feedback=linear_feedback)


def parse_preferences(t: Table, traj_index: Mapping[str, tuple[str, int]], traj_present: bool = True, *,
                      temperature: float = 1.0):
    """Rows of a preferences table -> ``(per-audit items in order of first appearance, common items)``;
    an item is ``(preferred (dataset, i), rejected (dataset, i), t, label, row)``: one per hard row, two
    per BTL row (its ``lower`` row, then its ``upper`` row with preferred and rejected swapped)."""
    audits_rows: dict[str, list] = {}
    common: list = []
    equalities = []
    for row, cells in t.rows:
        ids = []
        for col in ("preferred", "rejected"):
            tid = t.text(row, cells, col)
            if tid not in traj_index:
                raise t.error(row, col, f"unknown trajectory '{tid}'" + (
                    f" (not in {TRAJECTORIES})" if traj_present else f" ({TRAJECTORIES} is absent)"))
            ids.append(traj_index[tid])
        label = f"{PREFERENCES} row {row}"
        band = _btl_band(t, row, cells, temperature)
        if band is None:
            thr = t.number(row, cells, "t", allow_empty=True, what="a finite threshold t") if t.has("t") else 0.0
            items = [(ids[0], ids[1], thr, label, row)]
        else:
            (lo, hi), tau = band
            if tau == 0.0:
                equalities.append(row)
            lab_lo, lab_hi = band_labels(label)
            items = [(ids[0], ids[1], lo, lab_lo, row), (ids[1], ids[0], hi, lab_hi, row)]
        aud = cells.get("audit", "")
        if aud == "":
            common.extend(items)
        else:
            audits_rows.setdefault(aud, []).extend(items)
    if equalities:
        shown = ", ".join(map(str, equalities[:5])) + (", ..." if len(equalities) > 5 else "")
        warn_equalities(len(equalities), f"{PREFERENCES} row{'s' if len(equalities) > 1 else ''} {shown}",
                        stacklevel=4)
    return audits_rows, common


def _btl_band(t: Table, row: int, cells: dict[str, str], temperature: float
              ) -> tuple[tuple[float, float], float] | None:
    """A BTL row's thresholds ``(t_lower, t_upper)`` and tolerance, or ``None`` for a hard row (no probability)."""
    q_text = cells.get("probability", "")
    tau_text = cells.get("tolerance", "")
    if q_text == "":
        if tau_text != "":
            raise t.error(row, "tolerance", "a tolerance belongs to a BTL row: give its probability, or leave the "
                                            "tolerance empty for a hard comparison")
        return None
    q = t.number(row, cells, "probability", what="a probability strictly between 0 and 1")
    if q in (0.0, 1.0):
        fix = "" if q == 1.0 else " with preferred and rejected swapped"
        raise t.error(row, "probability", f"probability {q_text} is a certain preference: write a hard row instead "
                                          f"(probability empty{fix})")
    if not 0.0 < q < 1.0:
        raise t.error(row, "probability", f"expected a probability strictly between 0 and 1, got {q_text}")
    if cells.get("t", "") != "":
        raise t.error(row, "t", "must be empty in a BTL row (probability given): the band's width is the "
                                "tolerance column")
    tau = t.number(row, cells, "tolerance", allow_empty=True, what="a tolerance >= 0") if t.has("tolerance") else 0.0
    if tau < 0:
        raise t.error(row, "tolerance", f"expected a tolerance >= 0, got {tau_text}")
    lo, hi = btl_thresholds(q, temperature, tau)
    return (float(lo), float(hi)), tau


def build_audits(space: RewardSpace, datasets, demos, demo_labels, pcs, pc_labels, audits_rows: Mapping[str, list],
                 common: Sequence, *, linear_feedback: tuple[LinearFeedback | None, Sequence[str]] = (None, ())
                 ) -> dict[str, FeasibleSet]:
    """One single feasible set per audit (``default`` when no row names an audit), rows in file order."""
    H = space.shape[0]
    lf, lf_labels = linear_feedback
    names = list(audits_rows) or [DEFAULT_AUDIT]
    audits: dict[str, FeasibleSet] = {}
    for name in names:
        items = sorted(list(common) + list(audits_rows.get(name, [])), key=lambda it: it[4])
        if items:
            ps = torch.stack([datasets[it[0][0]][0][it[0][1]] for it in items])
            pa = torch.stack([datasets[it[0][0]][1][it[0][1]] for it in items])
            rs = torch.stack([datasets[it[1][0]][0][it[1][1]] for it in items])
            ra = torch.stack([datasets[it[1][0]][1][it[1][1]] for it in items])
            tt = torch.tensor([it[2] for it in items], dtype=torch.float64)
        else:
            ps = pa = rs = ra = torch.zeros(0, H, dtype=torch.int64)
            tt = torch.zeros(0, dtype=torch.float64)
        tcs = TrajectoryComparisons(ps, pa, rs, ra, tt)
        labels = list(demo_labels) + [it[3] for it in items] + list(pc_labels) + list(lf_labels)
        audits[name] = FeasibleSet(space, list(demos), tcs, list(pcs), labels=labels, linear_feedback=lf)
    return audits
