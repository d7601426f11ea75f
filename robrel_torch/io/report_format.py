"""Audit reports (format ``robrel-report/1``): the entries, the JSON document, the CSV rows, readable tables.

:func:`audit_entries` is the one serializer of an :class:`~robrel_torch.auditing.audit_report.AuditReport`
into report entries (one per audit of a batch); :func:`error_entry` is the entry of a failed audit.
"""

from __future__ import annotations

import csv
import io
import math
from typing import TYPE_CHECKING, Sequence

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.scalar_input import is_choice
from ..model.rewards import RewardSpace

if TYPE_CHECKING:
    from ..auditing.audit_report import AuditReport
    from ..auditing.reward_deployment import RewardDeployment

__all__ = ["REPORT_FORMAT", "CSV_COLUMNS", "CERTIFICATE_KEYS", "RELAX_MODES", "audit_entries", "reward_entries",
           "error_entry", "relaxation_entry", "build_report", "csv_rows", "csv_columns", "write_csv", "csv_text",
           "format_tables"]

REPORT_FORMAT = "robrel-report/1"
CSV_COLUMNS = ("audit", "m", "M", "x_robust", "uninformativeness", "x", "source", "worst_case_loss",
               "in_feasible_set")
#: ``robrel audit --relax MODE`` -> the ``feasibility=`` mode of :func:`~robrel_torch.auditing.pipeline.audit`.
RELAX_MODES = {"uniform": "relax", "total": "relax-total"}
#: Threshold increases up to this are "not relaxed" (solver round-off of the least-total relaxation LP).
RELAXED_ABOVE = 1e-12
#: The tables name at most this many relaxed constraints (the JSON lists them all).
TABLE_RELAXED = 5
#: The keys of an entry's ``"certificate"`` (certified audits), also the CSV's extra columns then.
CERTIFICATE_KEYS = ("m_lower", "m_upper", "M_lower", "M_upper")


def _column(t: Tensor, B: int) -> list:
    """A ``(*batch,)`` tensor as ``B`` Python numbers."""
    return t.detach().reshape(B).cpu().tolist()


def _certificates(report: "AuditReport", B: int) -> list[dict] | None:
    """Per batch element ``{"m_lower", "m_upper", "M_lower", "M_upper"}`` (``None`` for a bound not certified:
    no feasible reward was found), or ``None`` without a certificate."""
    ce = report.certificate
    if ce is None:
        return None
    cols = [_column(getattr(ce, key).to(torch.float64), B) for key in CERTIFICATE_KEYS]
    return [{key: (v if math.isfinite(v) else None) for key, v in zip(CERTIFICATE_KEYS, (c[b] for c in cols))}
            for b in range(B)]


def _reward_json(space: RewardSpace, theta: Tensor) -> list:
    """theta ``(B, k)`` as ``B`` nested lists: ``(H, S, A)`` for tabular rewards, ``(k,)`` otherwise."""
    theta = theta.detach().to("cpu", torch.float64)
    if space.is_tabular:
        theta = theta.reshape(theta.shape[0], *space.shape)
    return theta.tolist()


def _estimate_rows(report: "AuditReport", sources: Sequence[str], B: int) -> list[list[dict]]:
    """Per batch element, the ``estimates`` list: the plain numbers first, then the audited rewards."""
    xs = report.estimates.detach().cpu().tolist()
    losses = report.estimate_losses.detach().reshape(len(xs), B).cpu().tolist()
    rows: list[list[dict]] = [[{"x": float(x), "source": "estimate", "worst_case_loss": losses[q][b],
                                "in_feasible_set": None} for q, x in enumerate(xs)] for b in range(B)]
    for src, rew in zip(sources, report.reward_estimates):
        x, loss = _column(rew.x, B), _column(rew.worst_case_loss, B)
        inside = _column(rew.in_feasible_set, B)
        for b in range(B):
            rows[b].append({"x": x[b], "source": src, "worst_case_loss": loss[b], "in_feasible_set": bool(inside[b])})
    return rows


