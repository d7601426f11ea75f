"""solve_audits (io/named_audits.py): stacked chunks through the one pipeline, error isolation, the
solver that ran, journaling, and the default method ("auto")."""

import pytest
import torch

import robrel_torch.auditing.pipeline as pipeline
from robrel_torch import FeasibleSet, InputDataError, RobrelError
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.io.named_audits import solve_audits
from robrel_torch.auditing.pipeline import audit_objective
from robrel_torch.io import read_bundle
from robrel_torch.solvers.pdhg import PDHGConfig
from robrel_torch.solvers.pdsm import PDSMConfig
from robrel_torch.solvers.table import choose_method

from conftest import Problem

CFG = PDHGConfig(warn=False)


def _bundle(tmp_path, **kw):
    p = Problem(tmp_path / "b", **kw)
    return read_bundle(p.path)


def _poison(monkeypatch, labels):
    """The pipeline's solver raises for any batch holding the feasible set labelled ``labels``."""
    real = pipeline.solve_bounds
    calls = []

    def solve(fs, c, **kw):
        calls.append(len(fs.labels) if fs.batch_shape else 1)
        if labels in (fs.labels if fs.batch_shape else (fs.labels,)):
            raise RobrelError("poisoned solve")
        return real(fs, c, **kw)

    monkeypatch.setattr(pipeline, "solve_bounds", solve)
    return calls


@pytest.mark.parametrize("method,config,ran", [("pdhg", CFG, "pdhg"), ("auto", CFG, "pdhg"), ("auto", None, "lp")])
def test_one_failing_audit_never_loses_the_others(tmp_path, monkeypatch, method, config, ran):
    b = _bundle(tmp_path, audits=("a", "b", "c"), bad_audit="b")
    # a (feasible), b (empty), d (its solver fails), c (feasible)
    audits = [("a", b.audits["a"]), ("b", b.audits["b"]), ("d", b.audits["c"]), ("c", b.audits["a"])]
    _poison(monkeypatch, b.audits["c"].labels)
    seen = []
    entries = solve_audits(audits, b.c, method=method, config=config, estimates=b.estimates,
                           reward_models=b.reward_models, on_entry=seen.append)
    assert [e["audit"] for e in entries] == ["a", "b", "d", "c"] and sorted(e["audit"] for e in seen) == list("abcd")
    # the empty audit: its conflicting constraint named by the diagnosis (the -100 row of the bundle)
    assert entries[1]["error"]["type"] == "InfeasibleFeedbackError"
    assert entries[1]["error"]["conflicting"] == ["preferences.csv row 7"]
    assert entries[2]["error"] == {"type": "RobrelError", "message": "poisoned solve"}
    H = 3
    for e in (entries[0], entries[3]):
        fs = b.audits["a"]
        assert e["solver"]["method"] == ran
        # isolated: solved alone, so exactly what the pipeline gives on that audit alone
        alone = audit_objective(FeasibleSet.stack([fs]), b.c, method=ran, config=config if ran != "lp" else None)
        assert e["m"] == float(alone.m[0]) and e["M"] == float(alone.M[0])
        # and within the solver's accuracy of the exact LP (PDHG stops at a gap of 5e-3 H; the LP is exact)
        tol = 1e-9 if ran == "lp" else 0.01 * H
        assert abs(e["m"] - float(lp_bound(fs, b.c, "min").value)) <= tol
        assert abs(e["M"] - float(lp_bound(fs, b.c, "max").value)) <= tol


def test_empty_audits_leave_the_rest_of_the_chunk_batched(tmp_path, monkeypatch):
    b = _bundle(tmp_path, audits=("a", "b", "c"), bad_audit="b")
    calls = _poison(monkeypatch, ())
    entries = solve_audits(list(b.audits.items()), b.c, method="pdhg", config=CFG)
    assert calls == [2]  # one batched solve of a and c, after the feasibility step found b empty
    assert "error" in entries[1] and "error" not in entries[0] and "error" not in entries[2]
    both = audit_objective(FeasibleSet.stack([b.audits["a"], b.audits["c"]]), b.c, method="pdhg", config=CFG)
    assert [entries[0]["m"], entries[2]["m"]] == both.m.tolist()


