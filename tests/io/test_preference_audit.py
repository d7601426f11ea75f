"""robrel_torch.io.preference_audit: auditing a preference log, against an exact LP solved with scipy HiGHS.

Reference for every bound: ``min / max <c, theta>`` over ``{theta in box : G theta <= t}`` by
``scipy.optimize.linprog(method="highs")`` on the rows written down from the definitions (hard row
``<phi_rej - phi_cho, theta> <= -margin``; BTL band ``|<phi_cho - phi_rej, theta> - logit q| <= tol``).
"""

import json
import math

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from robrel_torch.errors import InputDataError
from robrel_torch.io.policy_samples import read_policy_samples
from robrel_torch.io.preference_audit import (DEFAULT_AUDIT, RewardClass, audit_names, audit_preferences,
                                              log_features)
from robrel_torch.io.preference_log import read_preference_log
from robrel_torch.text.cache import EmbeddingCache
from robrel_torch.text.featurizer import LookupFeaturizer, render_pair

K = 3
# HiGHS and the package's LP both solve to ~1e-9; 1e-6 leaves room for the two solvers' own tolerances
TOL = 1e-6


def _jsonl(path, rows):
    path.write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    return path


def _lp(c, G, t, lo=-1.0, hi=1.0):
    bounds = [(lo, hi)] * len(c)
    out = []
    for sign in (1, -1):
        res = linprog(sign * np.asarray(c), A_ub=G, b_ub=t, bounds=bounds, method="highs")
        assert res.status == 0
        out.append(sign * res.fun)
    return out


@pytest.fixture
def files(tmp_path):
    """A consistent log (6 hard rows, 1 soft row; audits 'x' and 'y' plus shared rows) and 8 samples."""
    rng = np.random.default_rng(0)
    theta = rng.uniform(-0.5, 0.5, K)
    rows, G, t, which = [], [], [], []
    for i in range(7):
        a, b = rng.normal(size=K), rng.normal(size=K)
        cho, rej = (a, b) if a @ theta >= b @ theta else (b, a)
        row = {"prompt": f"p{i}", "chosen": f"c{i}", "rejected": f"r{i}", "chosen_embedding": cho.tolist(),
               "rejected_embedding": rej.tolist(), "audit": ["", "x", "y"][i % 3],
               "score_chosen": float(i % 2), "score_rejected": 0.0 if i != 4 else 0.5}
        if i == 6:  # a soft label consistent with theta: q = sigmoid(<cho - rej, theta>), band half-width 0.5
            row["probability"], row["tolerance"] = 1 / (1 + math.exp(-(cho - rej) @ theta)), 0.5
            q = row["probability"]
            G += [rej - cho, cho - rej]
            t += [0.5 - math.log(q / (1 - q)), 0.5 + math.log(q / (1 - q))]
            which += [row["audit"]] * 2
        else:
            row["margin"] = 0.5 * float((cho - rej) @ theta)
            G.append(rej - cho)
            t.append(-row["margin"])
            which.append(row["audit"])
        rows.append(row)
    samples = [{"policy": "A" if j < 4 else "B", "prompt": "q", "response": f"s{j}",
                "embedding": rng.normal(size=K).tolist(), "score": float(j)} for j in range(8)]
    log = read_preference_log(_jsonl(tmp_path / "log.jsonl", rows))
    smp = read_policy_samples(_jsonl(tmp_path / "s.jsonl", samples))
    emb = np.array([s["embedding"] for s in samples])
    return log, smp, np.array(G), np.array(t), which, emb[:4].mean(0) - emb[4:].mean(0), rows


def test_bounds_per_audit_equal_highs(files):
    log, smp, G, t, which, c, rows = files
    feats = log_features(log, smp, None)
    entries = audit_preferences(log, smp, feats)
    assert [e["audit"] for e in entries] == ["x", "y"] == audit_names(log)
    for e in entries:
        keep = [w in ("", e["audit"]) for w in which]
        m, M = _lp(c, G[keep], t[keep])
        assert e["m"] == pytest.approx(m, abs=TOL) and e["M"] == pytest.approx(M, abs=TOL)
        assert e["pairs"] == sum(r["audit"] in ("", e["audit"]) for r in rows)
        assert e["policies"] == ["A", "B"] and e["featurizer"] == "precomputed"
        assert e["reward"] == {"kind": "box", "lower": -1.0, "upper": 1.0}
        assert e["relax"]["mode"] == "none" and e["relax"]["empty"] is False
        # x = mean score(A) - mean score(B) = 1.5 - 5.5
        est = [x for x in e["estimates"] if x["source"] == "reward model scores"][0]
        assert est["x"] == pytest.approx(-4.0, abs=1e-12)
        assert est["worst_case_loss"] == pytest.approx(max(-4.0 - e["m"], e["M"] + 4.0), abs=1e-9)
        idx = [i for i, r in enumerate(rows) if r["audit"] in ("", e["audit"])]
        wins = [rows[i]["score_chosen"] > rows[i]["score_rejected"] for i in idx]
        ties = [rows[i]["score_chosen"] == rows[i]["score_rejected"] for i in idx]
        assert e["agreement"] == {"accuracy": sum(wins) / len(idx), "pairs": len(idx), "correct": sum(wins),
                                  "ties": sum(ties), "source": "scores"}


