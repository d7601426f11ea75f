"""robrel_torch.io.read_environments: transitions CSVs and initial laws, against dense numpy tensors built by hand."""

import itertools

import numpy as np
import pytest
import torch

from robrel_torch.errors import InputDataError
from robrel_torch.io.read_environments import read_environments, read_initial, read_transitions
from np_reference import write_csv as _write

H, S, A = 3, 2, 2


def _law(seed):
    rng = np.random.default_rng(seed)
    p = rng.random((H, S, A, S))
    return p / p.sum(-1, keepdims=True)


def _staged_rows(p, steps):
    return [(h, s, a, s2, repr(float(p[h, s, a, s2])))
            for h in steps for s, a, s2 in itertools.product(range(S), range(A), range(S))]


def test_staged_transitions_equal_the_written_tensor(tmp_path):
    p = _law(0)
    _write(tmp_path / "t.csv", ["step", "state", "action", "next_state", "prob"], _staged_rows(p, range(H)))
    got = read_transitions(tmp_path, "t.csv", "environment.main.transitions", H, S, A)
    np.testing.assert_array_equal(got.numpy(), p)  # repr round-trips float64 exactly


def test_last_step_is_optional_and_a_stay_put_placeholder(tmp_path):
    p = _law(1)
    _write(tmp_path / "t.csv", ["step", "state", "action", "next_state", "prob"], _staged_rows(p, range(H - 1)))
    got = read_transitions(tmp_path, "t.csv", "k", H, S, A).numpy()
    np.testing.assert_array_equal(got[:H - 1], p[:H - 1])
    np.testing.assert_array_equal(got[H - 1], np.broadcast_to(np.eye(S)[:, None, :], (S, A, S)))


def test_stationary_transitions_repeat_at_every_step(tmp_path):
    q = _law(2)[0]
    rows = [(s, a, s2, repr(float(q[s, a, s2]))) for s, a, s2 in itertools.product(range(S), range(A), range(S))]
    _write(tmp_path / "t.csv", ["state", "action", "next_state", "prob"], rows)
    got = read_transitions(tmp_path, "t.csv", "k", H, S, A).numpy()
    for h in range(H):
        np.testing.assert_array_equal(got[h], q)


def test_transition_errors_name_row_and_column(tmp_path):
    hdr = ["state", "action", "next_state", "prob"]
    good = [(0, 0, 0, 1), (0, 1, 1, 1), (1, 0, 0, 1), (1, 1, 1, 1)]
    cases = [
        (good + [(0, 0, 0, 1)], r"t\.csv row 6: duplicate \(step, state, action, next_state\) = \(\*, 0, 0, 0\); "
                                r"first given in row 2"),
        ([(0, 0, 0, 0.5)] + good[1:], r"t\.csv row 2, column 'prob': probabilities of state 0, action 0 sum to 0\.5"),
        (good[1:], r"t\.csv: no rows for state 0, action 0"),
        ([(0, 0, 2, 1)] + good[1:], r"t\.csv row 2, column 'next_state': next_state 2 is out of range 0\.\.1"),
        ([(0, 0, 0, -1)] + good[1:], r"t\.csv row 2, column 'prob': expected a non-negative probability"),
    ]
    for rows, msg in cases:
        _write(tmp_path / "t.csv", hdr, rows)
        with pytest.raises(InputDataError, match=msg):
            read_transitions(tmp_path, "t.csv", "k", H, S, A)
    # an invalid explicit law at the unused last step is still an error
    p = _law(3)
    rows = _staged_rows(p, range(H - 1)) + [(H - 1, 0, 0, 0, "0.4")]
    _write(tmp_path / "s.csv", ["step"] + hdr, rows)
    with pytest.raises(InputDataError, match=r"s\.csv row \d+, column 'prob': probabilities of step 2, state 0, "
                                             r"action 0 sum to 0\.4"):
        read_transitions(tmp_path, "s.csv", "k", H, S, A)


