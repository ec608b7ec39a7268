"""The shared checks of glassgauge.validation: what they accept, what they refuse, and what they say."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import pytest

from glassgauge import validation as check
from glassgauge.errors import GlassgaugeError
from glassgauge.tof import ToFProfile
from glassgauge.validation import ParameterError


def test_parameter_error_names_field_and_expectation() -> None:
    err = ParameterError("sensor.depth_scale_mm", "expected a finite positive number, got -1")
    assert isinstance(err, GlassgaugeError) and isinstance(err, ValueError)
    assert err.field == "sensor.depth_scale_mm"
    assert err.expected == "expected a finite positive number, got -1"
    assert str(err) == "sensor.depth_scale_mm: expected a finite positive number, got -1"


@pytest.mark.parametrize("value", [1, 2.5, np.float32(3.0), np.int64(-4), np.uint8(7), -0.0])
def test_is_real_accepts_python_and_numpy_numbers(value: object) -> None:
    assert check.is_real(value)


@pytest.mark.parametrize("value", [True, False, np.bool_(True), "1.0", None, [1.0], 1 + 0j, np.array(1.0)])
def test_is_real_refuses_bools_strings_containers(value: object) -> None:
    assert not check.is_real(value)


def test_is_finite_real_refuses_nan_inf_and_huge_integers() -> None:
    assert check.is_finite_real(1e308)
    for value in (math.nan, math.inf, -math.inf, np.float32("nan"), 10**400):
        assert not check.is_finite_real(value)


def test_finite_number_returns_float_and_names_the_parameter() -> None:
    out = check.finite_number(np.int32(3), "x")
    assert out == 3.0 and type(out) is float
    with pytest.raises(ParameterError, match=r"^offset_mm: expected a finite number, got nan$"):
        check.finite_number(math.nan, "offset_mm")
    with pytest.raises(ParameterError, match=r"^flag: expected a finite number of mm, got True$"):
        check.finite_number(True, "flag", expected="a finite number of mm")


def test_positive_number_bounds_zero_and_infinity() -> None:
    assert check.positive_number(0.5, "x") == 0.5
    with pytest.raises(ParameterError, match=r"x: expected a finite positive number, got 0$"):
        check.positive_number(0, "x")
    assert check.positive_number(0, "x", allow_zero=True) == 0.0
    with pytest.raises(ParameterError, match=r"x: expected a finite non-negative number, got -1e-09"):
        check.positive_number(-1e-9, "x", allow_zero=True)
    with pytest.raises(ParameterError, match="got inf"):
        check.positive_number(math.inf, "x")
    assert check.positive_number(math.inf, "x", allow_inf=True) == math.inf
    with pytest.raises(ParameterError, match="got -inf"):
        check.positive_number(-math.inf, "x", allow_inf=True)
    with pytest.raises(ParameterError, match="got nan"):
        check.positive_number(math.nan, "x", allow_inf=True)
    with pytest.raises(ParameterError, match="focal length, got '3'"):
        check.positive_number("3", "fx", expected="a finite positive focal length")
    with pytest.raises(ParameterError, match=r"got 10{400}$"):
        check.positive_number(10**400, "x")


def test_number_in_range_is_closed_and_reports_the_range() -> None:
    assert check.number_in_range(300, "w", 300.0, 2000.0) == 300.0
    assert check.number_in_range(2000.0, "w", 300.0, 2000.0) == 2000.0
    with pytest.raises(ParameterError, match=r"^w: expected a number in 300\.\.2000, got 2000\.5$"):
        check.number_in_range(2000.5, "w", 300.0, 2000.0)
    with pytest.raises(ParameterError, match="in 300-2000 nm, got nan"):
        check.number_in_range(math.nan, "w", 300.0, 2000.0, expected="a wavelength in 300-2000 nm")


def test_integer_in_range_refuses_bools_floats_and_out_of_range() -> None:
    assert check.integer_in_range(np.int16(5), "n", 1, 10) == 5
    assert type(check.integer_in_range(np.int16(5), "n", 1, 10)) is int
    with pytest.raises(ParameterError, match=r"^n: expected an integer in 1\.\.10, got 11$"):
        check.integer_in_range(11, "n", 1, 10)
    with pytest.raises(ParameterError, match=r"expected an integer >= 1, got 0"):
        check.integer_in_range(0, "n", 1)
    with pytest.raises(ParameterError, match=r"expected an integer <= 3, got 4"):
        check.integer_in_range(4, "n", hi=3)
    for bad in (True, 2.0, "2", None):
        with pytest.raises(ParameterError, match="expected an integer, got"):
            check.integer_in_range(bad, "n")
    with pytest.raises(ParameterError, match=r"got np\.int64"):
        check.integer_in_range(np.int64(2), "n", numpy=False)


def test_float_tuple_takes_sequences_and_1d_arrays_only() -> None:
    assert check.float_tuple([1, 2.5, np.float32(3)], "v") == (1.0, 2.5, 3.0)
    assert check.float_tuple(np.array([0.25, 4.0]), "v", length=2) == (0.25, 4.0)
    with pytest.raises(ParameterError, match=r"^v: expected 3 finite numbers, got \(1\.0, 2\.0\)$"):
        check.float_tuple((1.0, 2.0), "v", length=3)
    for bad in ("12", 3.0, None, np.ones((2, 2)), [1.0, math.nan], [1.0, True], [1.0, "2"]):
        with pytest.raises(ParameterError, match="v: expected a sequence of finite numbers"):
            check.float_tuple(bad, "v")
    with pytest.raises(ParameterError, match=r"expected \(k1, k2\), got"):
        check.float_tuple([1.0], "dist", length=2, expected="(k1, k2)")


def test_boolean_refuses_integers() -> None:
    assert check.boolean(np.bool_(False), "b") is False
    with pytest.raises(ParameterError, match=r"^b: expected True or False, got 1$"):
        check.boolean(1, "b")
    with pytest.raises(ParameterError, match="expected true or false, got 'yes'"):
        check.boolean("yes", "b", expected="true or false")


Mode = Literal["tiff", "png16"]


def test_choice_and_literal_options_spell_a_set_once() -> None:
    options = check.literal_options(Mode)
    assert options == ("tiff", "png16")
    assert check.choice("png16", "depth_format", options) == "png16"
    with pytest.raises(ParameterError, match=r"^depth_format: expected one of 'tiff', 'png16', got 'png'$"):
        check.choice("png", "depth_format", options)
    # 1 == True and 1.0 == 1 in Python; a choice matches the type too.
    with pytest.raises(ParameterError, match="got True"):
        check.choice(True, "k", (1, 2))
    with pytest.raises(TypeError):
        check.literal_options(str)
    with pytest.raises(TypeError):
        check.literal_options(Literal[1, 2])


def test_instance_names_the_expected_class() -> None:
    rng = np.random.default_rng(0)
    assert check.instance(rng, "rng", np.random.Generator) is rng
    with pytest.raises(ParameterError, match=r"^profile: expected a ToFProfile, got str$"):
        check.instance("kinect", "profile", ToFProfile)


def test_array_checks_dtype_rank_shape_emptiness_finiteness_in_order() -> None:
    out = check.array([[1, 2], [3, 4]], "a", dtype=np.float32, shape=(2, None))
    assert out.dtype == np.float32 and out.shape == (2, 2)
    same = np.zeros((2, 3), dtype=np.float64)
    assert check.array(same, "a", dtype=np.float64) is same  # no copy when the dtype fits
    assert check.array(np.arange(3, dtype=np.int16), "a").dtype == np.int16  # the input's dtype kept
    with pytest.raises(ParameterError, match=r"^ir: expected a real-valued numeric array, got dtype bool$"):
        check.array(np.ones((2, 2), dtype=bool), "ir")
    with pytest.raises(ParameterError, match="got dtype complex128"):
        check.array(np.ones(2, dtype=complex), "ir")
    with pytest.raises(ParameterError, match="got dtype <U1"):
        check.array(["a"], "ir")
    with pytest.raises(ParameterError, match=r"^depth_mm: expected a 3-d array, got shape \(4, 5\)$"):
        check.array(np.ones((4, 5)), "depth_mm", ndim=3)
    with pytest.raises(ParameterError, match=r"expected shape \(3, 'any'\), got \(4, 5\)"):
        check.array(np.ones((4, 5)), "m", shape=(3, None))
    with pytest.raises(ParameterError, match=r"expected a non-empty array, got shape \(0, 5\)"):
        check.array(np.ones((0, 5)), "m", nonempty=True)
    with pytest.raises(ParameterError, match=r"expected finite values \(no NaN or inf\)"):
        check.array([1.0, np.inf], "m", finite=True)
    assert check.array(np.ones((0, 5)), "m").shape == (0, 5)
