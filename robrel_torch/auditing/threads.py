"""How many intra-op threads an audit solves with: one where the work per iteration is small.

torch's intra-op thread pool splits each operation across threads.  On a small problem (the road
example: a few thousand elements per iteration) an iteration is thousands of tiny operations, and
every split operation waits for its slowest thread: on a machine whose cores are busy with other
work that wait is a scheduler time slice, and the solve gets 10-40 times slower (62-88 s instead
of 2 s for the road audit with the paper's settings, on 2 shared cores).  :func:`choose_threads`
gives one thread per :data:`THREAD_WORK` elements an iteration reads (:func:`iteration_work`),
at least one and at most the caller's current setting; ``threads=`` overrides it, and a set
``OMP_NUM_THREADS`` is respected (torch starts with that many threads; nothing is chosen).
:func:`intra_op_threads` applies a count for the duration of a solve and restores the caller's.
"""

from __future__ import annotations

import math
import os
from contextlib import contextmanager
from typing import Iterator

import torch

from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet

__all__ = ["THREAD_WORK", "THREADS_PER_CPU", "max_threads", "iteration_work", "choose_threads", "intra_op_threads"]

#: Elements read per iteration for each intra-op thread (benchmarks/bench_threads.py: on 2 shared
#: cores one thread was faster at every size measured, up to 8e6 elements per iteration).
THREAD_WORK = 1 << 22


def iteration_work(fs: FeasibleSet) -> int:
    """Tensor elements one solver iteration reads, over the whole batch: per element, the demonstrations'
    transitions (a backward induction each; the sparse storage's entries when sparse), the
    trajectory comparisons' reward indices, the policy comparisons' coefficients, the linear rows."""
    t = fs.tensors
    B = math.prod(fs.batch_shape)
    dyn = fs.demo_dynamics
    demo = dyn.numel() if torch.is_tensor(dyn) else dyn.prob.numel()
    return (B * (demo + fs.space.dim) + t.tc_preferred.numel() + t.tc_rejected.numel() + t.pc_coef.numel()
            + t.lf_coef.numel())


#: ``threads=`` may be at most this many per CPU of the machine (``os.cpu_count()``): more only oversubscribes
#: (5,000 threads made the road audit 70 times slower on 2 cores), and at ``10**9`` libgomp aborted the process
#: trying to allocate 216 GB.
THREADS_PER_CPU = 8


def max_threads() -> int:
    """The largest ``threads=`` accepted here: :data:`THREADS_PER_CPU` per CPU."""
    return THREADS_PER_CPU * (os.cpu_count() or 1)


def _check_threads(threads: object) -> int:
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise InputDataError(f"threads: expected a positive integer, got {threads!r}")
    if threads > max_threads():
        raise InputDataError(f"threads: at most {max_threads()} ({THREADS_PER_CPU} per CPU of this machine's "
                             f"{os.cpu_count() or 1}), got {threads}")
    return threads


def choose_threads(fs: FeasibleSet, threads: int | None = None) -> int:
    """The intra-op thread count to solve ``fs`` with.

    ``threads`` given: that.  ``OMP_NUM_THREADS`` set: the caller's current setting
    (``torch.get_num_threads()``, which torch took from it).  Otherwise one thread per
    :data:`THREAD_WORK` elements of :func:`iteration_work`, between 1 and the current setting.
    """
    if threads is not None:
        return _check_threads(threads)
    current = torch.get_num_threads()
    if os.environ.get("OMP_NUM_THREADS", "").strip():
        return current
    return max(1, min(current, iteration_work(fs) // THREAD_WORK))


@contextmanager
def intra_op_threads(threads: int) -> Iterator[int]:
    """Run the block with ``threads`` intra-op threads (``torch.set_num_threads``); the caller's count is
    restored afterwards, also when the block raises."""
    threads = _check_threads(threads)
    before = torch.get_num_threads()
    if threads != before:
        torch.set_num_threads(threads)
    try:
        yield threads
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)
