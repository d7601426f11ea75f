"""robrel_torch.io.embedding_table: a table of (prompt, response) -> vector read into a LookupFeaturizer."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

from robrel_torch.errors import InputDataError
from robrel_torch.io.embedding_table import read_embedding_table


def _jsonl(path, rows):
    path.write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    return path


def test_lookup_returns_the_written_vectors(tmp_path):
    rows = [{"prompt": "p", "response": "a", "embedding": [1.0, 2.0]},
            {"prompt": "p", "response": "b", "embedding": [3.0, 4.0]},
            {"prompt": "p", "response": "a", "embedding": [1.0, 2.0]}]  # a repeat with the same vector is fine
    f = read_embedding_table(_jsonl(tmp_path / "t.jsonl", rows))
    got = f.pairs(["p", "p", "p"], ["b", "a", "b"])
    torch.testing.assert_close(got, torch.tensor([[3.0, 4.0], [1.0, 2.0], [3.0, 4.0]], dtype=torch.float64))
    assert f.vectors.shape == (2, 2) and f.id.startswith("table:")


def test_parquet_table(tmp_path):
    emb = np.random.default_rng(0).normal(size=(3, 4))
    p = tmp_path / "t.parquet"
    pd.DataFrame({"prompt": ["x", "y", "z"], "response": ["r"] * 3, "embedding": list(emb)}).to_parquet(p)
    f = read_embedding_table(p)
    np.testing.assert_array_equal(f.pairs(["z", "x"], ["r", "r"]).numpy(), emb[[2, 0]])


def test_errors(tmp_path):
    with pytest.raises(InputDataError, match=r"expected a \.parquet or \.jsonl file"):
        read_embedding_table(tmp_path / "t.csv")
    p = _jsonl(tmp_path / "k.jsonl", [{"prompt": "p", "response": "a", "embedding": [1.0, 2.0]},
                                      {"prompt": "p", "response": "b", "embedding": [1.0]}])
    with pytest.raises(InputDataError, match=rf"^{p} line 2, column 'embedding': 1 entries, expected 2"):
        read_embedding_table(p)
    q = _jsonl(tmp_path / "d.jsonl", [{"prompt": "p", "response": "a", "embedding": [1.0]},
                                      {"prompt": "p", "response": "a", "embedding": [2.0]}])
    with pytest.raises(InputDataError, match=rf"line 2, column 'embedding': pair given twice .*first at {q} line 1"):
        read_embedding_table(q)
