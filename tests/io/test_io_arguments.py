"""Wrong arguments to the readers and the batch solver of `robrel_torch.io` are `InputDataError`s naming them.

Found by calling each 40 times with one argument replaced by a random wrong value: `read_bundle(None)` raised
"expected str, bytes or os.PathLike object, not NoneType" (a `TypeError` naming neither the argument nor the
function), `pick_policies(samples, "ab")` an `IndexError`, `solve_audits(audits, c, chunk_size=[2])` "int()
argument must be ...", `solve_audits(audits, c, estimates="0.5")` "could not convert string to float".
"""

from pathlib import Path

import numpy as np
import torch

from robrel_torch.io import read_bundle
from robrel_torch.io.named_audits import solve_audits
from robrel_torch.io.policy_samples import pick_policies, read_policy_samples
from robrel_torch.io.preference_log import read_preference_log

from conftest import assert_names_argument, wrong_argument_cases

DATA = Path(__file__).resolve().parents[2] / "datasets"
ROAD, TOY = DATA / "road", DATA / "rlhf-toy"
B = read_bundle(ROAD)
AUDITS = list(B.audits.items())
SAMPLES = read_policy_samples(TOY / "samples.jsonl")

CASES = [
    ("read_bundle: path: expected a path (str or os.PathLike), got NoneType", lambda: read_bundle(None)),
    ("read_bundle: path: expected a path (str or os.PathLike), got bytes", lambda: read_bundle(b"datasets/road")),
    ("read_bundle: path: empty path", lambda: read_bundle("")),
    ("read_bundle: preferences must be true or false", lambda: read_bundle(ROAD, preferences="no")),
    ("path: expected a path (str or os.PathLike), got int", lambda: read_preference_log(3)),
    ("path: expected a path (str or os.PathLike), got list", lambda: read_policy_samples(["samples.jsonl"])),
    ("pick_policies: samples must be PolicySamples", lambda: pick_policies({"sft": 1}, None)),
    ("--policies: expected two policy names P1,P2, got 'ab'", lambda: pick_policies(SAMPLES, "ab")),
    ("--policies: expected two policy names P1,P2", lambda: pick_policies(SAMPLES, ("sft",))),
    ("audits: expected a list of (name, FeasibleSet) pairs, got dict", lambda: solve_audits(B.audits, B.c)),
    ("audits[0]: expected a (name, FeasibleSet) pair", lambda: solve_audits([AUDITS[0][1]], B.c)),
    ("chunk_size: expected a positive integer, got [2]", lambda: solve_audits(AUDITS, B.c, chunk_size=[2])),
    ("chunk_size: expected a positive integer, got 2.0", lambda: solve_audits(AUDITS, B.c, chunk_size=2.0)),
    ("estimates: expected a list of finite numbers", lambda: solve_audits(AUDITS, B.c, estimates="0.5")),
    ("estimates: expected a list of finite numbers", lambda: solve_audits(AUDITS, B.c, estimates=[float("nan")])),
    ("certify must be true or false", lambda: solve_audits(AUDITS, B.c, certify="yes")),
    ("check_feasibility must be true or false", lambda: solve_audits(AUDITS, B.c, check_feasibility=None)),
    ("method must be one of", lambda: solve_audits(AUDITS, B.c, method=["lp"])),
    ("relax: expected one of", lambda: solve_audits(AUDITS, B.c, relax=torch.ones(2))),
]


@wrong_argument_cases(CASES)
def test_a_wrong_argument_is_an_input_data_error_naming_it(expected, build):
    assert_names_argument(expected, build)


def test_the_right_arguments_still_run():
    """Paths as `str` or `Path`, NumPy numbers for the chunk size and the estimates."""
    assert read_bundle(str(ROAD)).audits.keys() == B.audits.keys()
    entries = solve_audits(AUDITS, B.c, method="lp", chunk_size=np.int64(2), estimates=[np.float64(0.5)])
    assert len(entries) == len(AUDITS) and "error" not in entries[0]
    assert pick_policies(SAMPLES, ["rlhf-v2", "sft"]) == ("rlhf-v2", "sft")


def test_an_empty_bundle_argument_is_a_usage_error(capsys):
    """`robrel validate ""` had read the current folder (an empty path is `Path(".")`)."""
    from robrel_torch.app.cli import main

    for command in ("validate", "audit"):
        assert main([command, " "]) == 2
        assert capsys.readouterr().err.strip().splitlines()[-1].endswith(
            "BUNDLE: an empty path; give the bundle directory (or none: the bundled example)")
