"""robrel_torch.io.bundle_paths: files a bundle names stay inside it; the digest covers every file."""

import hashlib
import os

import pytest

from robrel_torch.errors import InputDataError
from robrel_torch.io.bundle_paths import bundle_digest, fixed_file, resolve_in_bundle


@pytest.fixture
def bundle(tmp_path):
    root = tmp_path / "b"
    (root / "sub").mkdir(parents=True)
    (root / "sub" / "t.csv").write_text("x\n")
    (tmp_path / "outside.csv").write_text("secret\n")
    return root


def test_resolve_inside(bundle):
    assert resolve_in_bundle(bundle, "sub/t.csv", "environment.main.transitions") == (bundle / "sub" / "t.csv").resolve()
    assert resolve_in_bundle(bundle, "sub/../sub/t.csv", "k") == (bundle / "sub" / "t.csv").resolve()


@pytest.mark.parametrize("rel,msg", [
    ("../outside.csv", "leaves the bundle directory"),
    ("sub/missing.csv", "file 'sub/missing.csv' not found in the bundle"),
    ("sub", r"not found in the bundle \(it is a directory\)"),
    ("a\x00b", "NUL character"),
    ("", "expected a non-empty string"),
])
def test_resolve_errors_name_the_key(bundle, rel, msg):
    with pytest.raises(InputDataError, match=rf"^bundle\.toml: reward\.features: .*{msg}"):
        resolve_in_bundle(bundle, rel, "reward.features")


def test_resolve_absolute_and_symlink_out(bundle, tmp_path):
    with pytest.raises(InputDataError, match="is absolute"):
        resolve_in_bundle(bundle, str(tmp_path / "outside.csv"), "k")
    os.symlink(tmp_path / "outside.csv", bundle / "link.csv")
    with pytest.raises(InputDataError, match="leaves the bundle directory"):
        resolve_in_bundle(bundle, "link.csv", "k")
    os.symlink(bundle / "loop", bundle / "loop")
    # Python < 3.13 raises RuntimeError for a loop, later versions OSError: both become an InputDataError
    with pytest.raises(InputDataError, match=r"^bundle\.toml: k: path 'loop': (symlink loop|invalid path)"):
        resolve_in_bundle(bundle, "loop", "k")


def test_fixed_file(bundle, tmp_path):
    assert fixed_file(bundle, "policies.csv") is None
    (bundle / "policies.csv").write_text("x\n")
    assert fixed_file(bundle, "policies.csv") == (bundle / "policies.csv").resolve()
    os.symlink(tmp_path / "outside.csv", bundle / "preferences.csv")
    with pytest.raises(InputDataError, match=r"^preferences\.csv: the file leaves the bundle directory"):
        fixed_file(bundle, "preferences.csv")


def test_digest_equals_an_independent_sha256(bundle):
    (bundle / "bundle.toml").write_bytes(b"format = 1\n")
    (bundle / "__pycache__").mkdir()
    (bundle / "__pycache__" / "x.pyc").write_bytes(b"ignored")
    h = hashlib.sha256()
    for rel in ("bundle.toml", "sub/t.csv"):  # sorted relative paths; NUL-separated path and content
        h.update(rel.encode() + b"\0" + (bundle / rel).read_bytes() + b"\0")
    assert bundle_digest(bundle) == h.hexdigest()
    before = bundle_digest(bundle)
    (bundle / "sub" / "t.csv").write_text("y\n")
    assert bundle_digest(bundle) != before
    (bundle / "sub" / "t.csv").write_text("x\n")
    assert bundle_digest(bundle) == before
    (bundle / "sub" / "t.csv").rename(bundle / "sub" / "u.csv")  # same content, other name
    assert bundle_digest(bundle) != before