def test_l2_reward_class_and_linear_head(files):
    log, smp, G, t, which, c, rows = files
    feats = log_features(log, smp, None)
    head = torch.tensor([0.9, -0.9, 0.9], dtype=torch.float64)
    e = audit_preferences(log, smp, feats, head=head, names=["y"], reward=RewardClass("box", -2.0, 2.0))[0]
    keep = [w in ("", "y") for w in which]
    m, M = _lp(c, G[keep], t[keep], -2.0, 2.0)
    assert e["m"] == pytest.approx(m, abs=TOL) and e["M"] == pytest.approx(M, abs=TOL)
    viol = G[keep] @ head.numpy() - t[keep]
    assert e["head"]["violated"] == int((viol > 1e-9).sum())
    assert e["head"]["max_violation"] == pytest.approx(max(0.0, viol.max()), abs=1e-9)
    assert e["head"]["in_feasible_set"] == bool((viol <= 1e-6).all())
    r = RewardClass("l2", radius=2.0)
    assert r.describe() == {"kind": "l2", "radius": 2.0}
    e2 = audit_preferences(log, smp, feats, reward=r, names=["x"])[0]
    assert e2["reward"] == {"kind": "l2", "radius": 2.0} and e2["m"] <= e2["M"]
    # the l2 ball of radius 2 contains [-1, 1]^3 (radius sqrt 3): the bounds are at least as wide
    keep = [w in ("", "x") for w in which]
    m, M = _lp(c, G[keep], t[keep])
    assert e2["m"] <= m + TOL and e2["M"] >= M - TOL


def test_reward_class_validation():
    for kw, msg in [({"kind": "cube"}, "--reward must be 'box' or 'l2'"), ({"lower": 1.0, "upper": 1.0}, "--lower 1"),
                    ({"kind": "l2", "radius": 0.0}, "--radius must be positive"),
                    # beyond MAX_REWARD: once an audit failure (exit 1) from the reward space, now a usage error
                    ({"upper": 1e300}, r"--upper 1e\+300: beyond the largest reward magnitude"),
                    ({"lower": -1e13}, "--lower -1e\\+13: beyond"),
                    ({"kind": "l2", "radius": 1e300}, "--radius 1e\\+300: beyond")]:
        with pytest.raises(InputDataError, match=msg):
            RewardClass(**kw)
    sp = RewardClass("box", -0.5, 2.0).space(4)
    assert sp.dim == 4 and sp.lower.tolist() == [-0.5] * 4 and sp.upper.tolist() == [2.0] * 4


def _conflict_log(tmp_path):
    rows = [{"prompt": "p", "chosen": "a", "rejected": "b", "margin": 0.5, "audit": "bad",
             "chosen_embedding": [1.0, 0.0], "rejected_embedding": [0.0, 1.0]},
            {"prompt": "p", "chosen": "b", "rejected": "a", "margin": 0.5, "audit": "bad",
             "chosen_embedding": [0.0, 1.0], "rejected_embedding": [1.0, 0.0]},
            {"prompt": "p", "chosen": "a", "rejected": "b", "margin": 0.1, "audit": "good",
             "chosen_embedding": [1.0, 0.0], "rejected_embedding": [0.0, 1.0]}]
    samples = [{"policy": "A", "prompt": "q", "response": "u", "embedding": [1.0, 0.0]},
               {"policy": "B", "prompt": "q", "response": "v", "embedding": [0.0, 1.0]}]
    log = read_preference_log(_jsonl(tmp_path / "c.jsonl", rows))
    smp = read_policy_samples(_jsonl(tmp_path / "cs.jsonl", samples))
    return log, smp, log_features(log, smp, None)


