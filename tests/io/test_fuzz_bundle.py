"""Fuzzing the bundle readers: random bytes and random mutations of valid bundles.

``read_bundle`` (and ``robrel validate``) must raise only ``InputDataError`` (exit status 2
for the command, never an internal error) and must never write.  The number of generated
inputs per test is ``ROBREL_FUZZ_EXAMPLES`` (CI default below); ``benchmarks/fuzz_readers.py``
runs >= 10,000 and prints the counts.  With ``ROBREL_FUZZ_REPORT=FILE`` the counts (inputs,
outcomes by exception type) are written to FILE as JSON at the end of the module.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import io
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robrel_torch.app.cli import main
from robrel_torch.errors import InputDataError
from robrel_torch.io import BundleSpec, read_bundle, trajectory_id, write_bundle
from robrel_torch.testing import random_mdp, random_policy, sample_trajectories

from conftest import Problem

N = int(os.environ.get("ROBREL_FUZZ_EXAMPLES", "0")) or None
FUZZ = settings(max_examples=N or 700, deadline=None, derandomize=N is None, database=None,
                suppress_health_check=list(HealthCheck))
COUNTS: collections.Counter = collections.Counter()
PKG = Path(__file__).resolve().parents[2] / "robrel_torch"


# ---------------------------------------------------------------------------------------- base bundles
@functools.lru_cache(maxsize=None)
def _bases() -> tuple[Path, ...]:
    torch.set_num_threads(1)
    root = Path(tempfile.mkdtemp(prefix="robrel-fuzz-"))
    tab = Problem(root / "tabular").path
    feat = Problem(root / "features", features=True, audits=("x",)).path
    # a stationary environment with an initial law, state features, a solver table
    g = torch.Generator().manual_seed(3)
    env = random_mdp(3, 2, 2, generator=g)
    pi = random_policy(3, 2, 2, generator=g)
    s, a = sample_trajectories(env, pi, 4, generator=g)
    small = write_bundle(root / "small", BundleSpec(
        environments={"e": env}, policies={"pi": pi}, datasets={"d": (s, a)},
        preferences=[{"preferred": trajectory_id("d", 0), "rejected": trajectory_id("d", 1)}],
        application={"policy1": "pi", "policy2": "d", "environment": "e"}, solver={"method": "lp", "iterations": 10}))
    stat = small / "env_e.csv"
    lines = stat.read_text().splitlines()
    stat.write_text("state,action,next_state,prob\n" + "".join(
        ",".join(x.split(",")[1:]) + "\n" for x in lines[1:] if x.startswith("0,")))
    man = small / "bundle.toml"
    man.write_text(man.read_text().replace("initial_state = ", "initial = [[0, 0.5], [1, 0.5]]\n# "))
    read_bundle(small)  # still valid
    for p in (tab, feat, small):
        read_bundle(p)
    return tab, feat, small, root


def _snapshot(root: Path) -> dict:
    out = {}
    for p in sorted(root.rglob("*")):
        st_ = p.lstat()
        out[p.relative_to(root).as_posix()] = (st_.st_size, st_.st_mtime_ns, p.is_symlink())
    return out


# ---------------------------------------------------------------------------------------- mutations
CELL_VALUES = st.one_of(
    st.sampled_from(["", " ", "nan", "NaN", "inf", "-inf", "1e400", "-1", "-0", "0.5", "1.0", "3", "1e3",
                     "99999999999999999999999999", str(2 ** 63), "-9223372036854775809", "0x1f", "１", "٣",
                     "True", "None", "..", "../x", "\"", "'", "a,b", "\n", "\r", "\ufeff", "\x00", "\u00e9"]),
    st.integers(-10 ** 30, 10 ** 30).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=12),
)
TOML_VALUES = st.one_of(
    st.sampled_from(["0", "-1", "1", "2", "3", "1000000000", "99999999999999999999", "1e400", "nan", "inf",
                     "-inf", "true", "\"\"", "\"x\"", "[]", "[[]]", "[1, 2]", "{}", "{ a = 1 }", "\"../bundle.toml\"",
                     "\"/etc/passwd\"", "\"..\"", "\".\"", "\"models\"", "\"\\u0000\"", "\"" + "a" * 300 + "\"",
                     "\"env_main.csv\"", "\"policies.csv\"", "\"trajectories.csv\"", "\"pi1\"", "\"logs\"",
                     "\"lp\"", "\"pdsm\"", "1979-05-27", "[[0, 1.0]]", "[[0, 0.5], [0, 0.5]]", "[0.0, 1.0]",
                     "0.5", "-0.0", "1e-320", "[\"models/r.csv\"]", "[0.1, \"x\"]"]),
    st.integers(-10 ** 20, 10 ** 20).map(str),
    st.text(max_size=10).map(json.dumps),
)


def _files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file() and not p.is_symlink())


def _csv_mutation(data, lines: list[str]) -> list[str]:
    kind = data.draw(st.sampled_from(["delete", "duplicate", "swap", "cell", "rename", "drop_col", "add_col",
                                      "truncate", "empty", "header_only", "blank", "quote"]))
    if not lines:
        return ["x"]
    i = data.draw(st.integers(0, len(lines) - 1))
    j = data.draw(st.integers(0, len(lines) - 1))
    if kind == "delete":
        del lines[i]
    elif kind == "duplicate":
        lines.insert(i, lines[j])
    elif kind == "swap":
        lines[i], lines[j] = lines[j], lines[i]
    elif kind in ("cell", "rename"):
        row = 0 if kind == "rename" else i
        cells = lines[row].split(",")
        c = data.draw(st.integers(0, len(cells) - 1))
        cells[c] = data.draw(CELL_VALUES if kind == "cell" else st.sampled_from(
            ["", "State", " state", "step", "prob", "f0", "f1", "f7", "audit", "t", "x", "weight", "reward"]))
        lines[row] = ",".join(cells)
    elif kind == "drop_col":
        c = data.draw(st.integers(0, len(lines[0].split(",")) - 1))
        lines = [",".join(x for k, x in enumerate(ln.split(",")) if k != c) for ln in lines]
    elif kind == "add_col":
        name = data.draw(st.sampled_from(["extra", "t", "audit", "step", "f3", "state", ""]))
        val = data.draw(CELL_VALUES)
        lines = [lines[0] + "," + name] + [ln + "," + val for ln in lines[1:]]
    elif kind == "truncate":
        text = "\n".join(lines)
        cut = data.draw(st.integers(0, len(text)))
        lines = text[:cut].split("\n")
    elif kind == "empty":
        lines = []
    elif kind == "header_only":
        lines = lines[:1]
    elif kind == "blank":
        lines.insert(i, data.draw(st.sampled_from(["", ",,,", " ", ",", "\t"])))
    else:
        cells = lines[i].split(",")
        c = data.draw(st.integers(0, len(cells) - 1))
        cells[c] = data.draw(st.sampled_from(['"' + cells[c], '"' + cells[c] + '"', cells[c] + '"x',
                                              '"a""b"', '"\n"']))
        lines[i] = ",".join(cells)
    return lines


def _toml_mutation(data, lines: list[str]) -> list[str]:
    kind = data.draw(st.sampled_from(["value", "value", "key", "delete", "duplicate", "garbage", "table",
                                      "insert"]))
    i = data.draw(st.integers(0, max(len(lines) - 1, 0)))
    if not lines:
        return ["x = 1"]
    line = lines[i]
    if kind == "value" and "=" in line:
        lines[i] = line.split("=", 1)[0] + "= " + data.draw(TOML_VALUES)
    elif kind == "key" and "=" in line:
        lines[i] = data.draw(st.sampled_from(["horizon", "states", "actions", "format", "t", "expert", "foo",
                                              "environment", "transitions", "initial", "initial_state", "lower",
                                              "upper", "features", "estimates", "reward_models", "method",
                                              "\"a b\"", "a.b", "1", "iterations", "step_size", "radius"])) \
            + " =" + line.split("=", 1)[1]
    elif kind == "delete":
        del lines[i]
    elif kind == "duplicate":
        lines.insert(i, line)
    elif kind == "garbage":
        lines[i] = data.draw(st.text(max_size=20))
    elif kind == "table":
        lines.insert(i, data.draw(st.sampled_from(["[reward]", "[[demonstration]]", "[solver]", "[environment]",
                                                   "[environment.x]", "[[policy_comparison]]", "[application]",
                                                   "[[application]]", "[reward.features]", "[x]"])))
    else:
        key = data.draw(st.sampled_from(["features", "lower", "upper", "transitions", "initial", "t",
                                         "reward_models", "estimates", "method", "iterations", "environment",
                                         "step_size", "radius", "policy1"]))
        lines.insert(i, f"{key} = {data.draw(TOML_VALUES)}")
    return lines


def _mutate(data, root: Path, outside: Path) -> str:
    try:
        return _mutate1(data, root, outside)
    except (OSError, UnicodeError):  # an earlier mutation made this one impossible (a directory...)
        return "skipped"


def _mutate1(data, root: Path, outside: Path) -> str:
    files = _files(root)
    kind = data.draw(st.sampled_from(["bytes", "csv", "csv", "csv", "toml", "toml", "bom", "latin1", "path",
                                      "symlink", "remove", "directory", "crlf"]))
    if kind in ("toml", "path"):
        f = root / "bundle.toml"
    else:
        f = data.draw(st.sampled_from(files)) if files else root / "bundle.toml"
    if kind == "bytes":
        f.write_bytes(data.draw(st.binary(max_size=200)))
    elif kind == "csv":
        if f.suffix != ".csv":
            f = data.draw(st.sampled_from([p for p in files if p.suffix == ".csv"] or [f]))
        try:
            text = f.read_text(encoding="utf-8")
        except (UnicodeDecodeError, IsADirectoryError):
            text = ""
        f.write_text("\n".join(_csv_mutation(data, text.split("\n"))), encoding="utf-8", newline="")
    elif kind == "toml":
        try:
            text = f.read_text(encoding="utf-8")
        except (UnicodeDecodeError, FileNotFoundError, IsADirectoryError):
            text = ""
        f.write_text("\n".join(_toml_mutation(data, text.split("\n"))), encoding="utf-8")
    elif kind == "bom":
        f.write_bytes(b"\xef\xbb\xbf" + f.read_bytes())
    elif kind == "latin1":
        raw = f.read_bytes()
        k = data.draw(st.integers(0, len(raw)))
        f.write_bytes(raw[:k] + data.draw(st.sampled_from([b"\xe9", b"\xff\xfe", b"\x80", b"\xc3", b"\x00"])) + raw[k:])
    elif kind == "path":
        text = f.read_text(encoding="utf-8") if f.is_file() else ""
        target = data.draw(st.sampled_from(["../outside/env.csv", "../../etc/passwd", "/etc/passwd",
                                            str(outside / "env.csv"), "models/../../outside/env.csv", "models",
                                            "missing.csv", "link_out.csv", "./env_main.csv", "", " ", "~/x.csv",
                                            "env_main.csv\\u0000", "a" * 5000, "loop.csv", "bundle.toml"]))
        if target == "link_out.csv":
            os.symlink(outside / "env.csv", root / "link_out.csv")
        if target == "loop.csv":
            os.symlink(root / "loop.csv", root / "loop.csv")
        new, n = re.subn(r'"[^"\n]*\.csv"', lambda m: json.dumps(target).replace("\\\\u0000", "\\u0000"),
                         text, count=data.draw(st.integers(1, 3)))
        f.write_text(new if n else text + f'\n[reward]\nfeatures = "{target}"\n', encoding="utf-8")
    elif kind == "symlink":
        name = data.draw(st.sampled_from(["trajectories.csv", "policies.csv", "preferences.csv", "env_main.csv",
                                          "bundle.toml", "models"]))
        p = root / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()
        os.symlink(data.draw(st.sampled_from([outside / "env.csv", outside, root / "nowhere", p])), p)
    elif kind == "remove":
        f.unlink()
    elif kind == "directory":
        f.unlink()
        f.mkdir()
    else:
        f.write_bytes(f.read_bytes().replace(b"\n", data.draw(st.sampled_from([b"\r\n", b"\r", b"\n\n"]))))
    return kind


def _fresh(data):
    tab, feat, small, _ = _bases()
    base = data.draw(st.sampled_from([tab, feat, small]))
    work = Path(tempfile.mkdtemp(prefix="robrel-fuzz-case-"))
    outside = work / "outside"
    outside.mkdir()
    (outside / "env.csv").write_text("step,state,action,next_state,prob\n0,0,0,0,1.0\n")
    root = work / "bundle"
    shutil.copytree(base, root, symlinks=True)
    return work, root, outside


def _check_read(root: Path, work: Path) -> str:
    before = _snapshot(work)
    try:
        read_bundle(root)
        outcome = "ok"
    except InputDataError as exc:
        assert str(exc), "an InputDataError without a message"
        outcome = "InputDataError"
    assert _snapshot(work) == before, "the reader wrote something"
    return outcome


@FUZZ
@given(data=st.data())
def test_fuzz_read_bundle_mutations(data):
    work, root, outside = _fresh(data)
    try:
        for _ in range(data.draw(st.integers(1, 3))):
            COUNTS["mutation:" + _mutate(data, root, outside)] += 1
        outcome = _check_read(root, work)
        COUNTS["inputs"] += 1
        COUNTS[f"read_bundle:{outcome}"] += 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


@FUZZ
@given(data=st.data())
def test_fuzz_read_bundle_random_bytes(data):
    """Every file of a valid bundle replaced (one at a time or all) by random bytes or text."""
    work, root, outside = _fresh(data)
    try:
        files = _files(root)
        chosen = data.draw(st.lists(st.sampled_from(files), min_size=1, max_size=len(files), unique=True))
        for f in chosen:
            raw = data.draw(st.one_of(st.binary(max_size=300), st.text(max_size=300).map(lambda s: s.encode())))
            if data.draw(st.booleans()):  # keep a plausible header so the row parser is exercised
                raw = f.read_bytes().split(b"\n", 1)[0] + b"\n" + raw
            f.write_bytes(raw)
        outcome = _check_read(root, work)
        COUNTS["inputs"] += 1
        COUNTS[f"read_bundle:{outcome}"] += 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


@settings(FUZZ, max_examples=max((N or 700) // 5, 20))
@given(data=st.data())
def test_fuzz_validate_command(data):
    """``robrel validate`` on a mutated bundle: exit 0 or 2, one line, never an internal error."""
    work, root, outside = _fresh(data)
    try:
        for _ in range(data.draw(st.integers(1, 2))):
            _mutate(data, root, outside)
        before = _snapshot(work)
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main(["validate", str(root)])
        assert _snapshot(work) == before
        assert rc in (0, 2), (rc, err.getvalue())
        assert "internal error" not in err.getvalue(), err.getvalue()
        if rc == 2:
            last = err.getvalue().strip().splitlines()[-1]
            assert last.startswith("robrel: error: ")
        COUNTS["inputs"] += 1
        COUNTS[f"validate:exit {rc}"] += 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


#: ``validate --feasibility`` solves an LP per audit: mutated bundles larger than this many LP variables are
#: counted, not solved (the base bundles have a few hundred).
FEASIBILITY_LP_LIMIT = 5_000


def _contradict(data, root: Path) -> None:
    """Ask one preference for a return gap no reward in the box gives (its ``t``, when it has one)."""
    f = root / "preferences.csv"
    lines = f.read_text(encoding="utf-8").split("\n")
    header = lines[0].split(",")
    rows = [i for i, line in enumerate(lines) if i and line.strip()]
    if "t" in header and rows:
        i = data.draw(st.sampled_from(rows))
        cells = lines[i].split(",")
        cells[header.index("t")] = data.draw(st.sampled_from(["-1000", "-50", "-7.5"]))
        lines[i] = ",".join(cells)
        f.write_text("\n".join(lines), encoding="utf-8")


@settings(FUZZ, max_examples=max((N or 700) // 10, 20))
@given(data=st.data())
def test_fuzz_validate_feasibility(data):
    """``robrel validate --feasibility`` on a mutated bundle: exit 0, 1 (an empty feasible set, said in the
    audit's line and in the last stderr line) or 2 (one error line); never an internal error, never a write."""
    from robrel_torch.solvers.lp import lp_size

    work, root, outside = _fresh(data)
    try:
        if data.draw(st.booleans()):
            _contradict(data, root)
        for _ in range(data.draw(st.integers(0, 2))):
            _mutate(data, root, outside)
        try:
            sizes = [lp_size(fs) for fs in read_bundle(root).audits.values()]
        except InputDataError:
            sizes = []
        if sizes and max(sizes) > FEASIBILITY_LP_LIMIT:
            COUNTS["validate --feasibility:too large"] += 1
            return
        before = _snapshot(work)
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main(["validate", str(root), "--feasibility"])
        assert _snapshot(work) == before
        assert rc in (0, 1, 2), (rc, err.getvalue())
        assert "internal error" not in err.getvalue(), err.getvalue()
        lines = err.getvalue().strip().splitlines()
        if rc == 2:
            assert lines[-1].startswith("robrel: error: ")
        elif rc == 1:
            assert " -- EMPTY feasible set: " in out.getvalue()
            assert lines[-1].startswith("robrel: ") and " failed the feasibility check: " in lines[-1]
        else:
            assert out.getvalue().count(" -- feasible (Slater slack ") == len(sizes)
        COUNTS["inputs"] += 1
        COUNTS[f"validate --feasibility:exit {rc}"] += 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


@pytest.fixture(scope="module", autouse=True)
def _report():
    yield
    path = os.environ.get("ROBREL_FUZZ_REPORT")
    if path:
        Path(path).write_text(json.dumps(dict(COUNTS), indent=2, sort_keys=True) + "\n")
    shutil.rmtree(_bases()[-1], ignore_errors=True)


# ---------------------------------------------------------------------------------------- the package never executes data
def _package_sources() -> list[tuple[Path, str]]:
    return [(p, p.read_text(encoding="utf-8")) for p in sorted(PKG.rglob("*.py"))]


def test_no_eval_exec_pickle():
    """No eval/exec/__import__, no pickle-like module used, and np.load only with allow_pickle=False."""
    serializers = r"(pickle|cPickle|dill|marshal|shelve|joblib)"
    bad = re.compile(r"(?<![.\w])(eval|exec)\s*\(|__import__\s*\(|allow_pickle\s*=\s*True|"
                     rf"\bimport\s+{serializers}\b|\bfrom\s+{serializers}\b|\b{serializers}\.\w")
    hits = []
    for p, text in _package_sources():
        for k, line in enumerate(text.splitlines(), 1):
            code = line.split("#", 1)[0]
            if bad.search(code) or ("np.load(" in code and "allow_pickle=False" not in code):
                hits.append(f"{p.relative_to(PKG)}:{k}: {line.strip()}")
    assert not hits, hits


def test_torch_load_only_weights_only():
    for p, text in _package_sources():
        for m in re.finditer(r"torch\.load\s*\(", text):
            call = text[m.start():text.find(")", m.start()) + 1]
            assert "weights_only=True" in call, f"{p}: {call}"
