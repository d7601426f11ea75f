"""The family benchmark's median when some LP solves ran past their limit (ratios ``">x"``, lower bounds)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from bench_families import median_with_bounds, size_summary  # noqa: E402


def test_bounds_ranked_above_the_middle_leave_an_exact_median():
    # the (20, 200, 5) run of 2026-12-24: two LPs past their limit, both above the middle family
    vals = [39.7, ">373.3", 45.4, 18.2, ">70.8", 1801.2, 18.9]
    assert median_with_bounds(vals) == pytest.approx(45.4)


def test_a_bound_at_or_below_the_middle_makes_it_a_lower_bound():
    assert median_with_bounds([10.0, ">20.0", 30.0]) == ">20.0"
    assert median_with_bounds([">5.0", 20.0, 30.0]) == ">20.0"
    assert median_with_bounds([1.0, 2.0, ">3.0", 4.0]) == ">2.5"


def test_numbers_alone_give_the_usual_median():
    assert median_with_bounds([3.0, 1.0, 2.0]) == 2.0
    assert median_with_bounds([4.0, 1.0, 3.0, 2.0]) == 2.5
    assert median_with_bounds([None, 2.0]) == 2.0
    assert median_with_bounds([None]) is None


def test_the_size_summary_reports_the_median_over_every_family():
    rows = [{"family": f, "default": {"vs_lp": v}} for f, v in
            [("a", 39.7), ("b", ">373.3"), ("c", 45.4), ("d", 18.2), ("e", ">70.8"), ("f", 1801.2), ("g", 18.9)]]
    out = size_summary(rows, "auto")["default_vs_lp"]
    assert out["median_all"] == pytest.approx(45.4) and out["median"] == pytest.approx(39.7)  # numbers only
    assert out["worst"] == pytest.approx(18.2) and out["worst_family"] == "d"
    assert out["bounds"] == {"b": ">373.3", "e": ">70.8"}


def test_a_row_prints_the_host_bandwidth_before_each_side():
    from bench_families import _bandwidths, fmt

    row = {"family": "optimal", "S": 50, "A": 4, "H": 10, "storage": "SparseTransitions", "default_method": "pdhg",
           "lp": {"seconds": 2.0}, "pdhg_auto": {"seconds": 0.5, "iterations": 100, "err_over_H": 1e-3,
                                                  "dual_bound_valid": True, "vs_lp": 4.0},
           "copy_GBps": {"before_lp": 38.14, "before_pdhg": 19.02}}
    line = fmt(row, "auto")
    assert line.endswith(" | copy GB/s before LP 38.1, before PDHG 19.0")
    del row["copy_GBps"]
    assert "copy GB/s" not in fmt(row, "auto") and _bandwidths(None) == ""


def test_the_probe_measures_this_host():
    from bench_families import host_bandwidth

    assert 0.01 < host_bandwidth("cpu") < 10_000  # GB/s: a real copy, a plausible figure
