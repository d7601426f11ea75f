"""Helpers of the command tests: run ``main`` and capture its output, edit a bundle's files."""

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
