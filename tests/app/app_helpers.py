"""Helpers of the command tests: run ``main`` and capture its output, edit a bundle's files."""

import functools
import os

from robrel_torch.app.cli import main


def run(capsys, *argv):
    rc = main(list(map(str, argv)))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _sub(path, name, old, new, count=1):
    f = path / name
    text = f.read_text()
    assert old in text, (name, old)
    f.write_text(text.replace(old, new, count))


def _csv_edit(path, name, fn):
    f = path / name
    lines = f.read_text().splitlines()
    f.write_text("\n".join(fn(lines)) + "\n")


def _set_cell(row, col, value):
    def fn(lines):
        header = lines[0].split(",")
        cells = lines[row - 1].split(",")
        cells[header.index(col)] = value
        lines[row - 1] = ",".join(cells)
        return lines
    return fn


def _symlink_out(p):
    outside = p.parent / "outside.csv"
    outside.write_text((p / "env_main.csv").read_text())
    (p / "env_main.csv").unlink()
    os.symlink(outside, p / "env_main.csv")




@functools.lru_cache(maxsize=None)
def solve_audits_runs(method: str) -> bool:
    """Whether ``io.named_audits.solve_audits`` runs ``method`` (checked on a tiny audit).

    Until the one-pipeline change of issue 13 lands, ``solve_audits`` hard-codes PDSM for every
    method but the LP, so ``robrel audit --method pdhg`` reports an error per audit there; the
    tests that need it are strict ``xfail`` on this probe, and run for real once it holds.
    """
    import torch

    from robrel_torch.io.named_audits import solve_audits
    from robrel_torch.model.feasible_set import FeasibleSet
    from robrel_torch.model.rewards import RewardSpace
    from robrel_torch.solvers.table import SOLVERS

    space = RewardSpace.tabular(1, 1, 1, lower=0.0, upper=1.0)
    c = torch.ones(1, 1, 1, dtype=torch.float64)
    config = SOLVERS[method].config_type()
    entry, = solve_audits([("probe", FeasibleSet(space))], c, method=method, config=config)
    return entry.get("solver", {}).get("method") == method


def needs_solve_audits(method: str):
    """Strict ``xfail`` while ``solve_audits`` cannot run ``method`` (see :func:`solve_audits_runs`)."""
    import pytest

    return pytest.mark.xfail(not solve_audits_runs(method), strict=True,
                             reason=f"io.named_audits.solve_audits does not run method {method!r} yet")
