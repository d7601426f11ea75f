"""The CSV reader's hint for a file a spreadsheet saved with another delimiter (semicolons, tabs)."""

import pytest

from robrel_torch import InputDataError
from robrel_torch.io import read_bundle
from robrel_torch.io.csv_table import read_table

from robrel_torch.app.cli import main


@pytest.mark.parametrize("delimiter,name", [(";", "semicolons"), ("\t", "tabs")])
def test_another_delimiter_gets_a_hint(tmp_path, delimiter, name):
    f = tmp_path / "preferences.csv"
    f.write_text(delimiter.join(["preferred", "rejected", "t"]) + "\n" + delimiter.join(["a", "b", "0,5"]) + "\n")
    with pytest.raises(InputDataError) as info:
        read_table(f, "preferences.csv", ("preferred", "rejected"), ("t",))
    assert str(info.value) == ("preferences.csv row 1: missing column(s) 'preferred', 'rejected'; expected columns "
                               f"preferred, rejected (the header row is separated by {name}: bundle CSV files are "
                               "comma-separated; save the file as CSV with ',' as the delimiter)")


def test_no_hint_for_a_plain_missing_column(tmp_path):
    f = tmp_path / "preferences.csv"
    f.write_text("preferred,t\na,0\n")
    with pytest.raises(InputDataError) as info:
        read_table(f, "preferences.csv", ("preferred", "rejected"), ("t",))
    assert str(info.value).endswith("missing column(s) 'rejected'; expected columns preferred, rejected")


def test_the_command_shows_the_hint(problem, capsys):
    prefs = problem.path / "preferences.csv"
    prefs.write_text(prefs.read_text().replace(",", ";"))
    with pytest.raises(InputDataError, match="separated by semicolons"):
        read_bundle(problem.path)
    rc = main(["validate", str(problem.path)])
    err = capsys.readouterr().err
    assert rc == 2 and err.strip().splitlines()[-1].startswith("robrel: error: preferences.csv row 1: missing column")
    assert "separated by semicolons" in err


@pytest.mark.skipif(not hasattr(__import__("os"), "mkfifo"), reason="no FIFOs on this platform")
def test_a_fifo_is_refused_not_read_forever(tmp_path):
    """A FIFO named preferences.csv (no writer) made `robrel validate` wait forever in read_bytes."""
    import os

    os.mkfifo(tmp_path / "preferences.csv")
    with pytest.raises(InputDataError) as info:
        read_table(tmp_path / "preferences.csv", "preferences.csv", ("preferred", "rejected"))
    assert str(info.value) == ("preferences.csv: not a regular file (a FIFO, socket or device), expected a CSV "
                               "file")
    (tmp_path / "d.csv").mkdir()
    with pytest.raises(InputDataError, match="^d.csv: is a directory, expected a CSV file$"):
        read_table(tmp_path / "d.csv", "d.csv", ("a",))
