"""``preferences.csv`` -> the bundle's audits: one single :class:`FeasibleSet` per ``audit`` value.

Rows with an empty ``audit`` belong to every audit; without the column (or with every cell empty)
the bundle is one audit named ``default``.  Demonstrations and policy comparisons belong to every
audit.  Constraint labels: ``demonstration N``, ``preferences.csv row R``, ``policy_comparison N``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import torch
from torch import Tensor

from ..model.feasible_set import FeasibleSet
from ..model.feedback import Demonstration, PolicyComparison, TrajectoryComparisons
from ..model.rewards import RewardSpace
from .bundle import DEFAULT_AUDIT, PREFERENCES, TRAJECTORIES
from .bundle_paths import fixed_file
from .csv_table import Table, read_table

__all__ = ["read_audits", "parse_preferences", "build_audits"]


def read_audits(root: Path, space: RewardSpace, datasets: Mapping[str, tuple[Tensor, Tensor]],
                trajectory_index: Mapping[str, tuple[str, int]], has_trajectories: bool,
                demonstrations: tuple[Sequence[Demonstration], Sequence[str]],
                policy_comparisons: tuple[Sequence[PolicyComparison], Sequence[str]],
                preferences: bool = True) -> dict[str, FeasibleSet]:
    """The audits of the bundle at ``root`` (``preferences=False``: ignore ``preferences.csv``).

    ``demonstrations`` and ``policy_comparisons`` are ``(items, labels)`` pairs.
    """
    audits_rows: dict[str, list] = {}
    common: list = []
    path = fixed_file(root, PREFERENCES) if preferences else None
    if path is not None:
        t = read_table(path, PREFERENCES, ("preferred", "rejected"), ("t", "audit"))
        audits_rows, common = parse_preferences(t, trajectory_index, has_trajectories)
    return build_audits(space, datasets, *demonstrations, *policy_comparisons, audits_rows, common)


def parse_preferences(t: Table, traj_index: Mapping[str, tuple[str, int]], traj_present: bool = True):
    """Rows of a preferences table -> ``(per-audit items in order of first appearance, common items)``;
    an item is ``(preferred (dataset, i), rejected (dataset, i), t, label, row)``."""
    audits_rows: dict[str, list] = {}
    common: list = []
    for row, cells in t.rows:
        ids = []
        for col in ("preferred", "rejected"):
            tid = t.text(row, cells, col)
            if tid not in traj_index:
                raise t.error(row, col, f"unknown trajectory '{tid}'" + (
                    f" (not in {TRAJECTORIES})" if traj_present else f" ({TRAJECTORIES} is absent)"))
            ids.append(traj_index[tid])
        thr = t.number(row, cells, "t", allow_empty=True, what="a finite threshold t") if t.has("t") else 0.0
        aud = cells.get("audit", "")
        item = (ids[0], ids[1], thr, f"{PREFERENCES} row {row}", row)
        if aud == "":
            common.append(item)
        else:
            audits_rows.setdefault(aud, []).append(item)
    return audits_rows, common


def build_audits(space: RewardSpace, datasets, demos, demo_labels, pcs, pc_labels, audits_rows: Mapping[str, list],
                 common: Sequence) -> dict[str, FeasibleSet]:
    """One single feasible set per audit (``default`` when no row names an audit), rows in file order."""
    H = space.shape[0]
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
        labels = list(demo_labels) + [it[3] for it in items] + list(pc_labels)
        audits[name] = FeasibleSet(space, list(demos), tcs, list(pcs), labels=labels)
    return audits