def _batch_size(caller: str, what: str, batch: tuple[int, ...], names: Sequence[str],
                reward_sources: Sequence[str], n_rewards: int) -> int:
    """``B`` of a result of batch shape ``()`` or ``(B,)``, checked against one name per audit and one
    source per audited reward."""
    B = batch[0] if len(batch) == 1 else 1
    if len(batch) > 1 or len(names) != B:
        raise InputDataError(f"{caller}: {len(names)} names for a {what} of batch shape {batch}")
    if len(reward_sources) != n_rewards:
        raise InputDataError(f"{caller}: {len(reward_sources)} sources for {n_rewards} audited rewards")
    return B


def audit_entries(report: "AuditReport", names: Sequence[str], space: RewardSpace,
                  reward_sources: Sequence[str] = ()) -> list[dict]:
    """The ``robrel-report/1`` entries of ``report``, one per name (all numbers Python floats).

    ``report``: a single audit (one name) or a batch ``(B,)`` (``B`` names, in batch order);
    ``space``: its reward space (rewards are written as nested ``(H, S, A)`` lists when tabular);
    ``reward_sources``: the label of each of ``report.reward_estimates``.  ``solver.seconds`` is
    the batch's solve time divided by ``B``.  A certified report (``audit(certify=True)``) gives each
    entry ``"certificate": {"m_lower", "m_upper", "M_lower", "M_upper"}`` (after ``reward_max``), and
    its estimates' ``worst_case_loss`` are the certified ones already.
    """
    B = _batch_size("audit_entries", "report", tuple(report.m.shape), names, reward_sources,
                    len(report.reward_estimates))
    m, M = _column(report.m, B), _column(report.M, B)
    x_robust, unin = _column(report.x_robust, B), _column(report.uninformativeness, B)
    violation = _column(report.max_violation, B)
    estimates = _estimate_rows(report, reward_sources, B)
    r_min = _reward_json(space, report.reward_min.reshape(B, -1))
    r_max = _reward_json(space, report.reward_max.reshape(B, -1))
    its = report.min_result.iterations
    solver = {"method": report.method, "iterations": None if its is None else int(its)}
    seconds = float(report.seconds) / B
    entries = [{"audit": name, "m": m[b], "M": M[b], "x_robust": x_robust[b], "uninformativeness": unin[b],
                "estimates": estimates[b],
                "solver": {**solver, "max_violation": float(violation[b]), "seconds": seconds},
                "reward_min": r_min[b], "reward_max": r_max[b]}
               for b, name in enumerate(names)]
    certificates = _certificates(report, B)
    if certificates is not None:
        for entry, ce in zip(entries, certificates):
            entry["certificate"] = ce
    return entries


def reward_entries(deployment: "RewardDeployment", names: Sequence[str],
                   reward_sources: Sequence[str] = ()) -> list[dict]:
    """The ``robrel-report/1`` entries of a reward deployment (``[application] kind = "reward"``), one per name.

    Each entry: ``audit``, ``center`` (theta, ``k`` numbers), ``radius``, ``diameter``, ``lower`` and ``upper``
    (``k`` numbers each: the min and max of each theta_i over the feasible set), ``center_in_feasible_set``,
    ``estimates`` (one per reward model: ``source``, ``worst_case_loss``, ``in_feasible_set``) and ``solver``
    (``seconds``: the batch's solve time divided by the number of audits).
    """
    B = _batch_size("reward_entries", "deployment", tuple(deployment.radius.shape), names, reward_sources,
                    len(deployment.reward_estimates))
    k = deployment.center.shape[-1]

    def rows(t: Tensor) -> list:
        return t.detach().to("cpu", torch.float64).reshape(B, k).tolist()

    center, lower, upper = rows(deployment.center), rows(deployment.lower), rows(deployment.upper)
    radius, diameter = _column(deployment.radius, B), _column(deployment.diameter, B)
    inside = _column(deployment.center_in_feasible_set, B)
    models = [(src, _column(r.worst_case_loss, B), _column(r.in_feasible_set, B))
              for src, r in zip(reward_sources, deployment.reward_estimates)]
    violation = _column(deployment.max_violation, B)
    its = deployment.lower_result.iterations
    solver = {"method": deployment.method, "iterations": None if its is None else int(its)}
    seconds = float(deployment.seconds) / B
    return [{"audit": name, "center": center[b], "radius": radius[b], "diameter": diameter[b], "lower": lower[b],
             "upper": upper[b], "center_in_feasible_set": bool(inside[b]),
             "estimates": [{"source": src, "worst_case_loss": loss[b], "in_feasible_set": bool(ins[b])}
                           for src, loss, ins in models],
             "solver": {**solver, "max_violation": float(violation[b]), "seconds": seconds}}
            for b, name in enumerate(names)]


