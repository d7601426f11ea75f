"""``--scheduler ADDRESS|local[:N]`` of ``robrel audit`` and ``robrel audit-prefs``: solve on a dask cluster.

``local:N`` starts a ``LocalCluster`` of ``N`` worker processes with one thread each (``local``: one per
CPU core; ``N`` at most the CPU count, :func:`~robrel_torch.distributed.max_local_workers`); anything else is
the address of a running scheduler (``tcp://host:8786``, ``host:8786``).
The option needs the ``dask`` extra; without it the command says how to install it (exit 2).  Building the
parser imports nothing: dask is imported only when the option is used.
"""

from __future__ import annotations

import argparse
import re
from typing import Callable, Sequence

from .common import UsageError

__all__ = ["add_scheduler", "scheduler_spec", "require_dask", "solve_on_cluster", "INSTALL_HINT", "Scheduler"]

#: What the command says when ``--scheduler`` is given without the dask extra.
INSTALL_HINT = "--scheduler needs the dask extra: pip install 'robrel_torch[dask]'"


class Scheduler:
    """A parsed ``--scheduler``: ``workers`` (a local cluster's worker count) or ``address``."""

    def __init__(self, text: str, workers: int | None = None, address: str | None = None) -> None:
        self.text, self.workers, self.address = text, workers, address

    def __repr__(self) -> str:
        return f"Scheduler({self.text!r})"


def scheduler_spec(v: str) -> Scheduler:
    """An argparse type: ``local``, ``local:N`` (``N >= 1``) or a scheduler address."""
    text = v.strip()
    if text == "local" or text.startswith("local:"):
        return _local_cluster(text, v)
    m = _ADDRESS.match(text)
    if m is None or not 1 <= int(m.group("port")) <= 65535:
        raise argparse.ArgumentTypeError(f"expected local, local:N or a scheduler address HOST:PORT "
                                         f"(tcp://host:8786), got {v!r}")
    return Scheduler(text, address=text)


def _local_cluster(text: str, v: str) -> Scheduler:
    """``local`` (one worker per CPU) or ``local:N``, N at most that
    (:func:`~robrel_torch.distributed.max_local_workers`, the rule of ``audit_bundle_distributed(n_workers=)`` too)."""
    from ..distributed import max_local_workers

    if text == "local":
        return Scheduler(text, workers=max_local_workers())
    n = text[len("local:"):]
    if not n.isdigit() or int(n) < 1:
        raise argparse.ArgumentTypeError(f"expected local:N with N a positive integer, got {v!r}")
    if int(n) > max_local_workers():
        raise argparse.ArgumentTypeError(f"expected local:N with N at most {max_local_workers()} (the CPUs of "
                                         f"this machine: a worker process per CPU), got {v!r}")
    return Scheduler(text, workers=int(n))


#: A scheduler address: an optional protocol (``tcp://``, ``tls://``, ...), a host (a name, an IPv4 address or a
#: bracketed IPv6 one) and a port; ``host:`` or ``:8786`` are refused here rather than by dask's parser (which
#: raised ``ValueError`` on the empty port, reported as an internal error).
_ADDRESS = re.compile(r"^(?:[A-Za-z][A-Za-z0-9+.-]*://)?(?:[^\s:/\[\]]+|\[[0-9A-Fa-f:.]+\]):(?P<port>\d{1,5})/?$")


def add_scheduler(parser: argparse.ArgumentParser) -> None:
    """Register ``--scheduler``."""
    parser.add_argument("--scheduler", type=scheduler_spec, metavar="ADDRESS|local[:N]",
                        help="solve on a dask cluster: local:N starts N worker processes (one thread each), an "
                             "address (tcp://host:8786) connects to a running scheduler; the report is the one "
                             "a single process writes (needs the dask extra)")


def require_dask() -> None:
    """Raise :class:`UsageError` with :data:`INSTALL_HINT` unless ``dask.distributed`` imports."""
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        raise UsageError(INSTALL_HINT) from None


def solve_on_cluster(sched: Scheduler, chunks: Callable[[int], Sequence], task: Callable, job: dict,
                     on_entries: Callable[[list[dict]], None], total: int, label: str, show: bool) -> None:
    """The one cluster run of both commands: ``task(chunk, job)`` for every chunk of ``chunks(workers)`` (the
    cluster's worker count given) on ``sched``, ``on_entries(entries)`` here as each chunk comes back, and a
    progress bar ``label`` (shown when ``show``) counting audits done of ``total``."""
    from ..distributed import cluster_client, solve_chunks
    from .progress import AuditsDone, ProgressBar

    bar, count = ProgressBar(show, f"{label} on {sched.text}"), AuditsDone(total)

    def on_chunk(entries: list[dict]) -> None:
        on_entries(entries)
        bar(count.add(len(entries)))

    try:
        with cluster_client(workers=sched.workers, address=sched.address) as client:
            workers = max(1, len(client.scheduler_info().get("workers", {})))
            solve_chunks(client, chunks(workers), task, job, on_chunk)
    finally:
        bar.close()