def test_infeasibility_found_by_the_lp_is_isolated_and_diagnosed(tmp_path):
    b = _bundle(tmp_path, audits=("a", "b", "c"), bad_audit="b")
    entries = solve_audits(list(b.audits.items()), b.c, method="lp", check_feasibility=False)
    assert entries[1]["error"]["type"] == "InfeasibleFeedbackError"
    assert entries[1]["error"]["conflicting"] == ["preferences.csv row 7"]
    assert [entries[0]["solver"]["method"], entries[2]["solver"]["method"]] == ["lp", "lp"]


def test_lp_audits_are_journaled_one_by_one(tmp_path, monkeypatch):
    b = _bundle(tmp_path, audits=("a", "b", "c"))
    calls = _poison(monkeypatch, ())

    def stop(entry):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        solve_audits(list(b.audits.items()), b.c, method="lp", on_entry=stop)
    assert calls == [1]  # the first audit's entry reached the journal before the second was solved


def test_default_method_is_auto_and_the_entry_names_the_solver_that_ran(tmp_path):
    b = _bundle(tmp_path, audits=("a", "b"))
    entries = solve_audits(list(b.audits.items()), b.c)
    assert [e["solver"]["method"] for e in entries] == [choose_method(b.audits["a"])] * 2 == ["lp", "lp"]
    pdsm = solve_audits(list(b.audits.items()), b.c, config=PDSMConfig(iterations=300, warn=False))
    assert [e["solver"]["method"] for e in pdsm] == ["pdsm", "pdsm"]  # the config names its solver
    assert all(isinstance(e["solver"]["iterations"], int) for e in pdsm)


def test_bad_method_config_or_chunk_size_is_a_usage_error(tmp_path):
    b = _bundle(tmp_path, audits=("a",))
    audits = list(b.audits.items())
    with pytest.raises(InputDataError, match="method must be one of"):
        solve_audits(audits, b.c, method="simplex")
    with pytest.raises(InputDataError, match="takes PDHGConfig"):
        solve_audits(audits, b.c, method="pdhg", config=PDSMConfig())
    with pytest.raises(InputDataError, match="chunk_size"):
        solve_audits(audits, b.c, chunk_size=0)
    assert solve_audits([], b.c) == []


def test_chunks_are_batched_solves_of_the_pipeline(tmp_path):
    b = _bundle(tmp_path, audits=("a", "b", "c"))
    audits = list(b.audits.items())
    cfg = PDSMConfig(iterations=400, warn=False)
    entries = solve_audits(audits, b.c, method="pdsm", config=cfg, chunk_size=2)
    first = audit_objective(FeasibleSet.stack([b.audits["a"], b.audits["b"]]), b.c, method="pdsm", config=cfg)
    last = audit_objective(FeasibleSet.stack([b.audits["c"]]), b.c, method="pdsm", config=cfg)
    assert [e["m"] for e in entries] == first.m.tolist() + last.m.tolist()
    assert [e["M"] for e in entries] == first.M.tolist() + last.M.tolist()
    assert torch.is_tensor(first.slater_slack) and first.slater_slack.shape == (2,)


