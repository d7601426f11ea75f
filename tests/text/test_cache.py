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