def error_entry(name: str, exc: BaseException) -> dict:
    """The entry of a failed audit: ``{"audit", "error": {"type", "message"[, "conflicting"]}}``."""
    entry = {"audit": name, "error": {"type": type(exc).__name__, "message": str(exc)}}
    conflicting = getattr(exc, "conflicting", ())
    if conflicting:
        entry["error"]["conflicting"] = list(conflicting)
    return entry


def relaxation_entry(mode: str, delta: Tensor, labels: Sequence[str]) -> dict:
    """The ``relaxation`` of an entry audited on a relaxed feasible set (``robrel audit --relax MODE``).

    ``mode``: ``"uniform"`` or ``"total"`` (:data:`RELAX_MODES`); ``delta (n,)``: the threshold
    increases ``t_i + delta_i``; ``labels``: the ``n`` constraint labels.  Returns
    ``{"mode", "total": sum(delta), "relaxed": [{"constraint": label, "delta": d}, ...]}``, the
    constraints raised by more than :data:`RELAXED_ABOVE`, in constraint order.
    """
    if not is_choice(mode, RELAX_MODES):
        raise InputDataError(f"relax: expected one of {', '.join(RELAX_MODES)}, got {mode!r}")
    values = delta.detach().to("cpu", torch.float64).reshape(-1).tolist()
    if len(values) != len(labels):
        raise InputDataError(f"relaxation_entry: {len(values)} increases for {len(labels)} constraint labels")
    relaxed = [{"constraint": str(lab), "delta": float(d)} for lab, d in zip(labels, values) if d > RELAXED_ABOVE]
    return {"mode": mode, "total": float(sum(values)), "relaxed": relaxed}


def _relaxation_line(r: dict) -> str:
    """``RELAXED (uniform): ...`` of the tables."""
    rows = r["relaxed"]
    if r["mode"] == "uniform" and rows:
        what = f"every one of {len(rows)} constraint(s) by {rows[0]['delta']:.4g}"
    else:
        what = ", ".join(f"{e['constraint']} by {e['delta']:.4g}" for e in rows[:TABLE_RELAXED]) or "nothing"
        if len(rows) > TABLE_RELAXED:
            what += f" and {len(rows) - TABLE_RELAXED} more (see the JSON report)"
    return f"  RELAXED ({r['mode']}): the feasible set is empty; audited with thresholds raised: {what} " \
           f"(total {r['total']:.4g})"


def build_report(bundle: str, entries: Sequence[dict], seconds: float) -> dict:
    """``{"format", "bundle", "seconds", "audits"}``; ``bundle`` is the path as given."""
    return {"format": REPORT_FORMAT, "bundle": str(bundle), "seconds": float(seconds), "audits": list(entries)}


def _num(x) -> str:
    return "" if x is None else repr(float(x))


def _certified(report: dict) -> bool:
    return any("certificate" in a for a in report["audits"])


def csv_columns(report: dict) -> tuple[str, ...]:
    """:data:`CSV_COLUMNS`, then :data:`CERTIFICATE_KEYS` when some audit of ``report`` is certified (its
    ``worst_case_loss`` cells are then the certified ones)."""
    return CSV_COLUMNS + (CERTIFICATE_KEYS if _certified(report) else ())


