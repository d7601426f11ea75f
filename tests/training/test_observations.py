"""Observation encodings: integers, one-hot rows (checked), an observation matrix, a function.

Reference for the matrix encoding: seals Random-v0 itself, whose ``step`` infos carry the true state
(``"new_state"``) of every observation it emits.
"""

import numpy as np
import pytest
import torch

from robrel_torch import InputDataError
from robrel_torch.training.observations import ObservationEncoding, default_encoding


def test_integer_observations_are_checked():
    enc = ObservationEncoding.integer(4, n_states=5, start=2)
    assert enc.states(np.array([2, 5, 3])).tolist() == [0, 3, 1]
    assert enc.states(np.array([2.0, 4.0])).tolist() == [0, 2]  # whole floats are fine
    with pytest.raises(InputDataError, match=r"step 1: observation 2\.5 is not an integer state"):
        enc.states(np.array([2, 2.5]), lambda i: f"step {i}")
    with pytest.raises(InputDataError, match=r"at index 0: observation 6 is state 4, out of range 0\.\.3"):
        enc.states(np.array([6]))
    assert enc.observations(torch.tensor([0, 3])).tolist() == [2, 5]


def test_one_hot_rows_are_checked_not_arg_maxed():
    enc = ObservationEncoding.one_hot(3)
    assert enc.states(np.eye(3)[[2, 0, 1]]).tolist() == [2, 0, 1]
    for bad in ([0.2, 0.8, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]):
        with pytest.raises(InputDataError, match=r"pair 0 fragment 1 step 1: observation \[.*\] is not one-hot"):
            enc.states(np.array([[1.0, 0, 0], bad]), lambda i: f"pair 0 fragment 1 step {i}")
    with pytest.raises(InputDataError, match="expected one-hot rows of 3 entries"):
        enc.states(np.zeros((2, 4)))


def test_observation_matrix_names_the_state_or_the_offending_observation():
    m = np.array([[0.5, -1.0], [2.0, 0.0], [0.0, 3.0]], dtype=np.float32)
    enc = ObservationEncoding.from_matrix(m, n_states=4)
    assert (enc.n_states, enc.n_observed) == (4, 3)
    assert enc.states(m[[1, 2, 0, 1]]).tolist() == [1, 2, 0, 1]
    with pytest.raises(InputDataError, match=r"at index 1: observation \[2\.1, 0\] is no state's observation "
                                             r"\(nearest: state 1, max-abs distance 0\.1"):
        enc.states(np.array([[0.5, -1.0], [2.1, 0.0]]))
    with pytest.raises(InputDataError, match="states 0 and 2 have the same observation"):
        ObservationEncoding.from_matrix(np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]]))
    np.testing.assert_array_equal(enc.observations(torch.tensor([2, 0])), m[[2, 0]].astype(np.float64))


def test_function_encoding():
    names = {"a": 0, "b": 1}
    enc = ObservationEncoding.from_function(names.__getitem__, 2, to_observation="ab".__getitem__)
    assert enc.states(np.array(["b", "a"])).tolist() == [1, 0]
    with pytest.raises(InputDataError, match=r"at index 0: the observation mapping failed on 'c'"):
        enc.states(np.array(["c"]))
    assert enc.observations(torch.tensor([1])).tolist() == ["b"]
    no_inverse = ObservationEncoding.from_function(names.__getitem__, 2)
    with pytest.raises(InputDataError, match="to_observation"):
        no_inverse.observations(torch.tensor([0]))


def test_seals_observation_vectors_need_the_observation_matrix():
    """seals Random-v0 emits 5-dim vectors for 16 states: the default refuses them (they are not one-hot) instead of
    arg-maxing them; the env's observation_matrix names every state as the env itself reports it."""
    gym = pytest.importorskip("gymnasium")
    pytest.importorskip("seals")
    env = gym.make("seals/Random-v0")
    obs, _ = env.reset(seed=0)
    seen, truth = [obs], [int(env.unwrapped.state)]
    rng = np.random.default_rng(0)
    for _ in range(60):
        obs, _, term, trunc, info = env.step(int(rng.integers(3)))
        seen.append(obs)
        truth.append(int(info["new_state"]))
        if term or trunc:
            obs, _ = env.reset(seed=int(rng.integers(1000)))
            seen.append(obs)
            truth.append(int(env.unwrapped.state))
    seen = np.stack(seen)
    assert seen.shape[1] == 5 and env.unwrapped.state_dim == 16
    with pytest.raises(InputDataError, match="is not one-hot"):
        default_encoding(seen, 16).states(seen)
    enc = ObservationEncoding.for_env(env)
    assert enc.kind == "matrix" and enc.states(seen).tolist() == truth
    assert ObservationEncoding.for_env(gym.make("FrozenLake-v1"), n_states=17).kind == "integer"
    with pytest.raises(InputDataError, match="neither integer states nor one-hot rows"):
        default_encoding(np.zeros((3, 20)), 16)


@pytest.mark.parametrize("apart, ok", [(1.5e-6, False), (2.0e-6, False), (2.5e-6, True)])
def test_observation_rows_must_lie_further_apart_than_twice_the_tolerance(apart, ok):
    """With ``atol = 1e-6`` two states' rows 1.5e-6 or 2e-6 apart (max-abs) are refused: an observation within
    ``atol`` of both could not be told apart; 2.5e-6 apart they are two states, and an observation within ``atol``
    of one of them is that state."""
    m = np.array([[0.0, 0.0], [apart, 0.0], [1.0, 1.0]])
    if not ok:
        with pytest.raises(InputDataError, match="states 0 and 1"):
            ObservationEncoding.from_matrix(m, atol=1e-6)
        return
    enc = ObservationEncoding.from_matrix(m, atol=1e-6)
    assert enc.states(np.array([[apart - 0.9e-6, 0.0], [0.9e-6, 0.0]])).tolist() == [1, 0]
