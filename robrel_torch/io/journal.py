"""The ``--resume`` journal of a report and atomic report writes.

A report ``FILE`` has the journal ``FILE.partial.jsonl`` (format ``robrel-journal/1``): its first
line is the header ``{"journal": "robrel-journal/1", "bundle_sha256": ..., "settings": {...}}``,
every other line ``{"entry": {...}}``, one finished report entry.  A journal is resumed only when
its header's bundle digest and settings equal the new run's; a torn last line (no final newline,
or not JSON) is dropped, so that entry is solved again.

Every file is written to a temporary ``.NAME.XXXX.tmp`` in the same folder, fsynced and renamed
over ``NAME``: a reader never sees a half-written report, and a failed write (disk full,
permission) leaves no file behind and raises :class:`OutputError` naming the file and the reason.
The folder must exist (a missing folder is an error naming it, never created) and the files get
the usual mode, ``0o666`` less the umask, like any file the user's shell would create.

One run at a time writes a report: :meth:`Journal.lock` takes an exclusive ``flock`` on ``.FILE.lock`` beside it
(held until :meth:`Journal.finish`, or until the process ends, however it ends).  A second ``robrel audit --json
FILE`` started meanwhile fails at once (:class:`OutputError`) instead of replacing the first run's journal under it
and deleting its temporary files.  Where ``fcntl`` does not exist (Windows) there is no lock.
"""

from __future__ import annotations

import json
import os
import secrets
from contextlib import suppress
from pathlib import Path
from typing import Callable, Sequence

from ..errors import InputDataError

__all__ = ["JOURNAL_FORMAT", "Journal", "JournalError", "OutputError", "atomic_write", "check_writable",
           "check_folder", "clean_temps"]

JOURNAL_FORMAT = "robrel-journal/1"


class OutputError(OSError):
    """An output file could not be written (the command exits 2, no partial file left)."""


class JournalError(InputDataError):
    """A journal that cannot be resumed: corrupted, or started for another bundle or other settings."""


def output_error(what: str, path: Path, exc: OSError) -> OutputError:
    """``cannot write WHAT PATH: REASON``."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    return OutputError(f"cannot write {what} {path}: {reason}")


def check_folder(folder: Path, what: str, path: Path) -> None:
    """:class:`OutputError` unless ``folder`` (where ``what`` ``path`` goes) is an existing folder: a
    missing one is named, never created; a file in its place is "not a folder"."""
    folder = Path(folder)
    try:
        if folder.is_dir():
            return
        blocker = next((p for p in (folder, *folder.parents) if p.exists()), None)
    except OSError as exc:
        raise output_error(what, path, exc) from exc
    if blocker is not None and not blocker.is_dir():
        raise OutputError(f"cannot write {what} {path}: {blocker} is not a folder")
    raise OutputError(f"cannot write {what} {path}: the folder {folder} does not exist (create it first)")


def _temp_in(path: Path) -> tuple[int, str]:
    """A new temporary file beside ``path``, mode ``0o666`` less the umask (``mkstemp`` would give ``0o600``)."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), str(tmp)
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {path}")


def _remove_quietly(path: str | None) -> None:
    if path is not None:
        try:
            os.unlink(path)
        except OSError:
            pass


def atomic_write(path: Path, text: str, what: str = "the output file") -> None:
    """Write ``text`` to a temporary file in ``path``'s folder, fsync it, rename it over ``path``.

    On any failure (disk full, permission, interruption) the temporary file is removed, ``path``
    is untouched, and an :class:`OutputError` names ``what``, the file and the reason.
    """
    check_folder(path.parent, what, path)
    tmp = None
    try:
        fd, tmp = _temp_in(path)
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        raise output_error(what, path, exc) from exc
    finally:
        _remove_quietly(tmp)


def check_writable(path: Path, what: str) -> None:
    """Fail (:class:`OutputError`) before any work when ``path``'s folder is missing, is not a folder, or
    cannot take a new file."""
    check_folder(path.parent, what, path)
    tmp = None
    try:
        fd, tmp = _temp_in(path)
        os.close(fd)
    except OSError as exc:
        raise output_error(what, path, exc) from exc
    finally:
        _remove_quietly(tmp)


def clean_temps(path: Path) -> None:
    """Remove the temporary files a killed :func:`atomic_write` of ``path`` left behind."""
    for q in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            q.unlink()
        except OSError:
            pass


