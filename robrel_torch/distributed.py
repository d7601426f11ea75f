"""Batch audits on a dask cluster (the optional ``dask`` extra: ``pip install robrel_torch[dask]``).

``preferences.csv`` is read with :mod:`dask.dataframe`, shuffled so that each partition holds
whole audits, and every partition is solved as one batch (:func:`robrel_torch.io.named_audits.solve_audits`)
on the cluster's workers.  The rest of the bundle (environments, trajectories, demonstrations,
policy comparisons, application) is read locally and sent to the workers once.  Only this
module imports dask; the core package never does.

The commands' ``--scheduler`` (``robrel audit``, ``robrel audit-prefs``) use the second half:
:func:`cluster_client` (a ``LocalCluster`` or a running scheduler), :func:`solve_chunks` (chunks of
audits as tasks, each finished chunk handed back to the command, which journals it) and the workers'
tasks :func:`audit_chunk` / :func:`audit_prefs_chunk`.
"""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Sequence

import torch

from .errors import InputDataError
from .model.tensor_input import is_integer

__all__ = ["audit_bundle_distributed", "cluster_client", "solve_chunks", "audit_chunk", "audit_prefs_chunk",
           "max_local_workers"]


def max_local_workers() -> int:
    """The most worker processes a local cluster starts: one per CPU (``os.cpu_count()``).  Each is a Python process
    that imports torch and solves on one thread, so more only queue for the CPUs; ``local:64`` on 2 CPUs had not
    started its cluster after 120 s, and ``local:1000000`` tried to start a million processes."""
    return max(1, os.cpu_count() or 1)


def _solve_partition(pdf, shared: dict, common: list, method: str, config, certify: bool = False) -> "Any":
    import pandas as pd

    from .io.named_audits import solve_audits
    from .io.csv_table import Table
    from .io.preferences import build_audits

    torch.set_num_threads(1)
    b = shared
    rows = [(int(r), {k: str(v).strip() for k, v in zip(pdf.columns, vals) if k != "_row"})
            for r, vals in zip(pdf["_row"], pdf.itertuples(index=False, name=None))]
    rows.sort(key=lambda x: x[0])
    if not rows:
        return pd.DataFrame({"audit": pd.Series([], dtype=object), "first_row": pd.Series([], dtype="int64"),
                             "entry": pd.Series([], dtype=object)})
    from .io.preferences import parse_preferences
    cols = tuple(c for c in pdf.columns if c != "_row")
    t = Table("preferences.csv", cols, rows)
    per, _ = parse_preferences(t, b["trajectory_index"], True, temperature=b["temperature"])
    audits = build_audits(b["space"], b["datasets"], b["demos"], b["demo_labels"], b["pcs"], b["pc_labels"], per, common,
                          linear_feedback=b["linear_feedback"])
    entries = solve_audits(list(audits.items()), b["c"], method=method, config=config, certify=certify,
                           estimates=b["estimates"], reward_models=b["reward_models"])
    first = {name: min(it[4] for it in per[name]) for name in per}
    return pd.DataFrame({"audit": [e["audit"] for e in entries],
                         "first_row": [first[e["audit"]] for e in entries],
                         "entry": [json.dumps(e) for e in entries]})


