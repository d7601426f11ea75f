"""Audit reports (format ``robrel-report/1``): the JSON document, the CSV rows, readable tables."""

from __future__ import annotations

import csv
import io
from typing import Sequence

__all__ = ["REPORT_FORMAT", "CSV_COLUMNS", "build_report", "csv_rows", "write_csv", "format_tables"]

REPORT_FORMAT = "robrel-report/1"
CSV_COLUMNS = ("audit", "m", "M", "x_robust", "uninformativeness", "x", "source", "worst_case_loss",
               "in_feasible_set")


def build_report(bundle: str, entries: Sequence[dict], seconds: float) -> dict:
    """``{"format", "bundle", "seconds", "audits"}``; ``bundle`` is the path as given."""
    return {"format": REPORT_FORMAT, "bundle": str(bundle), "seconds": float(seconds), "audits": list(entries)}


def _num(x) -> str:
    return "" if x is None else repr(float(x))


def csv_rows(report: dict) -> list[dict]:
    """One row per (audit, estimate); an audit without estimates (or a failed one) gets one row
    with the estimate cells (and, when failed, the bound cells) empty."""
    rows = []
    for a in report["audits"]:
        base = {"audit": a["audit"]}
        if "error" in a:
            rows.append({**base, **{c: "" for c in CSV_COLUMNS[1:]}})
            continue
        base.update({k: _num(a[k]) for k in ("m", "M", "x_robust", "uninformativeness")})
        if not a["estimates"]:
            rows.append({**base, "x": "", "source": "", "worst_case_loss": "", "in_feasible_set": ""})
        for e in a["estimates"]:
            inside = e["in_feasible_set"]
            rows.append({**base, "x": _num(e["x"]), "source": e["source"], "worst_case_loss": _num(e["worst_case_loss"]),
                         "in_feasible_set": "" if inside is None else ("true" if inside else "false")})
    return rows


def write_csv(report: dict, stream) -> None:
    w = csv.DictWriter(stream, fieldnames=list(CSV_COLUMNS), lineterminator="\n")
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
        out.append(f"  m = {a['m']:.6g}   M = {a['M']:.6g}   x_robust = {a['x_robust']:.6g}   "
                   f"uninformativeness = {a['uninformativeness']:.6g}")
        s = a["solver"]
        it = "" if s["iterations"] is None else f", {s['iterations']} iterations"
        out.append(f"  solver: {s['method']}{it}, max violation {s['max_violation']:.3g}, {s['seconds']:.3g} s")
        if a["estimates"]:
            w = max(len("source"), *(len(e["source"]) for e in a["estimates"]))
            out.append(f"  {'source':<{w}}  {'x':>12}  {'worst-case loss':>15}  in feasible set")
            for e in a["estimates"]:
                inside = "-" if e["in_feasible_set"] is None else ("yes" if e["in_feasible_set"] else "no")
                out.append(f"  {e['source']:<{w}}  {e['x']:>12.6g}  {e['worst_case_loss']:>15.6g}  {inside}")
        out.append("")
    return "\n".join(out)
