"""auditing: the one audit pipeline and what is built on it.

``pipeline`` (:func:`audit`, a driver over the steps) -> ``feasibility`` (empty sets, relaxations,
Slater slack; the Slater point from ``slater_point``) -> the solver table (stopped by ``certified_gap``
when certifying) -> ``certificate`` (outer bounds from duality, inner ones by ``line_search``) ->
``audit_report`` (:class:`AuditReport`,
worst-case losses, audited rewards); ``named_audits`` (a bundle's audits in stacked chunks, to
``robrel-report/1`` entries), ``diagnosis`` (which constraints conflict), ``discretization``,
``envelope`` (differentiable bounds).
"""
