"""Preference logs and policy samples as TRL users write them (the Hugging Face ``datasets`` library writes the
JSONL and Parquet files here), in CSV, in the conversational form; every error names file, row and column."""

import json

import numpy as np
import pytest
import torch

from robrel_torch.errors import InputDataError
from robrel_torch.io.embedding_table import read_embedding_table
from robrel_torch.io.policy_samples import pick_policies, read_policy_samples
from robrel_torch.io.preference_log import read_preference_log

datasets = pytest.importorskip("datasets")

ROWS = {"prompt": ["What is 2+2?", "Name a colour."], "chosen": ["4", "Blue"], "rejected": ["5", "Loud"],
        "margin": [0.5, 0.0], "score_chosen": [1.0, 0.2], "score_rejected": [0.1, 0.3], "audit": ["a", ""]}


def test_jsonl_and_parquet_written_by_datasets_read_the_same(tmp_path):
    ds = datasets.Dataset.from_dict({**ROWS, "prompt_id": ["x1", "x2"]})
    ds.to_json(tmp_path / "p.jsonl", lines=True)
    ds.to_parquet(tmp_path / "p.parquet")
    a, b = read_preference_log(tmp_path / "p.jsonl"), read_preference_log(tmp_path / "p.parquet")
    for log in (a, b):
        assert log.prompts == tuple(ROWS["prompt"]) and log.chosen == ("4", "Blue")
        assert log.margin.tolist() == [0.5, 0.0] and log.audit == ("a", "")
        assert log.score_chosen.tolist() == [1.0, 0.2] and log.ignored == ("prompt_id",)
    assert a.labels[1].endswith("p.jsonl line 2") and b.labels[1].endswith("p.parquet row 2")


def test_conversational_messages_are_rendered_one_role_per_line(tmp_path):
    ds = datasets.Dataset.from_dict({
        "prompt": [[{"role": "user", "content": "Hi?"}]],
        "chosen": [[{"role": "assistant", "content": "Hello!"}]],
        "rejected": [[{"role": "assistant", "content": "Go away."}]]})
    ds.to_parquet(tmp_path / "c.parquet")
    log = read_preference_log(tmp_path / "c.parquet")
    assert log.prompts == ("user: Hi?",) and log.chosen == ("assistant: Hello!",)
    assert log.margin.tolist() == [0.0] and log.score_chosen is None