@pytest.mark.parametrize("off, ok", [(2e-6, False), (-2e-6, False), (5e-7, True), (-5e-7, True)])
def test_a_row_sum_is_checked_to_1e_6(tmp_path, off, ok):
    """A ``(state, action)`` whose probabilities sum to ``1 + off``: refused 2e-6 off (naming its first row and
    the ``prob`` column), read 5e-7 off (``PROBABILITY_TOLERANCE = 1e-6``, written as numbers here)."""
    hdr = ["state", "action", "next_state", "prob"]
    rows = [(0, 0, 0, 0.25), (0, 0, 1, repr(0.75 + off)), (0, 1, 1, 1), (1, 0, 0, 1), (1, 1, 1, 1)]
    _write(tmp_path / "t.csv", hdr, rows)
    if ok:
        got = read_transitions(tmp_path, "t.csv", "k", H, S, A)
        assert float(got[0, 0, 0, 1]) == 0.75 + off
        return
    with pytest.raises(InputDataError, match=r"t\.csv row 2, column 'prob': probabilities of state 0, action 0 sum to"):
        read_transitions(tmp_path, "t.csv", "k", H, S, A)


def test_read_initial():
    assert read_initial({"initial_state": 1}, "environment.e", 3).tolist() == [0.0, 1.0, 0.0]
    mu = read_initial({"initial": [[0, 0.25], [2, 0.75]]}, "environment.e", 3)
    assert mu.tolist() == [0.25, 0.0, 0.75]
    cases = [({}, r"environment\.e\.initial_state: give exactly one"),
             ({"initial_state": 0, "initial": [[0, 1.0]]}, "give exactly one"),
             ({"initial_state": 3}, r"environment\.e\.initial_state: 3 out of range 0\.\.2"),
             ({"initial": []}, r"environment\.e\.initial: expected a non-empty list"),
             ({"initial": [[0, 0.5, 1]]}, r"environment\.e\.initial\[0\]: expected a \[state, prob\] pair"),
             ({"initial": [[0, -0.5], [1, 1.5]]}, r"initial\[0\]: negative probability"),
             ({"initial": [[0, 0.5], [0, 0.5]]}, r"initial\[1\]: state 0 given twice"),
             ({"initial": [[0, 0.5], [1, 0.4]]}, r"environment\.e\.initial: probabilities sum to 0\.9")]
    for env, msg in cases:
        with pytest.raises(InputDataError, match=rf"^bundle\.toml: .*{msg}"):
            read_initial(env, "environment.e", 3)


def test_read_environments_in_manifest_order(tmp_path):
    q = _law(4)[0]
    rows = [(s, a, s2, repr(float(q[s, a, s2]))) for s, a, s2 in itertools.product(range(S), range(A), range(S))]
    _write(tmp_path / "t.csv", ["state", "action", "next_state", "prob"], rows)
    man = {"environment": {"z": {"transitions": "t.csv", "initial_state": 1},
                           "a": {"transitions": "t.csv", "initial": [[0, 0.5], [1, 0.5]]}}}
    envs = read_environments(man, tmp_path, H, S, A)
    assert list(envs) == ["z", "a"]
    assert envs["z"].initial.tolist() == [0.0, 1.0]
    torch.testing.assert_close(envs["a"].transitions[1], torch.as_tensor(q), rtol=0, atol=0)
    assert read_environments({}, tmp_path, H, S, A) == {}
    with pytest.raises(InputDataError, match=r"^bundle\.toml: environment: expected tables"):
        read_environments({"environment": 3}, tmp_path, H, S, A)
    with pytest.raises(InputDataError, match=r"^bundle\.toml: environment\.z\.transitions: missing required key"):
        read_environments({"environment": {"z": {"initial_state": 0}}}, tmp_path, H, S, A)
    with pytest.raises(InputDataError, match=r"^bundle\.toml: environment\.z\.colour: unknown key"):
        read_environments({"environment": {"z": {"transitions": "t.csv", "initial_state": 0, "colour": 1}}},
                          tmp_path, H, S, A)
