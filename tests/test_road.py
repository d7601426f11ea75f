"""The bundled reconstruction of the paper's road experiment (section 6, appendix G)."""

import filecmp
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from robrel_torch import PDSMConfig, audit
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.solvers.pdsm import pdsm_bounds
from robrel_torch.app.cli import main
from robrel_torch.auditing.discretization import grid_bounds
from robrel_torch.io import read_bundle

ROOT = Path(__file__).resolve().parents[1]
ROAD = ROOT / "datasets" / "road"
THETA_STAR = torch.tensor([0.7, 0.1, 0.2], dtype=torch.float64)


@pytest.fixture(scope="module")
def road():
    b = read_bundle(ROAD)
    return b, b.audits["default"], b.d1 - b.d2


@pytest.fixture(scope="module")
def exact(road):
    _, fs, c = road
    return lp_bound(fs, c, "min"), lp_bound(fs, c, "max")


def test_target_reward_and_application(road):
    b, fs, c = road
    assert b.space.shape == (5, 12, 3) and b.space.dim == 3
    dj = float((c * b.space.reward(THETA_STAR)).sum())
    assert abs(dj - 0.39) <= 0.005
    assert bool(fs.contains(THETA_STAR))
    assert torch.allclose(b.reward_models[0][1], THETA_STAR)
    # the paper's thresholds and feedback counts
    assert fs.tc_t.tolist() == [0.3, 1.0, -0.5]
    assert fs.pc_t.tolist() == [0.0, 0.5] and fs.demo_t.tolist() == [1.0]


def test_exact_bounds_match_the_paper(exact):
    lo, hi = exact
    assert abs(float(lo.value) - (-0.62)) <= 0.005
    assert abs(float(hi.value) - 1.02) <= 0.005


def test_converged_pdsm_matches_the_lp(road, exact):
    _, fs, c = road
    rm, rM = pdsm_bounds(fs, c)
    assert rm.status == "converged"
    assert abs(float(rm.value - exact[0].value)) <= 0.005 and abs(float(rM.value - exact[1].value)) <= 0.005


def test_paper_settings_run_is_reported_not_converged(road, exact):
    _, fs, c = road
    rm, rM = pdsm_bounds(fs, c, PDSMConfig.paper(iterations=1200, step_size=0.01))
    assert rm.iterations == 1200 and rm.status == "max_iterations"
    # unconverged but in the right region; its dual bounds stay certified
    assert abs(float(rm.value - exact[0].value)) < 0.2 and abs(float(rM.value - exact[1].value)) < 0.2
    assert float(rm.dual_bound) <= float(exact[0].value) + 1e-9 and float(rM.dual_bound) >= float(exact[1].value) - 1e-9


def test_grid_validation_within_resolution(road, exact):
    _, fs, c = road
    g = grid_bounds(fs, c, step=0.02)
    lo, hi = (float(r.value) for r in exact)
    assert lo <= g.m + 1e-9 and g.M <= hi + 1e-9  # grid points are feasible
    assert g.m - lo <= g.resolution and hi - g.M <= g.resolution


def test_robust_estimate_and_diameter(road):
    b, fs, c = road
    rep = audit(fs, b.d1, b.d2, method="lp", rewards=[THETA_STAR])
    dj = rep.reward_estimates[0].x
    assert abs(float(rep.x_robust) - dj) <= float(rep.uninformativeness)
    # an arbitrary feasible reward can err by the diameter M - m = 2 I (about 1.64)
    assert float(rep.M - rep.m) == pytest.approx(2 * float(rep.uninformativeness))
    assert abs(float(rep.M - rep.m) - 1.64) <= 0.01


def test_robrel_audit_without_argument_from_any_directory(tmp_path):
    out = tmp_path / "report.json"
    proc = subprocess.run([sys.executable, "-m", "robrel_torch", "audit", "--quiet", "--json", str(out)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(out.read_text())
    a = rep["audits"][0]
    assert abs(a["m"] + 0.62) <= 0.005 and abs(a["M"] - 1.02) <= 0.005
    assert a["estimates"][0]["in_feasible_set"] is True
    assert "uninformativeness" in proc.stdout


def test_paper_settings_file(tmp_path, capsys):
    code = main(["audit", "--quiet", "--settings", str(ROOT / "audits" / "road_paper_settings.toml"),
                 "--json", str(tmp_path / "r.json")])
    assert code == 0
    a = json.loads((tmp_path / "r.json").read_text())["audits"][0]
    assert a["solver"]["iterations"] == 1200


def test_plot_command_writes_the_figures(tmp_path, capsys):
    assert main(["plot", "--out", str(tmp_path), "--grid-step", "0.05"]) == 0
    for name in ("feasible_set.png", "maps.png", "pdsm_trajectories.png"):
        assert (tmp_path / name).stat().st_size > 5000


def test_make_road_rebuilds_the_bundle_identically(tmp_path):
    proc = subprocess.run([sys.executable, str(ROAD / "make_road.py"), str(tmp_path / "road")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    cmp = filecmp.dircmp(ROAD, tmp_path / "road")
    for name in ("bundle.toml", "features.csv", "policies.csv", "trajectories.csv", "preferences.csv", "maps.csv"):
        assert filecmp.cmp(ROAD / name, tmp_path / "road" / name, shallow=False), name
    for name in ("road.csv", "comparisons.csv", "demonstration.csv"):
        assert filecmp.cmp(ROAD / "transitions" / name, tmp_path / "road" / "transitions" / name, shallow=False)
    del cmp
