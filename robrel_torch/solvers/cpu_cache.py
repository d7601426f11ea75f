"""The size of a CPU core's L2 cache, as the operating system reports it (Linux sysfs).

The adaptive PDSM steps a large batch in blocks of problems whose rows fit a core's L2
(:meth:`~robrel_torch.solvers.linear_part.StepRows.blocks`); whether that pays depends on the cache, so
the solver asks here.  Nothing is measured at run time: the answer is a fact of the machine, the same on
every call, so a solve's blocks (and its rounding) never depend on timing.
"""

from __future__ import annotations

import re
from pathlib import Path

__all__ = ["l2_cache_bytes", "parse_cache_size"]

#: Where Linux describes CPU 0's caches: one ``index*`` folder a cache, with ``level``, ``type`` and ``size``.
SYSFS_CACHES = Path("/sys/devices/system/cpu/cpu0/cache")

_UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30}


def parse_cache_size(text: str) -> int | None:
    """Bytes of a sysfs cache size (``"1024K"``, ``"2M"``, ``"512 KiB"``, ``"65536"``); ``None`` if unreadable."""
    m = re.fullmatch(r"\s*(\d+)\s*([KMG]?)(?:i?B)?\s*", text, re.I)
    if m is None:
        return None
    return int(m.group(1)) * _UNITS[m.group(2).upper()]


def l2_cache_bytes(root: Path = SYSFS_CACHES) -> int | None:
    """The L2 cache (unified or data) of CPU 0 in bytes, from ``root`` (sysfs); ``None`` where the operating
    system does not say (not Linux, a container without sysfs, no level-2 entry)."""
    try:
        entries = sorted(root.glob("index*"))
        for entry in entries:
            if (entry / "level").read_text().strip() != "2":
                continue
            if (entry / "type").read_text().strip() not in ("Unified", "Data"):
                continue
            return parse_cache_size((entry / "size").read_text())
    except OSError:
        return None
    return None