def test_empty_audit_fails_alone_and_relax_modes(tmp_path):
    log, smp, feats = _conflict_log(tmp_path)
    bad, good = audit_preferences(log, smp, feats)
    assert bad["audit"] == "bad" and bad["error"]["type"] == "InfeasibleFeedbackError"
    lab = [f"{tmp_path / 'c.jsonl'} line {i}" for i in (1, 2)]
    assert sorted(bad["error"]["conflicting"]) == lab
    assert bad["pairs"] == 2 and bad["policies"] == ["A", "B"]
    # the good audit: c = (1, -1), one row theta_1 - theta_0 <= -0.1 in [-1, 1]^2
    m, M = _lp([1.0, -1.0], np.array([[-1.0, 1.0]]), np.array([-0.1]))
    assert good["m"] == pytest.approx(m, abs=TOL) and good["M"] == pytest.approx(M, abs=TOL)
    uni = audit_preferences(log, smp, feats, relax="uniform", names=["bad"])[0]
    assert uni["relax"]["empty"] is True and uni["relax"]["raised_by"] == -uni["relax"]["slater_slack"] > 0
    assert uni["m"] <= uni["M"]
    drop = audit_preferences(log, smp, feats, relax="drop", names=["bad"])[0]
    assert len(drop["relax"]["dropped"]) == 1 and drop["relax"]["dropped"][0] in lab
    assert drop["relax"]["slater_slack_after"] >= 0
    with pytest.raises(InputDataError, match="--relax must be one of none, uniform, drop"):
        audit_preferences(log, smp, feats, relax="all")
    with pytest.raises(InputDataError, match="head: expected theta with 2 entries"):
        audit_preferences(log, smp, feats, head=[1.0, 2.0, 3.0])


class CharCounts:
    """A deterministic featurizer: counts of 'a', 'b', 'c' in each text; counts its calls."""

    id = "test:charcounts"

    def __init__(self):
        self.seen = []

    def __call__(self, texts):
        self.seen += list(texts)
        return torch.tensor([[s.count(ch) for ch in "abc"] for s in texts], dtype=torch.float32)


def test_log_features_featurizer_lookup_and_cache(tmp_path):
    log, smp, _ = _conflict_log(tmp_path)
    f = CharCounts()
    cache = EmbeddingCache(tmp_path / "cache")
    feats = log_features(log, smp, f, cache=cache)
    ref = CharCounts()
    want_c = ref([render_pair(p, r) for p, r in zip(log.prompts, log.chosen)]).double()
    want_s = ref([render_pair(p, r) for p, r in zip(smp.prompts, smp.responses)]).double()
    torch.testing.assert_close(feats.chosen, want_c, rtol=0, atol=0)
    torch.testing.assert_close(feats.samples, want_s, rtol=0, atol=0)
    assert feats.featurizer == "test:charcounts" and feats.chosen.dtype == torch.float64
    assert len(f.seen) == len(set(f.seen))  # each distinct text embedded once
    f2 = CharCounts()
    again = log_features(log, smp, f2, cache=cache)
    assert f2.seen == [] and torch.equal(again.rejected, feats.rejected)  # all served from the cache
    table = LookupFeaturizer([("p", "a"), ("p", "b"), ("q", "u")], torch.eye(3, dtype=torch.float64), "t.jsonl")
    with pytest.raises(InputDataError, match=r"cs\.jsonl line 2, column 'response': t\.jsonl: no embedding for prompt 'q'"):
        log_features(log, smp, table)
    no_emb = read_policy_samples(_jsonl(tmp_path / "n.jsonl", [{"policy": "A", "prompt": "q", "response": "u"}]))
    with pytest.raises(InputDataError, match=r"n\.jsonl: no precomputed embeddings"):
        log_features(log, no_emb, None)


def test_audit_names_default(tmp_path):
    log = read_preference_log(_jsonl(tmp_path / "l.jsonl", [{"prompt": "p", "chosen": "a", "rejected": "b"}]))
    assert audit_names(log) == [DEFAULT_AUDIT]


def test_fixture_rows_bind(files):
    # the comparison above is informative only if the rows cut the box: the LP bounds differ from the box's
    log, smp, G, t, which, c, rows = files
    m, M = _lp(c, G, t)
    assert m > -np.abs(c).sum() + 1e-3 or M < np.abs(c).sum() - 1e-3


@pytest.mark.parametrize("margin, xi", [(0.95, 0.05), (0.999, 0.001), (1.05, -0.05)])
def test_the_relax_record_says_empty_exactly_when_the_slater_slack_is_negative(tmp_path, margin, xi):
    """One feature, one row ``theta >= margin`` on the box ``[-1, 1]``: the Slater slack is ``1 - margin`` (at
    ``theta = 1``).  The ``relax`` record's ``empty`` is false for a small positive slack (0.05, 0.001) and true
    for a negative one (``--relax uniform`` then raises the threshold by it)."""
    rows = [{"prompt": "p", "chosen": "c", "rejected": "r", "chosen_embedding": [1.0], "rejected_embedding": [0.0],
             "margin": margin}]
    samples = [{"policy": name, "prompt": "q", "response": name, "embedding": [e]} for name, e in (("A", 0.5),
                                                                                                ("B", -0.5))]
    log = read_preference_log(_jsonl(tmp_path / "log.jsonl", rows))
    smp = read_policy_samples(_jsonl(tmp_path / "s.jsonl", samples))
    (entry,) = audit_preferences(log, smp, log_features(log, smp, None), relax="uniform")
    rec = entry["relax"]
    assert rec["slater_slack"] == pytest.approx(xi, abs=1e-9)
    assert rec["empty"] is (xi < 0)
    assert ("raised_by" in rec) is (xi < 0)
