"""robrel_torch.errors: the exception hierarchy and InfeasibleFeedbackError's attributes."""

import warnings

import pytest

from robrel_torch.errors import (ConvergenceWarning, DataWarning, InfeasibleFeedbackError, InputDataError,
                                 RobrelError, SlaterWarning)


def test_hierarchy_matches_the_documented_contract():
    # both data errors are RobrelErrors and ValueErrors (generic handlers catch them); the base is not a ValueError
    for cls in (InputDataError, InfeasibleFeedbackError):
        assert issubclass(cls, RobrelError) and issubclass(cls, ValueError)
    assert not issubclass(RobrelError, ValueError)
    assert not issubclass(InputDataError, InfeasibleFeedbackError)
    for w in (ConvergenceWarning, SlaterWarning, DataWarning):
        assert issubclass(w, UserWarning) and not issubclass(w, RobrelError)


def test_input_data_error_caught_as_value_error_keeps_message():
    with pytest.raises(ValueError, match=r"^prefs\.csv row 3, column 't': expected a number$"):
        raise InputDataError("prefs.csv row 3, column 't': expected a number")


def test_infeasible_attributes_are_tuples_of_the_given_values():
    e = InfeasibleFeedbackError("empty", ["preferences.csv row 7", "demonstration 1"], [2, 5])
    assert str(e) == "empty"
    assert e.conflicting == ("preferences.csv row 7", "demonstration 1")
    assert isinstance(e.elements, tuple) and e.elements == (2, 5)
    # numpy / torch integers become plain ints
    import numpy as np
    import torch
    e2 = InfeasibleFeedbackError("x", elements=(np.int64(3), torch.tensor(4)))
    assert e2.elements == (3, 4) and all(type(i) is int for i in e2.elements)


def test_infeasible_defaults_are_empty():
    e = InfeasibleFeedbackError("empty")
    assert e.conflicting == () and e.elements == ()


def test_warnings_are_filterable_by_class():
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        warnings.filterwarnings("ignore", category=SlaterWarning)
        warnings.warn("slater", SlaterWarning)
        warnings.warn("conv", ConvergenceWarning)
    assert [str(r.message) for r in rec] == ["conv"]
