"""robrel_torch.text.cache: content-hash keys, shards and index on disk, clear errors for a broken cache."""

import hashlib
import json

import numpy as np
import pytest
import torch

from robrel_torch.errors import InputDataError
from robrel_torch.text.cache import EmbeddingCache, default_cache_dir, text_key


def test_text_key_is_sha256_of_id_nul_text():
    want = hashlib.sha256(b"feat\x00hello").hexdigest()
    assert text_key("feat", "hello") == want
    # the separator keeps ("ab", "c") and ("a", "bc") apart
    assert text_key("ab", "c") != text_key("a", "bc")


def test_default_cache_dir_precedence(monkeypatch, tmp_path):
    monkeypatch.setenv("ROBREL_CACHE_DIR", str(tmp_path / "r"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert default_cache_dir() == tmp_path / "r"
    monkeypatch.delenv("ROBREL_CACHE_DIR")
    assert default_cache_dir() == tmp_path / "x" / "robrel_torch" / "embeddings"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "h"))
    assert default_cache_dir() == tmp_path / "h" / ".cache" / "robrel_torch" / "embeddings"


def test_put_then_get_returns_exact_vectors_in_their_dtype(tmp_path):
    c = EmbeddingCache(tmp_path)
    v1 = torch.tensor([[1.0, 2.0], [3.0, 4.0]], dtype=torch.float32)
    c.put("f", ["a", "b"], v1)
    c.put("f", ["c"], torch.tensor([[5.0, 6.0]], dtype=torch.float32))
    got = EmbeddingCache(tmp_path).get("f", ["a", "c", "missing"])  # a fresh reader sees the disk
    assert set(got) == {"a", "c"}
    assert torch.equal(got["a"], v1[0]) and got["a"].dtype == torch.float32
    assert torch.equal(got["c"], torch.tensor([5.0, 6.0]))
    # layout: one folder per featurizer id, two shards, an index naming both
    folder = tmp_path / hashlib.sha256(b"f").hexdigest()[:16]
    index = json.loads((folder / "index.json").read_text())
    assert index["featurizer"] == "f" and len(index["shards"]) == 2
    assert index["keys"][text_key("f", "c")] == [1, 0]
    arr = np.load(folder / index["shards"][0], allow_pickle=False)
    np.testing.assert_array_equal(arr, v1.numpy())


def test_featurizers_do_not_share_entries(tmp_path):
    c = EmbeddingCache(tmp_path)
    c.put("f", ["a"], torch.ones(1, 3))
    assert c.get("g", ["a"]) == {}


def test_empty_cache_get_creates_nothing(tmp_path):
    assert EmbeddingCache(tmp_path / "none").get("f", ["a"]) == {}
    assert not (tmp_path / "none").exists()


def test_row_count_mismatch(tmp_path):
    with pytest.raises(InputDataError, match="2 vectors for 1 texts"):
        EmbeddingCache(tmp_path).put("f", ["a"], torch.ones(2, 3))


def test_corrupt_index_and_foreign_index_and_bad_shard(tmp_path):
    c = EmbeddingCache(tmp_path)
    c.put("f", ["a"], torch.ones(1, 2))
    folder = tmp_path / hashlib.sha256(b"f").hexdigest()[:16]
    index_path = folder / "index.json"
    good = index_path.read_text()
    index_path.write_text("{not json")
    with pytest.raises(InputDataError, match="unreadable index.*delete the folder"):
        c.get("f", ["a"])
    index_path.write_text(json.dumps({**json.loads(good), "featurizer": "other"}))
    with pytest.raises(InputDataError, match="belongs to featurizer 'other', expected 'f'"):
        c.get("f", ["a"])
    index_path.write_text(good)
    shard = folder / json.loads(good)["shards"][0]
    shard.write_bytes(b"garbage")
    with pytest.raises(InputDataError, match="unreadable shard"):
        EmbeddingCache(tmp_path).get("f", ["a"])