def csv_rows(report: dict) -> list[dict]:
    """One row per (audit, estimate); an audit without estimates (or a failed one) gets one row
    with the estimate cells (and, when failed, the bound cells) empty.  A reward deployment's row
    (an entry with ``center``) has ``m``, ``M``, ``x_robust`` and ``x`` empty and its radius as
    ``uninformativeness`` (the Chebyshev radius is the uninformativeness of deploying a reward).
    A certified report's rows also carry the certificate (:func:`csv_columns`; empty for a bound not
    certified)."""
    rows = []
    columns = csv_columns(report)
    for a in report["audits"]:
        base = {"audit": a["audit"]}
        if "error" in a:
            rows.append({**base, **{c: "" for c in columns[1:]}})
            continue
        if "center" in a:
            base.update({"m": "", "M": "", "x_robust": "", "uninformativeness": _num(a["radius"])})
        else:
            base.update({k: _num(a[k]) for k in ("m", "M", "x_robust", "uninformativeness")})
        if len(columns) > len(CSV_COLUMNS):
            ce = a.get("certificate") or {}
            base.update({k: _num(ce.get(k)) for k in CERTIFICATE_KEYS})
        if not a["estimates"]:
            rows.append({**base, "x": "", "source": "", "worst_case_loss": "", "in_feasible_set": ""})
        for e in a["estimates"]:
            inside = e["in_feasible_set"]
            rows.append({**base, "x": _num(e.get("x")), "source": e["source"],
                         "worst_case_loss": _num(e["worst_case_loss"]),
                         "in_feasible_set": "" if inside is None else ("true" if inside else "false")})
    return [{c: r[c] for c in columns} for r in rows]


def write_csv(report: dict, stream) -> None:
    w = csv.DictWriter(stream, fieldnames=list(csv_columns(report)), lineterminator="\n")
    w.writeheader()
    for r in csv_rows(report):
        w.writerow(r)


def csv_text(report: dict) -> str:
    buf = io.StringIO()
    write_csv(report, buf)
    return buf.getvalue()


def format_tables(report: dict) -> str:
    """A readable block per audit."""
    out = []
    for a in report["audits"]:
        out.append(f"audit {a['audit']}")
        if "error" in a:
            out.append(f"  FAILED ({a['error']['type']}): {a['error']['message']}")
            out.append("")
            continue
        if "relaxation" in a:
            out.append(_relaxation_line(a["relaxation"]))
        if "center" in a:
            out.extend(_reward_lines(a))
        else:
            out.append(f"  m = {a['m']:.6g}   M = {a['M']:.6g}   x_robust = {a['x_robust']:.6g}   "
                       f"uninformativeness = {a['uninformativeness']:.6g}")
        s = a["solver"]
        it = "" if s["iterations"] is None else f", {s['iterations']} iterations"
        out.append(f"  solver: {s['method']}{it}, max violation {s['max_violation']:.3g}, {s['seconds']:.3g} s")
        ce = a.get("certificate")
        if ce is not None:
            out.append(f"  certified: m in {_interval(ce['m_lower'], ce['m_upper'])}   "
                       f"M in {_interval(ce['M_lower'], ce['M_upper'])}")
        if a["estimates"]:
            w = max(len("source"), *(len(e["source"]) for e in a["estimates"]))
            loss = "certified worst-case loss" if ce is not None else "worst-case loss"
            lw = len(loss)
            out.append(f"  {'source':<{w}}  {'x':>12}  {loss:>{lw}}  in feasible set")
            for e in a["estimates"]:
                inside = "-" if e["in_feasible_set"] is None else ("yes" if e["in_feasible_set"] else "no")
                x = "-" if e.get("x") is None else f"{e['x']:.6g}"
                out.append(f"  {e['source']:<{w}}  {x:>12}  {e['worst_case_loss']:>{lw}.6g}  {inside}")
        out.append("")
    return "\n".join(out)


def _reward_lines(a: dict) -> list[str]:
    """The lines of a reward deployment: radius, diameter, whether the centre is feasible, the centre (shortened)."""
    def short(xs: list) -> str:
        head = ", ".join(f"{x:.4g}" for x in xs[:8])
        return f"[{head}{', ...' if len(xs) > 8 else ''}] ({len(xs)} parameters)"

    inside = "inside" if a["center_in_feasible_set"] else "OUTSIDE"
    return [f"  reward deployment (L_inf): radius = {a['radius']:.6g}   diameter = {a['diameter']:.6g}   "
            f"centre {inside} the feasible set",
            f"  centre = {short(a['center'])}"]


def _interval(lower: float | None, upper: float | None) -> str:
    """``[lower, upper] (width w)``; a bound not certified shows as ``?``."""
    lo = "?" if lower is None else f"{lower:.6g}"
    hi = "?" if upper is None else f"{upper:.6g}"
    width = "" if lower is None or upper is None else f" (width {upper - lower:.3g})"
    return f"[{lo}, {hi}]{width}"
