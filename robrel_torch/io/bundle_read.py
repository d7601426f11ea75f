"""Read a bundle (format ``robrel-bundle/1``): :func:`read_bundle`, one function per manifest table.

Every malformed input raises :class:`~robrel_torch.errors.InputDataError` whose message names
the file, row (1-based, header = row 1) or manifest key, the column and what was expected.
The reader never writes anything.  Order of reading (so the first error is deterministic): the
header, ``[reward]``, ``[environment.*]``, ``trajectories.csv`` and ``policies.csv``,
``[application]``, ``[feedback]``, ``[[demonstration]]``, ``[[policy_comparison]]``,
``[[linear_feedback]]``, ``[solver]``, ``preferences.csv``.
"""

from __future__ import annotations

import os

from torch import Tensor

from ..errors import InputDataError
from ..model.btl import BTLPolicyComparison, band_labels, warn_equalities
from ..model.feedback import Demonstration, PolicyComparison, feedback_label
from .bundle import MAX_REWARD_ENTRIES, MAX_TRANSITION_ENTRIES, POLICIES, TRAJECTORIES, Bundle
from .bundle_paths import fixed_file
from ..model.path_input import as_path
from ..model.scalar_input import check_flag
from .manifest import as_int, as_number, check_keys, load_manifest, manifest_error
from .preferences import read_audits
from .read_environments import read_environments
from .read_application import read_application
from .read_linear_feedback import read_linear_feedback
from .read_rewards import read_reward_space
from .read_rollouts import Occupancies, read_policies, read_trajectories
from .solver_table import parse_solver

__all__ = ["read_bundle"]


def read_bundle(path: str | os.PathLike, *, preferences: bool = True) -> Bundle:
    """Read and validate a bundle directory; raise :class:`InputDataError` when anything is malformed.

    ``preferences=False`` skips ``preferences.csv`` (the one audit ``default`` then has no
    trajectory comparison): used by :mod:`robrel_torch.distributed`, which reads it with dask.
    """
    root = as_path(path, "read_bundle: path")
    check_flag(preferences, "read_bundle: preferences")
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
    temperature = _read_feedback_table(man)
    demos, demo_labels = _read_demonstrations(man, occ)
    pcs, pc_labels = _read_policy_comparisons(man, occ, temperature)
    lf, lf_labels = read_linear_feedback(man, root, space)
    solver = parse_solver(man.get("solver", {}))
    audits = read_audits(root, space, datasets, traj_index, tpath is not None, (demos, demo_labels),
                         (pcs, pc_labels), preferences, temperature=temperature, linear_feedback=(lf, lf_labels))
    return Bundle(path=root, H=H, S=S, A=A, space=space, environments=environments, datasets=datasets,
                  trajectory_ids=traj_ids, policies=policies, audits=audits, d1=app.d1, d2=app.d2,
                  estimates=app.estimates, reward_models=app.reward_models, solver=solver, demonstrations=tuple(demos),
                  demonstration_labels=tuple(demo_labels), policy_comparisons=tuple(pcs),
                  policy_comparison_labels=tuple(pc_labels), trajectory_index=traj_index,
                  has_trajectories=tpath is not None, manifest=man, linear_feedback=lf,
                  linear_feedback_labels=tuple(lf_labels), temperature=temperature, application=app.kind,
                  loss=app.loss)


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


def _read_feedback_table(man: dict) -> float:
    """``[feedback]``: ``temperature`` (the BTL rows' ``beta > 0``, default 1)."""
    fb = check_keys(man.get("feedback", {}), "feedback", ("temperature",))
    beta = as_number(fb.get("temperature", 1.0), "feedback.temperature")
    if beta <= 0:
        raise manifest_error("feedback.temperature", f"expected a temperature > 0, got {beta:g}")
    return beta


def _read_policy_comparisons(man: dict, occ: Occupancies, temperature: float = 1.0
                             ) -> tuple[list[PolicyComparison], list[str]]:
    """``[[policy_comparison]]`` (``preferred``, ``rejected``, ``environment``, ``t``, or ``probability`` and
    ``tolerance`` for a BTL band: two rows) -> comparisons, labels."""
    pcs, labels, equalities = [], [], 0
    for i, pc in enumerate(_array_of_tables(man, "policy_comparison")):
        key = f"policy_comparison[{i}]"
        check_keys(pc, key, ("preferred", "rejected", "environment", "t", "probability", "tolerance"),
                   ("preferred", "rejected"))
        e = occ.environment(pc, key, False)
        dp = occ.of(pc["preferred"], f"{key}.preferred", e, f"{key}.environment")
        dr = occ.of(pc["rejected"], f"{key}.rejected", e, f"{key}.environment")
        label = feedback_label("policy_comparison", i)
        if "probability" not in pc:
            if "tolerance" in pc:
                raise manifest_error(f"{key}.tolerance", "a tolerance belongs to a BTL comparison: give its "
                                                         "probability, or remove the tolerance")
            pcs.append(PolicyComparison(dp, dr, as_number(pc.get("t", 0.0), f"{key}.t")))
            labels.append(label)
            continue
        band = _btl_policy_comparison(pc, key, dp, dr, temperature)
        equalities += band.tolerance == 0.0
        pcs.extend(band.rows(warn=False))
        labels.extend(band_labels(label))
    warn_equalities(equalities, "bundle.toml: policy_comparison", stacklevel=4)
    return pcs, labels


def _btl_policy_comparison(pc: dict, key: str, dp: Tensor, dr: Tensor, temperature: float) -> BTLPolicyComparison:
    """A ``[[policy_comparison]]`` with a ``probability``: the band, its values checked with errors naming the key."""
    q = as_number(pc["probability"], f"{key}.probability")
    if q in (0.0, 1.0):
        fix = "" if q == 1.0 else " with preferred and rejected swapped"
        raise manifest_error(f"{key}.probability", f"probability {q:g} is a certain preference: write a hard "
                                                   f"comparison instead (no probability{fix})")
    if not 0.0 < q < 1.0:
        raise manifest_error(f"{key}.probability", f"expected a probability strictly between 0 and 1, got {q:g}")
    if "t" in pc:
        raise manifest_error(f"{key}.t", "a BTL comparison (probability given) takes no t: the band's width is "
                                         "its tolerance")
    tau = as_number(pc.get("tolerance", 0.0), f"{key}.tolerance")
    if tau < 0:
        raise manifest_error(f"{key}.tolerance", f"expected a tolerance >= 0, got {tau:g}")
    return BTLPolicyComparison(dp, dr, q, temperature, tau)