def test_object_arrays_are_refused_never_unpickled(tmp_path):
    c = EmbeddingCache(tmp_path)
    c.put("f", ["a"], torch.ones(1, 2))
    folder = tmp_path / hashlib.sha256(b"f").hexdigest()[:16]
    shard = folder / json.loads((folder / "index.json").read_text())["shards"][0]
    np.save(shard, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InputDataError, match="unreadable shard"):
        EmbeddingCache(tmp_path).get("f", ["a"])


def _one_entry_cache(tmp_path):
    EmbeddingCache(tmp_path).put("f", ["a", "b"], torch.tensor([[1.0, 2.0], [3.0, 4.0]], dtype=torch.float64))
    folder = tmp_path / hashlib.sha256(b"f").hexdigest()[:16]
    index = json.loads((folder / "index.json").read_text())
    return folder, index


@pytest.mark.parametrize("edit,needle", [
    # each raised a bare AttributeError, IndexError, TypeError or ValueError, or (row -1) served b's vector for a
    (lambda i, k: [], "damaged index (expected an object, got list)"),
    (lambda i, k: {**i, "keys": []}, "damaged index ('keys': expected an object)"),
    (lambda i, k: {**i, "shards": "abc"}, "damaged index ('shards': expected a list of .npy file names)"),
    (lambda i, k: {**i, "shards": ["../../elsewhere.npy"]}, "damaged index ('shards': expected a list of .npy file"),
    (lambda i, k: {**i, "keys": {k: [9, 0]}}, "is [9, 0], expected [shard, row] with shard in 0..0"),
    (lambda i, k: {**i, "keys": {k: [0, -1]}}, "is [0, -1], expected [shard, row]"),
    (lambda i, k: {**i, "keys": {k: "zz"}}, "is 'zz', expected [shard, row]"),
    (lambda i, k: {**i, "keys": {k: [0, 0, 0]}}, "is [0, 0, 0], expected [shard, row]"),
    (lambda i, k: {**i, "keys": {k: [0, 7]}}, "damaged index (row 7 of shard"),
])
def test_a_damaged_index_is_named_and_never_serves_a_wrong_vector(tmp_path, edit, needle):
    folder, index = _one_entry_cache(tmp_path)
    (folder / "index.json").write_text(json.dumps(edit(index, text_key("f", "a"))))
    with pytest.raises(InputDataError) as info:
        EmbeddingCache(tmp_path).get("f", ["a"])
    assert needle in str(info.value) and "delete the folder to rebuild it" in str(info.value)


@pytest.mark.parametrize("array", [np.array([1.0, 2.0]), np.ones((2, 2, 2)), np.ones((2, 2), dtype=np.int64),
                                   np.ones((2, 2), dtype=complex), np.ones((2, 2), dtype=bool),
                                   np.array([["a", "b"], ["c", "d"]])])
def test_a_shard_that_is_not_floating_vectors_is_named(tmp_path, array):
    """A complex shard had been served as its real part, a bool or int one as numbers, a 1-D one raised IndexError."""
    folder, index = _one_entry_cache(tmp_path)
    np.save(folder / index["shards"][0], array)
    with pytest.raises(InputDataError, match=r"damaged shard \(an array .* expected floating vectors \(n, k\)\)"):
        EmbeddingCache(tmp_path).get("f", ["a"])


def test_bfloat16_vectors_are_cached_exactly(tmp_path):
    """NumPy has no bfloat16: a featurizer returning bfloat16 ended in "TypeError: Got unsupported ScalarType
    BFloat16" on the cache's put; the shard is float32, which holds every bfloat16 exactly."""
    v = torch.tensor([[1.5, -2.25]], dtype=torch.bfloat16)
    EmbeddingCache(tmp_path).put("f", ["a"], v)
    got = EmbeddingCache(tmp_path).get("f", ["a"])["a"]
    assert got.dtype == torch.float32 and torch.equal(got, v[0].float())
