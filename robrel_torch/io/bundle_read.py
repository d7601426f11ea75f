"""Read a bundle (format ``robrel-bundle/1``): :func:`read_bundle`, one function per manifest table.

Every malformed input raises :class:`~robrel_torch.errors.InputDataError` whose message names
the file, row (1-based, header = row 1) or manifest key, the column and what was expected.
The reader never writes anything.  Order of reading (so the first error is deterministic): the
header, ``[reward]``, ``[environment.*]``, ``trajectories.csv`` and ``policies.csv``,
``[application]``, ``[[demonstration]]``, ``[[policy_comparison]]``, ``[solver]``, ``preferences.csv``.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import InputDataError
from ..model.feedback import Demonstration, PolicyComparison, feedback_label
from .bundle import MAX_REWARD_ENTRIES, MAX_TRANSITION_ENTRIES, POLICIES, TRAJECTORIES, Bundle
from .bundle_paths import fixed_file
from .manifest import as_int, as_number, check_keys, load_manifest, manifest_error
from .preferences import read_audits
from .read_environments import read_environments
from .read_application import read_application
from .read_rewards import read_reward_space
from .read_rollouts import Occupancies, read_policies, read_trajectories
from .solver_table import parse_solver

__all__ = ["read_bundle"]


def read_bundle(path: str | os.PathLike, *, preferences: bool = True) -> Bundle:
    """Read and validate a bundle directory; raise :class:`InputDataError` when anything is malformed.

    ``preferences=False`` skips ``preferences.csv`` (the one audit ``default`` then has no
    trajectory comparison): used by :mod:`robrel_torch.distributed`, which reads it with dask.
    """
    root = Path(path)
    man = load_manifest(root)
    H, S, A = _read_shape(man)
    space = read_reward_space(man, root, H, S, A)
    environments = read_environments(man, root, H, S, A)
    tpath, ppath = fixed_file(root, TRAJECTORIES), fixed_file(root, POLICIES)
    datasets, traj_ids, traj_index = ({}, {}, {}) if tpath is None else read_trajectories(tpath, H, S, A)
    policies = {} if ppath is None else read_policies(ppath, H, S, A)
    files = tuple(f for f, p in ((TRAJECTORIES, tpath), (POLICIES, ppath)) if p is not None)
    occ = Occupancies((H, S, A), datasets, policies, environments, files)
    app = read_application(man, root, occ, space, datasets, traj_index, tpath is not None)
    demos, demo_labels = _read_demonstrations(man, occ)
    pcs, pc_labels = _read_policy_comparisons(man, occ)
    solver = parse_solver(man.get("solver", {}))
    audits = read_audits(root, space, datasets, traj_index, tpath is not None, (demos, demo_labels),
                         (pcs, pc_labels), preferences)
    return Bundle(path=root, H=H, S=S, A=A, space=space, environments=environments, datasets=datasets,
                  trajectory_ids=traj_ids, policies=policies, audits=audits, d1=app.d1, d2=app.d2,
                  estimates=app.estimates, reward_models=app.reward_models, solver=solver, demonstrations=tuple(demos),
                  demonstration_labels=tuple(demo_labels), policy_comparisons=tuple(pcs),
                  policy_comparison_labels=tuple(pc_labels), trajectory_index=traj_index,
                  has_trajectories=tpath is not None, manifest=man, application=app.kind, loss=app.loss)


def _read_shape(man: dict) -> tuple[int, int, int]:
    """``horizon``, ``states``, ``actions``, within the reader's size limits."""
    H = as_int(man["horizon"], "horizon", 1)
    S = as_int(man["states"], "states", 1)
    A = as_int(man["actions"], "actions", 1)
    if H * S * A > MAX_REWARD_ENTRIES:
        raise manifest_error("horizon", f"H*S*A = {H}*{S}*{A} = {H * S * A} reward entries exceed this reader's "
                                        f"limit {MAX_REWARD_ENTRIES}")
    if isinstance(man.get("environment"), dict) and man["environment"] and H * S * A * S > MAX_TRANSITION_ENTRIES:
        raise manifest_error("states", f"H*S*A*S = {H * S * A * S} dense transition entries per environment exceed "
                                       f"this reader's limit {MAX_TRANSITION_ENTRIES}")
    return H, S, A


def _array_of_tables(man: dict, name: str) -> list:
    raw = man.get(name, [])
    if not isinstance(raw, list):
        raise manifest_error(name, f"expected an array of tables [[{name}]]")
    return raw


def _read_demonstrations(man: dict, occ: Occupancies) -> tuple[list[Demonstration], list[str]]:
    """``[[demonstration]]`` (``expert``, ``environment``, ``t``) -> demonstrations and their labels."""
    demos, labels = [], []
    for i, dm in enumerate(_array_of_tables(man, "demonstration")):
        key = f"demonstration[{i}]"
        check_keys(dm, key, ("expert", "environment", "t"), ("expert", "environment"))
        e = occ.environment(dm, key, True)
        d = occ.of(dm["expert"], f"{key}.expert", e, f"{key}.environment")
        t = as_number(dm.get("t", 0.0), f"{key}.t")
        try:
            demos.append(Demonstration(occ.environments[e], d, t))
        except InputDataError as exc:
            raise manifest_error(key, str(exc)) from None
        labels.append(f"demonstration {i + 1}")
    return demos, labels


def _read_policy_comparisons(man: dict, occ: Occupancies) -> tuple[list[PolicyComparison], list[str]]:
    """``[[policy_comparison]]`` (``preferred``, ``rejected``, ``environment``, ``t``) -> comparisons, labels."""
    pcs, labels = [], []
    for i, pc in enumerate(_array_of_tables(man, "policy_comparison")):
        key = f"policy_comparison[{i}]"
        check_keys(pc, key, ("preferred", "rejected", "environment", "t"), ("preferred", "rejected"))
        e = occ.environment(pc, key, False)
        dp = occ.of(pc["preferred"], f"{key}.preferred", e, f"{key}.environment")
        dr = occ.of(pc["rejected"], f"{key}.rejected", e, f"{key}.environment")
        pcs.append(PolicyComparison(dp, dr, as_number(pc.get("t", 0.0), f"{key}.t")))
        labels.append(feedback_label("policy_comparison", i))
    return pcs, labels