def audit_bundle_distributed(path: str | os.PathLike, *, method: str = "auto", config=None, client=None,
                             n_workers: int = 2, blocksize: str | int = "64MB", npartitions: int | None = None,
                             certify: bool = False) -> list[dict]:
    """Audit every audit of the bundle at ``path`` on a dask cluster; return the report entries
    (as :func:`robrel_torch.io.named_audits.solve_audits`) in order of first appearance.

    ``method``: ``"auto"`` (default, as everywhere), ``"lp"``, ``"pdsm"`` or ``"pdhg"``, with its
    ``config``.  ``client``: a ``dask.distributed.Client``; default: a ``LocalCluster`` with
    ``n_workers`` worker processes, closed afterwards.  ``certify``: certified audits, as ``robrel audit
    --certify`` (each entry gains ``"certificate"``; ``docs/certificates.md``).
    """
    try:
        import dask.dataframe as dd
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover
        raise ImportError("robrel_torch.distributed needs the dask extra: pip install 'robrel_torch[dask]'") from exc
    from .io.bundle import PREFERENCES
    from .io.bundle_read import read_bundle
    from .io.named_audits import solve_audits

    from .model.scalar_input import check_choice, check_flag, check_int
    from .solvers.table import METHODS, check_config

    cpus = max_local_workers()
    if client is None and not (is_integer(n_workers) and 1 <= n_workers <= cpus):
        raise InputDataError(f"audit_bundle_distributed: n_workers must be an integer in 1..{cpus} (a worker "
                             f"process per CPU of this machine), got {n_workers!r}")
    check_choice(method, "method", METHODS)  # checked here, not on a worker
    check_config(config)
    check_flag(certify, "certify")
    if npartitions is not None:
        npartitions = check_int(npartitions, "npartitions")
    bundle = read_bundle(path, preferences=False)
    if bundle.application == "reward":
        raise InputDataError('audit_bundle_distributed: [application] kind = "reward" is not distributed; '
                             "run robrel audit BUNDLE")
    shared = {"space": bundle.space, "datasets": bundle.datasets, "demos": bundle.demonstrations,
              "demo_labels": bundle.demonstration_labels, "pcs": bundle.policy_comparisons,
              "pc_labels": bundle.policy_comparison_labels, "trajectory_index": bundle.trajectory_index,
              "c": bundle.c, "estimates": bundle.estimates, "reward_models": bundle.reward_models,
              "temperature": bundle.temperature,
              "linear_feedback": (bundle.linear_feedback, bundle.linear_feedback_labels)}
    solve = dict(method=method, config=config, certify=certify, estimates=bundle.estimates,
                 reward_models=bundle.reward_models)
    pref = Path(path) / PREFERENCES
    if not pref.is_file():
        return solve_audits(list(bundle.audits.items()), bundle.c, **solve)
    df = _numbered_preferences(dd, pref, blocksize)
    common = _common_preferences(df, bundle)
    named = df[df["audit"] != ""]
    own_client = client is None
    cluster = None
    if own_client:
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        result = _solve_partitions(client, named, npartitions, shared, common, method, config, certify)
    finally:
        if own_client:
            client.close()
            cluster.close()
    if len(result) == 0:  # only common rows: the one audit "default"
        from .io.preferences import build_audits
        audits = build_audits(bundle.space, bundle.datasets, bundle.demonstrations, bundle.demonstration_labels,
                              bundle.policy_comparisons, bundle.policy_comparison_labels, {}, common,
                              linear_feedback=shared["linear_feedback"])
        return solve_audits(list(audits.items()), bundle.c, **solve)
    result = result.sort_values("first_row")
    return [json.loads(e) for e in result["entry"]]


def _numbered_preferences(dd, pref: Path, blocksize: str | int):
    """``preferences.csv`` as a dask frame of text cells, its columns checked, with ``audit`` (empty when
    absent) and ``_row``, the spreadsheet row number (header = row 1; blank lines are counted, then dropped, as
    the bundle reader does; assumes no quoted newlines).  A file that does not parse (bytes that are not UTF-8, a
    row of the wrong length) is read again by the bundle's strict reader for its error, which names the row."""
    from .io.bundle import PREFERENCES
    from .io.preferences import PREFERENCE_COLUMNS

    df, lengths = _read_csv(dd, pref, blocksize)
    df.columns = [c.strip() for c in df.columns]
    for col in ("preferred", "rejected"):
        if col not in df.columns:
            raise InputDataError(f"{PREFERENCES} row 1: missing column '{col}'")
    extra = [c for c in df.columns if c not in ("preferred", "rejected", *PREFERENCE_COLUMNS)]
    if extra:
        raise InputDataError(f"{PREFERENCES} row 1, column '{extra[0]}': unknown column")
    if "audit" not in df.columns:
        df["audit"] = ""
    offsets = [2 + sum(lengths[:i]) for i in range(len(lengths))]

    def number(pdf, partition_info=None):
        i = partition_info["number"] if partition_info else 0
        pdf = pdf.fillna("")  # a blank line: a row of missing cells
        pdf["_row"] = range(offsets[i], offsets[i] + len(pdf))
        cells = [c for c in pdf.columns if c != "_row"]
        pdf = pdf[(pdf[cells].astype(str).apply(lambda col: col.str.strip()) != "").any(axis=1)].copy()
        pdf["audit"] = pdf["audit"].astype(str).str.strip()
        return pdf

    return df.map_partitions(number, meta=df._meta.assign(_row=0))


