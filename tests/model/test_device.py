"""One device check for the whole API: an unavailable device is an InputDataError naming it, never torch's raw
``AssertionError: Torch not compiled with CUDA enabled``."""

import pytest
import torch

from robrel_torch import InputDataError, RewardSpace, audit
from robrel_torch.solvers.table import solve_bounds
from robrel_torch.model.device import check_device
from robrel_torch.testing import random_problem

CUDA = torch.cuda.is_available()


def test_cpu_and_none():
    assert check_device(None) is None
    assert check_device("cpu") == torch.device("cpu") == check_device(torch.device("cpu"))


@pytest.mark.parametrize("device,needle", [
    ("bogus", "not a torch device"),
    ("cuda:x", "not a torch device"),
    ("mps", "runs on 'cpu' or 'cuda[:N]'"),
    ("meta", "runs on 'cpu' or 'cuda[:N]'"),
    ("cuda:99", "this machine has" if CUDA else "CUDA is not available"),
])
def test_bad_devices(device, needle):
    with pytest.raises(InputDataError) as info:
        check_device(device)
    assert str(info.value).startswith(f"device '{device}': ") and needle in str(info.value)


@pytest.mark.skipif(CUDA, reason="CUDA is available here")
def test_every_entry_point_says_cuda_is_not_available():
    pr = random_problem(4, 2, 3, seed=0)
    fs, c = pr.feasible_set, pr.d_pi1 - pr.d_pi2
    calls = {
        "FeasibleSet.to": lambda: fs.to("cuda"),
        "RewardSpace.to": lambda: fs.space.to("cuda"),
        "RewardSpace.tabular": lambda: RewardSpace.tabular(3, 4, 2, device="cuda"),
        "audit": lambda: audit(fs, pr.d_pi1, pr.d_pi2, device="cuda"),
        "solve_bounds": lambda: solve_bounds(fs, c, device="cuda"),
    }
    for name, call in calls.items():
        with pytest.raises(InputDataError, match=r"device 'cuda': CUDA is not available on this machine"):
            call()


def test_solve_bounds_on_a_device_matches():
    pr = random_problem(4, 2, 3, seed=0)
    fs, c = pr.feasible_set, pr.d_pi1 - pr.d_pi2
    here = solve_bounds(fs, c, method="lp")
    there = solve_bounds(fs, c, method="lp", device="cuda" if CUDA else "cpu")
    assert [float(r.value) for r in there] == pytest.approx([float(r.value) for r in here], abs=1e-9)