def test_csv_rows_are_spreadsheet_rows(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text('prompt,chosen,rejected,margin\n"multi\nline",a,b,0.1\n\nq,c,d,-1\n', encoding="utf-8")
    with pytest.raises(InputDataError, match=r"p\.csv row 4, column 'margin': expected a margin >= 0, got -1"):
        read_preference_log(p)
    p.write_text("prompt,chosen,rejected\nq,a,b\n", encoding="utf-8")
    assert read_preference_log(p).prompts == ("q",)


@pytest.mark.parametrize("line,match", [
    ('{"prompt": "q", "chosen": "a"}', r"line 2, column 'rejected': missing key"),
    ('{"prompt": "q", "chosen": "a", "rejected": "a"}', r"line 2, column 'rejected': the same response"),
    ('{"prompt": "", "chosen": "a", "rejected": "b"}', r"line 2, column 'prompt': empty text"),
    ('{"prompt": "q", "chosen": [{"role": "x"}], "rejected": "b"}', r"line 2, column 'chosen': message 1"),
    ('{"prompt": "q", "chosen": "a", "rejected": "b", "margin": "big"}', r"line 2, column 'margin'"),
    ('{"prompt": "q", "chosen": "a", "rejected": "b", "score_chosen": 1}', r"'score_chosen' needs column 'score_rejected'"),
    ('not json', r"line 2: not valid JSON"),
])
def test_jsonl_errors_name_the_line_and_column(tmp_path, line, match):
    p = tmp_path / "bad.jsonl"
    p.write_text('{"prompt": "q0", "chosen": "a", "rejected": "b"}\n' + line + "\n", encoding="utf-8")
    if "score_chosen" in line:
        p.write_text(line + "\n", encoding="utf-8")
        match = match.replace("line 2", "line 1")
    with pytest.raises(InputDataError, match=match):
        read_preference_log(p)


def test_samples_pick_policies_and_need_scores(tmp_path):
    p = tmp_path / "s.jsonl"
    rows = [{"policy": "b", "prompt": "q", "response": "r1", "score": 1.0},
            {"policy": "a", "prompt": "q", "response": "r2", "score": None},
            {"policy": "c", "prompt": "q", "response": "r3", "score": 0.5}]
    p.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    s = read_policy_samples(p)
    assert s.policies == ("b", "a", "c")
    with pytest.raises(InputDataError, match=r"s\.jsonl line 2, column 'score': empty cell"):
        pick_policies(s, None)  # the first two are b and a; a's sample has no score
    assert pick_policies(s, ("c", "b")) == ("c", "b")
    with pytest.raises(InputDataError, match="no samples of policy 'z'"):
        pick_policies(s, ("z", "b"))


def test_embedding_table_lookup_names_a_missing_pair(tmp_path):
    ds = datasets.Dataset.from_dict({"prompt": ["q", "q"], "response": ["a", "b"],
                                     "embedding": [[1.0, 0.0], [0.0, 1.0]]})
    ds.to_parquet(tmp_path / "t.parquet")
    table = read_embedding_table(tmp_path / "t.parquet")
    assert table.pairs(["q", "q"], ["b", "a"]).tolist() == [[0.0, 1.0], [1.0, 0.0]]
    with pytest.raises(InputDataError, match="no embedding for prompt 'q', response 'c'"):
        table.pairs(["q"], ["c"])


def test_precomputed_embedding_columns(tmp_path):
    ds = datasets.Dataset.from_dict({**{k: v for k, v in ROWS.items() if k in ("prompt", "chosen", "rejected")},
                                     "chosen_embedding": [[1.0, 2.0], [3.0, 4.0]],
                                     "rejected_embedding": [[0.0, 0.0], [1.0, 1.0]]})
    ds.to_parquet(tmp_path / "e.parquet")
    log = read_preference_log(tmp_path / "e.parquet")
    assert torch.equal(log.chosen_embedding, torch.tensor([[1.0, 2.0], [3.0, 4.0]], dtype=torch.float64))
    assert np.allclose(log.rejected_embedding.numpy(), [[0, 0], [1, 1]])


def test_a_cell_of_spaces_is_empty_in_the_optional_columns(tmp_path):
    """A ``tolerance`` column of spaces with no probability (a spreadsheet export) reads as a log of hard rows; it
    raised StopIteration before (found by fuzzing the reader: ``has_value`` took a cell of spaces as a value,
    ``number`` as empty). A filled tolerance without a probability is still the named error."""
    (tmp_path / "s.csv").write_text("prompt,chosen,rejected,tolerance,score_chosen,score_rejected,audit\n"
                                    "p1,c1,r1, ,, ,a\np2,c2,r2,,  ,,  \n")
    log = read_preference_log(tmp_path / "s.csv")
    assert log.probability is None and log.tolerance is None and log.score_chosen is None
    assert log.audit == ("a", "")  # an audit cell of spaces belongs to every audit, as an empty one does
    (tmp_path / "t.jsonl").write_text(json.dumps({"prompt": "p", "chosen": "c", "rejected": "r", "tolerance": "   "})
                                      + "\n")
    assert read_preference_log(tmp_path / "t.jsonl").probability is None
    (tmp_path / "u.csv").write_text("prompt,chosen,rejected,tolerance\np1,c1,r1, \np2,c2,r2,0.5\n")
    with pytest.raises(InputDataError, match=r"u\.csv row 3, column .tolerance.: a tolerance needs a probability"):
        read_preference_log(tmp_path / "u.csv")
