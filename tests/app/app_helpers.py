"""Helpers of the command tests: run ``main`` and capture its output, edit a bundle's files."""

import os

import torch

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


def _tetrahedron_bundle(path):
    """The paper's appendix C example as a bundle: theta in [-1, 1]^3 with theta_0 + theta_1 + theta_2 >= 1, from a
    trajectory comparison of a state with features (1, 1, 1) over one with (0, 0, 0); H = 1, A = 1."""
    from robrel_torch.io import BundleSpec, trajectory_id, write_bundle

    phi = torch.tensor([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [0, 0, 0]], dtype=torch.float64)
    st = torch.tensor([[3], [4]])
    return write_bundle(path, BundleSpec(
        environments={}, application={"kind": "reward", "loss": "linf"}, datasets={"probe": (st, torch.zeros_like(st))},
        preferences=[{"preferred": trajectory_id("probe", 0), "rejected": trajectory_id("probe", 1), "t": -1.0}],
        features=phi.reshape(1, 5, 1, 3), lower=-1.0, upper=1.0, shape=(1, 5, 1),
        reward_models={"models/center.csv": torch.zeros(3), "models/vertex.csv": torch.ones(3)}))


def interrupt_after(monkeypatch, n):
    """``solve_audits`` patched (through ``monkeypatch``) to raise KeyboardInterrupt once ``n`` entries are
    journaled: a killed run."""
    import robrel_torch.io.named_audits as batch
    real = batch.solve_audits

    def fake(*a, on_entry=None, **k):
        count = [0]

        def wrapped(e):
            on_entry(e)
            count[0] += 1
            if count[0] >= n:
                raise KeyboardInterrupt
        return real(*a, on_entry=wrapped, **k)
    monkeypatch.setattr(batch, "solve_audits", fake)
