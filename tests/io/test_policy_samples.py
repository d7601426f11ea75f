"""robrel_torch.io.policy_samples: reading sampled responses and picking the compared policies."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

from robrel_torch.errors import InputDataError
from robrel_torch.io.policy_samples import pick_policies, read_policy_samples


def _jsonl(path, rows):
    path.write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    return path


def test_reads_columns_scores_and_embeddings(tmp_path):
    rows = [{"policy": "b", "prompt": "p", "response": "r1", "score": 1.5, "embedding": [1.0, 0.0], "id": 1},
            {"policy": "a", "prompt": [{"role": "user", "content": "hi"}], "response": "r2", "score": None,
             "embedding": [0.0, 2.0]},
            {"policy": "b", "prompt": "p", "response": "r3", "score": -2, "embedding": [3.0, 4.0]}]
    s = read_policy_samples(_jsonl(tmp_path / "s.jsonl", rows))
    assert s.policies == ("b", "a") and s.policy == ("b", "a", "b")  # file order
    assert s.responses == ("r1", "r2", "r3") and "hi" in s.prompts[1]
    assert s.ignored == ("id",)
    assert s.score[0] == 1.5 and torch.isnan(s.score[1]) and s.score[2] == -2.0
    torch.testing.assert_close(s.embedding, torch.tensor([[1.0, 0.0], [0.0, 2.0], [3.0, 4.0]], dtype=torch.float64))
    assert s.rows_of("b").tolist() == [0, 2] and s.rows_of("nobody").tolist() == []


def test_csv_without_optional_columns(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("policy,prompt,response\nx,p,r\ny,p,q\n")
    s = read_policy_samples(p)
    assert s.score is None and s.embedding is None and s.labels == (f"{p} row 2", f"{p} row 3")


def test_parquet_embeddings_equal_the_written_matrix(tmp_path):
    emb = np.arange(6, dtype=np.float64).reshape(3, 2) / 7
    p = tmp_path / "s.parquet"
    pd.DataFrame({"policy": ["a", "b", "a"], "prompt": ["p"] * 3, "response": ["x", "y", "z"],
                  "embedding": list(emb)}).to_parquet(p)
    s = read_policy_samples(p)
    np.testing.assert_array_equal(s.embedding.numpy(), emb)


def test_bad_cells_name_file_row_and_column(tmp_path):
    p = _jsonl(tmp_path / "s.jsonl", [{"policy": "a", "prompt": "p", "response": "r", "embedding": [1, 2]},
                                      {"policy": "b", "prompt": "p", "response": "r", "embedding": [1, 2, 3]}])
    with pytest.raises(InputDataError, match=rf"^{p} line 2, column 'embedding': 3 entries, expected 2"):
        read_policy_samples(p)
    q = _jsonl(tmp_path / "q.jsonl", [{"policy": "", "prompt": "p", "response": "r"}])
    with pytest.raises(InputDataError, match=rf"^{q} line 1, column 'policy': empty cell"):
        read_policy_samples(q)
    r = _jsonl(tmp_path / "r.jsonl", [{"policy": "a", "prompt": "p", "response": "r", "score": "high"}])
    with pytest.raises(InputDataError, match=rf"^{r} line 1, column 'score': expected a finite score"):
        read_policy_samples(r)


def test_pick_policies(tmp_path):
    rows = [{"policy": p, "prompt": "x", "response": "y", "score": sc}
            for p, sc in [("a", 1.0), ("b", 2.0), ("c", None)]]
    s = read_policy_samples(_jsonl(tmp_path / "s.jsonl", rows))
    assert pick_policies(s, None) == ("a", "b")
    assert pick_policies(s, ("b", "a")) == ("b", "a")
    with pytest.raises(InputDataError, match="must differ"):
        pick_policies(s, ("a", "a"))
    with pytest.raises(InputDataError, match="no samples of policy 'zz'"):
        pick_policies(s, ("a", "zz"))
    with pytest.raises(InputDataError, match=r"line 3, column 'score': empty cell.*policy 'c'"):
        pick_policies(s, ("a", "c"))
    one = read_policy_samples(_jsonl(tmp_path / "o.jsonl", [{"policy": "a", "prompt": "x", "response": "y"}]))
    with pytest.raises(InputDataError, match="samples of 1 policy"):
        pick_policies(one, None)
