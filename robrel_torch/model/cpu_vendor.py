"""The CPU's vendor, as the operating system reports it (Linux ``/proc/cpuinfo``).

The faster of two layouts of the same MKL product differs between the CPUs measured, an Intel Xeon and an
AMD EPYC (:data:`~robrel_torch.model.stage_product.COLUMN_FORM_VENDORS`), so the stage products ask
here.  Nothing is measured at run time: the answer is a fact of the machine, the same
on every call, so a solve's products (and their rounding) never depend on timing.
"""

from __future__ import annotations

import re
from pathlib import Path

__all__ = ["cpu_vendor", "parse_vendor"]

#: Where Linux lists each logical CPU's fields, ``vendor_id`` among them.
CPUINFO = Path("/proc/cpuinfo")


def parse_vendor(text: str) -> str | None:
    """The first ``vendor_id`` of a ``/proc/cpuinfo`` text (``"AuthenticAMD"``, ``"GenuineIntel"``); ``None``
    where there is none (an ARM machine lists no such field)."""
    m = re.search(r"^vendor_id\s*:\s*(\S+)\s*$", text, re.M)
    return None if m is None else m.group(1)


def cpu_vendor(path: Path = CPUINFO) -> str | None:
    """The vendor of this machine's CPU from ``path``; ``None`` where the operating system does not say."""
    try:
        return parse_vendor(path.read_text(errors="replace"))
    except OSError:
        return None