def _read_csv(dd, pref: Path, blocksize: str | int):
    """``(frame, rows per partition)`` of ``pref`` read as text cells (the length is the first full read); where it
    does not parse, the bundle reader's error for the same file (file, row and what was expected), else one naming
    the file and pandas' reason."""
    import pandas as pd

    from .io.bundle import PREFERENCES
    from .io.csv_table import read_table
    from .io.preferences import PREFERENCE_COLUMNS

    try:
        df = dd.read_csv(str(pref), dtype=str, keep_default_na=False, encoding="utf-8-sig", blocksize=blocksize,
                         skipinitialspace=True, skip_blank_lines=False)
        return df, df.map_partitions(len).compute().tolist()
    except (UnicodeDecodeError, pd.errors.ParserError, ValueError) as exc:
        read_table(pref, PREFERENCES, ("preferred", "rejected"), PREFERENCE_COLUMNS)  # raises the named error
        reason = str(exc).strip().splitlines()[-1]
        raise InputDataError(f"{PREFERENCES}: cannot be read as CSV ({type(exc).__name__}: {reason})") from None


def _common_preferences(df, bundle):
    """The parsed rows with an empty ``audit`` (they belong to every audit)."""
    from .io.bundle import PREFERENCES
    from .io.csv_table import Table
    from .io.preferences import parse_preferences

    common_pdf = df[df["audit"] == ""].compute()
    cols = tuple(c for c in common_pdf.columns if c != "_row")
    crows = [(int(r), {k: str(v).strip() for k, v in zip(cols, vals)})
             for r, vals in zip(common_pdf["_row"], common_pdf[list(cols)].itertuples(index=False, name=None))]
    return parse_preferences(Table(PREFERENCES, cols, crows), bundle.trajectory_index, True,
                             temperature=bundle.temperature)[1]


def _solve_partitions(client, named, npartitions: int | None, shared: dict, common, method: str, config,
                      certify: bool):
    """The named audits' rows shuffled by ``audit`` and solved per partition on ``client``: a pandas frame
    ``audit, first_row, entry`` (the entry as JSON text)."""
    import pandas as pd

    parts = named.shuffle(on="audit", npartitions=npartitions or max(1, named.npartitions))
    meta_out = pd.DataFrame({"audit": pd.Series([], dtype=object), "first_row": pd.Series([], dtype="int64"),
                             "entry": pd.Series([], dtype=object)})
    fut = parts.map_partitions(_solve_partition, shared, common, method, config, certify, meta=meta_out)
    return client.compute(fut).result()


# ---------------------------------------------------------------------------------------- the commands' cluster
@contextmanager
def cluster_client(workers: int | None = None, address: str | None = None, timeout: float = 20.0):
    """A ``dask.distributed.Client``: a ``LocalCluster`` of ``workers`` processes (one thread each), closed on exit,
    or a connection to the scheduler at ``address``.  A scheduler that cannot be reached is an
    :class:`~robrel_torch.errors.InputDataError` naming it."""
    from dask.distributed import Client, LocalCluster

    if address is None:
        cluster = LocalCluster(n_workers=int(workers or 1), threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    else:
        cluster = None
        try:
            client = Client(address, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            raise InputDataError(f"--scheduler {address}: cannot reach the dask scheduler ({exc})") from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def solve_chunks(client, chunks: Sequence, task: Callable, job: dict, on_chunk: Callable[[list[dict]], None]) -> None:
    """Run ``task(chunk, job)`` for every chunk on the cluster, ``job`` sent to the workers once;
    ``on_chunk(entries)`` in this process as each chunk finishes (in the order they finish)."""
    from dask.distributed import as_completed

    if not chunks:
        return
    shared = client.scatter(job, broadcast=True)
    futures = [client.submit(task, chunk, shared, pure=False) for chunk in chunks]
    try:
        for fut in as_completed(futures):
            on_chunk(fut.result())
    finally:
        client.cancel([f for f in futures if not f.done()])


def audit_chunk(part: list, job: dict) -> list[dict]:
    """A worker's task for ``robrel audit --scheduler``: one chunk of ``(name, feasible set)`` audits through
    :func:`~robrel_torch.io.named_audits.solve_audits` (``job["reward"]``: :func:`solve_reward_audits`), as
    the single process solves it."""
    from .io import named_audits

    torch.set_num_threads(job.get("torch_threads") or 1)
    if job["reward"]:
        return named_audits.solve_reward_audits(part, **job["kwargs"])
    return named_audits.solve_audits(part, job["c"], **job["kwargs"])


def audit_prefs_chunk(names: list[str], job: dict) -> list[dict]:
    """A worker's task for ``robrel audit-prefs --scheduler``: the audits ``names`` of a preference log
    (:func:`~robrel_torch.io.preference_audit.audit_preferences`, each audit solved alone as in one process)."""
    from .io.preference_audit import audit_preferences

    torch.set_num_threads(1)
    return audit_preferences(job["log"], job["samples"], job["features"], names=names, **job["kwargs"])
