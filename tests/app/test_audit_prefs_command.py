"""``robrel audit-prefs``: the report against an independent LP / conic solve of the same rows, the relax modes,
exit codes 0 / 1 / 2, and the MiniLM path on the rlhf-toy example (offline, cached: zero model calls the second time)."""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

from app_helpers import run

ROOT = Path(__file__).resolve().parents[2]
TOY = ROOT / "datasets" / "rlhf-toy"


def _write(path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")


def _log(tmp_path, seed=0, n=30, k=4, flip=False):
    """Prefs and samples with precomputed embeddings; ``flip``: a duplicate pair with the label flipped, both with margins."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-1, 1, k)
    emb = {f"r{i}": rng.standard_normal(k) for i in range(12)}
    rows = []
    for i in range(n):
        a, b = rng.choice(12, 2, replace=False)
        ca, cb = (f"r{a}", f"r{b}") if emb[f"r{a}"] @ theta > emb[f"r{b}"] @ theta else (f"r{b}", f"r{a}")
        rows.append({"prompt": "q", "chosen": ca, "rejected": cb, "margin": 0.01 * (i % 3),
                     "chosen_embedding": emb[ca].tolist(), "rejected_embedding": emb[cb].tolist(),
                     "score_chosen": float(rng.normal()), "score_rejected": float(rng.normal())})
    if flip:
        r = {**rows[3], "margin": 0.05}
        rows[3] = r
        rows.append({**r, "chosen": r["rejected"], "rejected": r["chosen"],
                     "chosen_embedding": r["rejected_embedding"], "rejected_embedding": r["chosen_embedding"]})
    samples = [{"policy": pol, "prompt": "q", "response": f"r{j}", "score": float(rng.normal()),
                "embedding": emb[f"r{j}"].tolist()} for pol, js in (("p1", (0, 1, 2, 3)), ("p2", (4, 5, 6)))
               for j in js]
    _write(tmp_path / "prefs.jsonl", rows)
    _write(tmp_path / "samples.jsonl", samples)
    G = np.array([np.array(r["rejected_embedding"]) - r["chosen_embedding"] for r in rows])
    t = -np.array([r["margin"] for r in rows])
    c = np.mean([s["embedding"] for s in samples[:4]], 0) - np.mean([s["embedding"] for s in samples[4:]], 0)
    x = np.mean([s["score"] for s in samples[:4]]) - np.mean([s["score"] for s in samples[4:]])
    acc = np.mean([r["score_chosen"] > r["score_rejected"] for r in rows])
    return tmp_path / "prefs.jsonl", tmp_path / "samples.jsonl", G, t, c, x, acc


def _lp(G, t, c, lo=-1.0, hi=1.0):
    m = linprog(c, A_ub=G, b_ub=t, bounds=[(lo, hi)] * len(c), method="highs").fun
    M = -linprog(-c, A_ub=G, b_ub=t, bounds=[(lo, hi)] * len(c), method="highs").fun
    return m, M


def _ball(G, t, c, radius):
    """min and max of <c, theta> over {G theta <= t, ||theta||_2 <= radius} by Clarabel (a conic interior point)."""
    import clarabel
    import scipy.sparse as sp

    n, k = G.shape
    A = sp.vstack([sp.csc_matrix(G), sp.csc_matrix((1, k)), -sp.identity(k)]).tocsc()
    st = clarabel.DefaultSettings()
    st.verbose = False
    cones = [clarabel.NonnegativeConeT(n), clarabel.SecondOrderConeT(k + 1)]
    b = np.concatenate([t, [radius], np.zeros(k)])
    m = clarabel.DefaultSolver(sp.csc_matrix((k, k)), c, A, b, cones, st).solve().obj_val
    M = -clarabel.DefaultSolver(sp.csc_matrix((k, k)), -c, A, b, cones, st).solve().obj_val
    return m, M


def test_report_equals_an_independent_lp(tmp_path, capsys):
    prefs, samples, G, t, c, x, acc = _log(tmp_path)
    rc, out, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--json", "-", "--quiet",
                       "--lower", "-0.5", "--upper", "2")
    assert rc == 0, err
    report = json.loads(out)
    assert report["format"] == "robrel-report/1" and report["samples"] == str(samples)
    (a,) = report["audits"]
    m, M = _lp(G, t, c, -0.5, 2.0)
    # HiGHS against HiGHS/the interior point: both meet 1e-9 tolerances
    assert a["m"] == pytest.approx(m, abs=1e-7) and a["M"] == pytest.approx(M, abs=1e-7)
    assert a["x_robust"] == pytest.approx((m + M) / 2, abs=1e-7)
    assert a["uninformativeness"] == pytest.approx((M - m) / 2, abs=1e-7)
    (e,) = a["estimates"]
    assert e["source"] == "reward model scores" and e["x"] == pytest.approx(x, abs=1e-12)
    assert e["worst_case_loss"] == pytest.approx(max(x - m, M - x), abs=1e-7)
    assert a["agreement"]["accuracy"] == pytest.approx(acc) and a["agreement"]["pairs"] == 30
    assert a["relax"] == {"mode": "none", "empty": False, "slater_slack": a["relax"]["slater_slack"]}
    assert a["reward"] == {"kind": "box", "lower": -0.5, "upper": 2.0}
    assert a["policies"] == ["p1", "p2"] and a["featurizer"] == "precomputed" and a["pairs"] == 30
    assert "agreement with the labels" in err


def test_l2_ball_equals_a_conic_solve_and_policies_swap(tmp_path, capsys):
    pytest.importorskip("clarabel")
    prefs, samples, G, t, c, _, _ = _log(tmp_path, seed=1)
    rc, out, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--reward", "l2", "--radius", "2",
                       "--policies", "p2,p1", "--json", "-", "--quiet")
    assert rc == 0, err
    a = json.loads(out)["audits"][0]
    m, M = _ball(G, t, -c, 2.0)  # P1 = p2: -c
    assert a["m"] == pytest.approx(m, abs=1e-6) and a["M"] == pytest.approx(M, abs=1e-6)
    assert a["policies"] == ["p2", "p1"] and a["solver"]["method"] == "cutting-plane"
    assert np.linalg.norm(a["reward_max"]) <= 2 + 1e-6


def test_an_empty_set_fails_naming_the_conflicting_rows(tmp_path, capsys):
    prefs, samples, *_ = _log(tmp_path, flip=True)
    rc, out, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--quiet")
    assert rc == 1
    assert err.strip().splitlines()[-1] == (f"robrel: audit default failed (InfeasibleFeedbackError): conflicting rows: "
                                            f"{prefs} line 4, {prefs} line 31")


def test_relax_uniform_raises_every_threshold_by_the_slack(tmp_path, capsys):
    prefs, samples, G, t, c, *_ = _log(tmp_path, flip=True)
    rc, out, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--relax", "uniform", "--json", "-",
                       "--quiet")
    assert rc == 0, err
    a = json.loads(out)["audits"][0]
    n, k = G.shape  # the Slater LP: max xi s.t. G theta + xi <= t, box, xi <= 1
    res = linprog(np.r_[np.zeros(k), -1.0], A_ub=np.hstack([G, np.ones((n, 1))]), b_ub=t,
                  bounds=[(-1, 1)] * k + [(None, 1.0)], method="highs")
    xi = -res.fun
    assert xi < 0 and a["relax"]["empty"] and a["relax"]["raised_by"] == pytest.approx(-xi, abs=1e-7)
    m, M = _lp(G, t - xi, c)
    assert a["m"] == pytest.approx(m, abs=1e-6) and a["M"] == pytest.approx(M, abs=1e-6)


def test_relax_drop_drops_a_minimal_set(tmp_path, capsys):
    prefs, samples, G, t, c, *_ = _log(tmp_path, flip=True)
    rc, out, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--relax", "drop", "--json", "-",
                       "--csv", tmp_path / "r.csv", "--quiet")
    assert rc == 0, err
    a = json.loads(out)["audits"][0]
    assert a["relax"]["dropped"] == [f"{prefs} line 31"] and a["relax"]["cycles"] == 1
    keep = np.arange(len(t)) != 30
    m, M = _lp(G[keep], t[keep], c)
    assert a["m"] == pytest.approx(m, abs=1e-7) and a["M"] == pytest.approx(M, abs=1e-7)
    assert (tmp_path / "r.csv").read_text().startswith("audit,m,M,x_robust,uninformativeness,x,source")


def test_audits_of_a_batch_and_bad_input(tmp_path, capsys):
    prefs, samples, *_ = _log(tmp_path)
    rows = [json.loads(line) for line in prefs.read_text().splitlines()]
    for i, r in enumerate(rows):
        r["audit"] = "" if i < 10 else ("x" if i % 2 else "y")
    _write(prefs, rows)
    rc, out, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--json", "-", "--quiet")
    assert rc == 0 and [a["audit"] for a in json.loads(out)["audits"]] == ["y", "x"]
    assert [a["pairs"] for a in json.loads(out)["audits"]] == [20, 20]
    rows[6]["margin"] = -0.5
    _write(prefs, rows)
    rc, out, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--quiet")
    assert rc == 2 and err.strip().splitlines()[-1] == (
        f"robrel: error: {prefs} line 7, column 'margin': expected a margin >= 0, got -0.5")
    rc, _, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--radius", "1")
    assert rc == 2 and "--radius applies to --reward l2" in err
    rc, _, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--policies", "p1")
    assert rc == 2 and "--policies: expected two policy names" in err


def test_the_rlhf_toy_example_with_minilm_offline(tmp_path, capsys, monkeypatch):
    pytest.importorskip("sentence_transformers")
    from robrel_torch.io.policy_samples import read_policy_samples
    from robrel_torch.io.preference_log import read_preference_log
    from robrel_torch.io.preference_audit import log_features
    from robrel_torch.text.cache import EmbeddingCache
    from robrel_torch.text.minilm import MiniLMFeaturizer

    log, samples = read_preference_log(TOY / "prefs.jsonl"), read_policy_samples(TOY / "samples.jsonl")
    first, second = MiniLMFeaturizer(), MiniLMFeaturizer()
    a = log_features(log, samples, first, cache=EmbeddingCache(tmp_path / "cache"))
    b = log_features(log, samples, second, cache=EmbeddingCache(tmp_path / "cache"))
    assert first.calls > 0 and second.calls == 0  # the second audit of the same log embeds nothing
    assert a.chosen.shape == (303, 384) and (a.chosen == b.chosen).all()
    monkeypatch.setenv("ROBREL_CACHE_DIR", str(tmp_path / "cache"))
    rc, out, err = run(capsys, "audit-prefs", TOY / "prefs.jsonl", "--samples", TOY / "samples.jsonl",
                       "--featurizer", "minilm", "--relax", "drop", "--json", "-", "--quiet")
    assert rc == 0, err
    e = json.loads(out)["audits"][0]
    assert e["policies"] == ["sft", "rlhf-v2"] and len(e["relax"]["dropped"]) == 3
    assert e["m"] < 0 < e["M"]  # 303 pairs cannot settle it: the reward model's verdict (x < 0) may be wrong
    assert e["estimates"][0]["x"] < 0 and e["agreement"]["accuracy"] > 0.9


def test_soft_labels_are_btl_bands_equal_to_an_independent_lp(tmp_path, capsys):
    """Rows with a probability q (and a tolerance) are the bands |<phi(ch) - phi(rej), theta> - logit(q)| <= tol:
    the report equals HiGHS on the explicit rows; a band narrows [m, M] compared with the hard label."""
    prefs, samples, G, t, c, x, acc = _log(tmp_path)
    rows = [json.loads(line) for line in prefs.read_text().splitlines()]
    theta0 = linprog(c, A_ub=G, b_ub=t, bounds=[(-1, 1)] * len(c), method="highs").x  # a reward the hard rows allow
    q = {i: (float(1 / (1 + np.exp(G[i] @ theta0))), tol) for i, tol in ((2, 0.1), (5, 0.05), (7, 0.0))}
    for i, (p, tol) in q.items():  # probabilities that theta0 explains: the bands keep the set non-empty
        rows[i].pop("margin")
        rows[i].update(probability=p, tolerance=tol)
    _write(prefs, rows)
    hard = [i for i in range(len(rows)) if i not in q]
    A, b = [G[hard]], [t[hard]]
    for i, (p, tol) in q.items():
        lg = np.log(p / (1 - p))
        A += [G[i:i + 1], -G[i:i + 1]]
        b += [np.array([tol - lg]), np.array([tol + lg])]
    m, M = _lp(np.concatenate(A), np.concatenate(b), c)
    rc, out, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--json", "-", "--quiet")
    assert rc == 0, err
    assert "1 BTL comparison(s) with tolerance 0 are equalities" in err  # row 7: no tolerance
    (a,) = json.loads(out)["audits"]
    assert a["m"] == pytest.approx(m, abs=1e-7) and a["M"] == pytest.approx(M, abs=1e-7)
    m0, M0 = _lp(G, t, c)
    assert M - m < M0 - m0 - 1e-6  # the bands say more than the hard labels
    rows[2]["probability"] = 1.0
    _write(prefs, rows)
    rc, _, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--quiet")
    assert rc == 2 and "line 3" in err and "'probability'" in err and "write the row without a probability" in err


@pytest.mark.parametrize("reward", ["box", "l2"])
def test_certify_contains_the_exact_bounds_and_certifies_the_loss(tmp_path, capsys, reward):
    prefs, samples, G, t, c, x, _ = _log(tmp_path, seed=2)
    opts = ["--lower", "-0.5", "--upper", "2"] if reward == "box" else ["--reward", "l2", "--radius", "1.5"]
    rc, out, err = run(capsys, "audit-prefs", prefs, "--samples", samples, "--certify", "--json", "-", "--quiet",
                       *opts)
    assert rc == 0, err
    (a,) = json.loads(out)["audits"]
    ce = a["certificate"]
    assert set(ce) == {"m_lower", "m_upper", "M_lower", "M_upper"}
    if reward == "box":
        m, M = _lp(G, t, c, -0.5, 2.0)
    else:
        pytest.importorskip("clarabel")
        m, M = _ball(G, t, c, 1.5)
    slack = 1e-6  # the reference solvers' own tolerances (HiGHS 1e-9, Clarabel about 1e-8 relative)
    assert ce["m_lower"] - slack <= m <= ce["m_upper"] + slack
    assert ce["M_lower"] - slack <= M <= ce["M_upper"] + slack
    # certified widths: at most 0.01 of the objective's scale (the features' units here)
    assert ce["m_upper"] - ce["m_lower"] <= 1e-2 and ce["M_upper"] - ce["M_lower"] <= 1e-2
    (e,) = a["estimates"]
    assert e["worst_case_loss"] == pytest.approx(max(x - ce["m_lower"], ce["M_upper"] - x), abs=1e-12)
    rc, out, _ = run(capsys, "audit-prefs", prefs, "--samples", samples, "--json", "-", "--quiet", *opts)
    assert rc == 0 and "certificate" not in json.loads(out)["audits"][0]