class Journal:
    """The journal of the report ``report``: resume, record, write the report, clean up.

    Usage::

        journal = Journal(Path("r.json"), bundle_sha256, settings)
        journal.lock()                               # one run per report (load and start take it too)
        done = journal.load() if resume else {}      # audit name -> entry of a matching journal
        journal.start(kept_entries)                  # header + kept entries, then append mode
        journal.record(entry)                        # one line per finished entry (flushed)
        journal.close()
        journal.write_report(text)                   # atomic
        journal.finish()                             # the journal is removed
    """

    def __init__(self, report: Path, bundle_sha256: str, settings: dict, *,
                 check_entry: Callable[[dict], str | None] | None = None) -> None:
        """``check_entry``: what is wrong with an entry read back (``None``: nothing), e.g.
        :func:`~robrel_torch.io.report_entry.entry_problem`; a journal holding such an entry is not resumed."""
        self.report = Path(report)
        self.check_entry = check_entry
        self.path = self.report.with_name(self.report.name + ".partial.jsonl")
        self.header = {"journal": JOURNAL_FORMAT, "bundle_sha256": bundle_sha256, "settings": settings}
        self.lock_path = self.report.with_name(f".{self.report.name}.lock")
        self._file = None
        self._lock: int | None = None

    def lock(self) -> None:
        """Take the report's lock (see the module docstring); a no-op when held already.

        Raises:
            OutputError: another run holds it, or the lock file cannot be created.
        """
        if self._lock is not None:
            return
        try:
            import fcntl
        except ImportError:  # no flock on this platform: no lock
            return
        check_folder(self.report.parent, "the report", self.report)
        for _ in range(100):  # the file may be removed by its holder between our open and our flock: retry
            try:
                fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o666)
            except OSError as exc:
                raise output_error("the report's lock", self.lock_path, exc) from exc
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise OutputError(f"cannot write the report {self.report}: another robrel run is writing it (it "
                                  f"holds {self.lock_path}); wait for it to finish, or give another --json") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.lock_path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self._lock = fd
                return
            os.close(fd)
        raise OutputError(f"cannot write the report {self.report}: its lock {self.lock_path} keeps changing")

    def unlock(self) -> None:
        """Release the lock (removing its file first, while still held); safe to call twice."""
        if self._lock is None:
            return
        with suppress(FileNotFoundError):
            self.lock_path.unlink()
        os.close(self._lock)
        self._lock = None

    def load(self) -> dict[str, dict]:
        """The entries of the journal on disk by audit name (``{}`` when there is none).

        Raises :class:`JournalError` when it is corrupted or was started for another bundle or settings.
        """
        self.lock()
        try:
            return self._entries()
        except JournalError:
            self.unlock()  # this run stops here
            raise

    def _entries(self) -> dict[str, dict]:
        if not self.path.exists():
            return {}
        try:
            text = self.path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise JournalError(f"{self.path}: not UTF-8 text (corrupted journal; delete it or run without "
                               "--resume)") from None
        records = _parse_lines(text, self.path)
        if not records:
            return {}
        self._check_header(records[0][1])
        entries = {}
        for line, rec in records[1:]:
            if not (isinstance(rec, dict) and isinstance(rec.get("entry"), dict) and "audit" in rec["entry"]):
                continue  # not an entry line: its audit is solved again
            problem = None if self.check_entry is None else self.check_entry(rec["entry"])
            if problem:
                raise JournalError(f"{self.path} line {line}: not a report entry ({problem}; corrupted journal; "
                                   "delete it or run without --resume)")
            entries[rec["entry"]["audit"]] = rec["entry"]
        return entries

    def _check_header(self, head) -> None:
        if not isinstance(head, dict) or head.get("journal") != JOURNAL_FORMAT:
            raise JournalError(f"{self.path} line 1: not a robrel journal (expected \"journal\": "
                               f"\"{JOURNAL_FORMAT}\")")
        if head.get("bundle_sha256") != self.header["bundle_sha256"]:
            raise JournalError(f"refusing to resume: the bundle changed since the journal {self.path} was started "
                               "(delete the journal or run without --resume)")
        if head.get("settings") != self.header["settings"]:
            raise JournalError(
                f"refusing to resume: the settings changed since the journal {self.path} was started "
                f"(journal {json.dumps(head.get('settings'), sort_keys=True)}, now "
                f"{json.dumps(self.header['settings'], sort_keys=True)}; delete the journal or run without --resume)")

    def start(self, entries: Sequence[dict] = ()) -> None:
        """(Re)write the journal as the header and ``entries`` (atomically), then open it for :meth:`record`."""
        self.lock()
        clean_temps(self.report)
        clean_temps(self.path)
        lines = [json.dumps(self.header)] + [json.dumps({"entry": e}) for e in entries]
        atomic_write(self.path, "\n".join(lines) + "\n", "the journal")
        try:
            self._file = open(self.path, "a", encoding="utf-8")
        except OSError as exc:
            raise output_error("the journal", self.path, exc) from exc

    def record(self, entry: dict) -> None:
        """Append one finished entry (a line, flushed)."""
        try:
            self._file.write(json.dumps({"entry": entry}) + "\n")
            self._file.flush()
        except OSError as exc:
            raise output_error("the journal", self.path, exc) from exc

    def close(self) -> None:
        """Close the journal file (kept on disk for ``--resume``); safe to call twice."""
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass
            self._file = None

    def write_report(self, text: str) -> None:
        """Write the report atomically (:func:`atomic_write`)."""
        atomic_write(self.report, text, "the report")

    def finish(self) -> None:
        """Remove the journal: the report is written; then release the lock."""
        self.close()
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        self.unlock()


def _parse_lines(text: str, path: Path) -> list[tuple[int, object]]:
    """The JSON records of a journal's text with their 1-based line numbers; a torn last line is dropped (the
    header never is)."""
    lines = text.split("\n")
    complete = text.endswith("\n")
    body = lines[:-1] if complete else lines  # the last piece is torn when there is no final newline
    parsed = []
    for i, line in enumerate(body):
        if not line.strip():
            continue
        try:
            parsed.append((i + 1, json.loads(line)))
        except json.JSONDecodeError:
            if i == len(body) - 1:
                break  # a torn last line is redone
            raise JournalError(f"{path} line {i + 1}: not a journal line (corrupted journal; delete it or run "
                               "without --resume)") from None
    if not complete and parsed and len(parsed) == len([b for b in body if b.strip()]):
        parsed = parsed[:-1] if len(parsed) > 1 else parsed  # unterminated last line: redo it
    return parsed
