"""The one number parser (elgain_opt.parsing): numbers, expressions of numbers, lists, wholes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from elgain_opt.errors import ValidationError
from elgain_opt.parsing import number, numbers, split_list, whole


@pytest.mark.parametrize(("text", "value"), [
    ("1e-3", 1e-3), (" 2 ", 2.0), ("sqrt(5e-3)", math.sqrt(5e-3)), ("-pi/2", -math.pi / 2),
    ("2**-3", 0.125), ("atan2(1, 1)", math.pi / 4), ("-2*cos(0)", -2.0), (3, 3.0),
    (np.float32(0.5), 0.5), (np.int64(7), 7.0),
])
def test_numbers_and_expressions_of_numbers(text, value):
    assert number(text, "x") == pytest.approx(value, rel=1e-15)


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_a_printed_float_reads_back_exactly(x):
    assert number(repr(x), "x") == x


@pytest.mark.parametrize(("value", "check", "message"), [
    ("t", "any", r"^x: expected a number, received t \(unknown name 't'"),
    ("__import__('os')", "any", r"^x: expected a number, received __import__"),
    ("2^3", "any", r"write '\*\*'"),
    ("1/0", "any", r"ZeroDivisionError"),
    ("10**10**10", "any", r"OverflowError"),
    ("nan", "any", r"^x: expected a finite number, received nan"),
    (float("inf"), "positive", r"^x: expected a finite positive number, received inf"),
    ("0", "positive", r"^x: expected a positive number, received 0$"),
    ("-1e-9", "nonnegative", r"^x: expected a number >= 0, received -1e-9$"),
    (True, "any", r"^x: expected a number, received True"),
    (None, "any", r"^x: expected a number, received None"),
    ("1,2", "any", r"^x: expected a number"),
])
def test_bad_numbers_name_the_field(value, check, message):
    with pytest.raises(ValidationError, match=message):
        number(value, "x", check)


def test_the_quantity_can_be_named():
    with pytest.raises(ValidationError, match=r"^dt: expected a positive controller period \[s\]"):
        number(-1, "dt", "positive", "controller period [s]")


def test_lists():
    assert numbers("15, 15", "kp") == [15.0, 15.0]
    assert numbers("sqrt(4), atan2(0, 1)", "kp") == [2.0, 0.0]
    assert numbers([1, "2*pi"], "kp") == [1.0, 2 * math.pi]
    assert numbers(np.array([1.0, 2.0]), "kp") == [1.0, 2.0]
    assert numbers("3", "kp", n=2, broadcast=True) == [3.0, 3.0]
    assert numbers(4, "kp") == [4.0]
    assert split_list("1, f(2, 3), [4, 5]") == ["1", "f(2, 3)", "[4, 5]"]


@pytest.mark.parametrize(("value", "kwargs", "message"), [
    ("15,-1", dict(check="positive"), r"^kp\[1\]: expected a positive number, received -1$"),
    ("15,,1", {}, r"^kp\[1\]: expected a number, received $"),
    ("", {}, r"^kp: expected a list of comma-separated numbers"),
    ([], {}, r"^kp: expected a list of numbers"),
    ("1,2,3", dict(n=2, broadcast=True), r"^kp: expected 1 or 2 comma-separated numbers, "
                                         r"received 3: 1,2,3"),
    ("1", dict(n=2), r"^kp: expected 2 comma-separated numbers, received 1: 1"),
])
def test_bad_lists(value, kwargs, message):
    with pytest.raises(ValidationError, match=message):
        numbers(value, "kp", **kwargs)


@pytest.mark.parametrize(("value", "minimum", "ok"), [
    ("10", 0, 10), (3, 1, 3), (np.int32(0), 0, 0), ("-1", 0, None), ("1.5", 0, None),
    (2.0, 0, None), (True, 0, None), ("0", 1, None), ("x", 0, None),
])
def test_whole_numbers(value, minimum, ok):
    if ok is None:
        with pytest.raises(ValidationError, match=rf"^n: expected a whole number >= {minimum}"):
            whole(value, "n", minimum)
    else:
        assert whole(value, "n", minimum) == ok
