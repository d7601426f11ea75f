"""Bundles in, reports out.

Reading: :func:`read_bundle` (``bundle_read``: one function per manifest table, over ``manifest``,
``bundle_paths``, ``read_environments``, ``read_rollouts``, ``read_rewards``, ``read_application``,
``preferences``, ``solver_table`` and ``csv_table``) -> :class:`Bundle` (``bundle``).  Writing: :func:`write_bundle`
of a :class:`BundleSpec` (``bundle_write``).  Reports: ``report_format`` (``robrel-report/1``);
the ``--resume`` journal and atomic writes: ``journal``.  The example bundles shipped with the package
(``datasets/`` of the repository): ``examples``.
"""

from .bundle import Bundle
from .bundle_paths import bundle_digest
from .bundle_read import read_bundle
from .bundle_write import BundleSpec, trajectory_id, write_bundle

__all__ = ["Bundle", "BundleSpec", "bundle_digest", "read_bundle", "trajectory_id", "write_bundle"]