@pytest.mark.parametrize("config", [None, PDSMConfig(iterations=400, warn=False)])
def test_batch_audits_solve_pdsm_without_a_history(tmp_path, monkeypatch, config):
    """The entries carry no solver trace, so every PDSM chunk runs with ``history=False`` (the user's other
    settings kept); the entries are those of the same solve with the trace."""
    import robrel_torch.io.named_audits as named

    b = _bundle(tmp_path, audits=("a", "b", "c"))
    audits = list(b.audits.items())
    seen = []
    real = named.audit_objective

    def spy(*args, **kw):
        seen.append(kw["config"])
        return real(*args, **kw)

    monkeypatch.setattr(named, "audit_objective", spy)
    entries = solve_audits(audits, b.c, method="pdsm", config=config, chunk_size=2)
    assert len(seen) == 2 and all(isinstance(c, PDSMConfig) and c.history is False for c in seen)
    if config is not None:
        assert all(c.iterations == 400 and c.warn is False for c in seen)
    cfg = config or PDSMConfig()
    traced = audit_objective(FeasibleSet.stack([b.audits["a"], b.audits["b"]]), b.c, method="pdsm", config=cfg)
    assert traced.min_result.history is not None
    assert [e["m"] for e in entries[:2]] == traced.m.tolist() and [e["M"] for e in entries[:2]] == traced.M.tolist()


@pytest.mark.parametrize("method", ["lp", "pdsm"])
def test_reward_audits_are_deployments_with_isolated_failures(tmp_path, method):
    from robrel_torch.auditing.reward_deployment import deploy_reward
    from robrel_torch.io.named_audits import solve_reward_audits

    b = _bundle(tmp_path, features=True, audits=("a", "b", "c"), bad_audit="b")
    config = PDSMConfig(warn=False) if method == "pdsm" else None
    seen = []
    entries = solve_reward_audits(list(b.audits.items()), method=method, config=config,
                                  reward_models=b.reward_models, on_entry=seen.append)
    assert [e["audit"] for e in entries] == ["a", "b", "c"] and len(seen) == 3
    assert entries[1]["error"]["type"] == "InfeasibleFeedbackError"
    assert entries[1]["error"]["conflicting"] == ["preferences.csv row 7"]
    for e in (entries[0], entries[2]):
        fs = b.audits[e["audit"]]
        assert set(e) == {"audit", "center", "radius", "diameter", "lower", "upper", "center_in_feasible_set",
                          "estimates", "solver"}
        exact = deploy_reward(fs, rewards=[theta for _, theta in b.reward_models], method="lp")
        tol = 1e-9 if method == "lp" else 6e-3  # PDSM: tol * H per bound
        assert e["lower"] == pytest.approx(exact.lower.tolist(), abs=tol)
        assert e["upper"] == pytest.approx(exact.upper.tolist(), abs=tol)
        assert e["center"] == pytest.approx(exact.center.tolist(), abs=tol)
        assert e["radius"] == pytest.approx(float(exact.radius), abs=tol)
        assert e["diameter"] == pytest.approx(float(exact.diameter), abs=2 * tol)
        (est,) = e["estimates"]
        assert est["source"] == "models/theta.csv" and set(est) == {"source", "worst_case_loss", "in_feasible_set"}
        assert est["worst_case_loss"] == pytest.approx(float(exact.reward_estimates[0].worst_case_loss), abs=tol)
        assert e["solver"]["method"] == method


def test_reward_audits_run_pdsm_with_the_deployment_tolerance():
    """A ``kind = "reward"`` batch without a config gets ``deploy_reward``'s PDSM tolerance (its ranges within
    0.01 H of the LP's on a tight feature set where the solver's default ``tol`` ends 0.02 H away); a given config
    keeps its own."""
    from robrel_torch.auditing.reward_deployment import deploy_reward
    from robrel_torch.io.named_audits import solve_reward_audits
    from robrel_torch.testing import random_problem

    H = 6
    fs = random_problem(10, 3, H, seed=4, demonstrations=1, trajectory_comparisons=60, policy_comparisons=2,
                        features=8, slack=0.02).feasible_set  # seed 3 until stop 38's tolerance unit
    exact = deploy_reward(fs, method="lp")

    def error(entry):
        return max(float((torch.tensor(entry["lower"]) - exact.lower).abs().max()),
                   float((torch.tensor(entry["upper"]) - exact.upper).abs().max()))

    (default,) = solve_reward_audits([("a", fs)], method="pdsm")
    (given,) = solve_reward_audits([("a", fs)], method="pdsm", config=PDSMConfig(warn=False))
    assert error(default) <= 0.01 * H < error(given)
