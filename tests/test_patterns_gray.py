import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glassgauge.errors import GlassgaugeError
from glassgauge.patterns import binary_to_gray, boundary_bit, gray_bit, gray_to_binary


@settings(deadline=None, max_examples=30)
@given(st.integers(1, 16))
def test_gray_round_trip_and_single_bit_steps(n_bits):
    k = np.arange(2**n_bits)
    g = binary_to_gray(k)
    assert np.array_equal(gray_to_binary(g), k)
    assert len(np.unique(g)) == 2**n_bits
    # Neighbouring codes differ in exactly one bit.
    diff = g[1:] ^ g[:-1]
    assert np.all((diff & (diff - 1)) == 0) and np.all(diff > 0)


def test_known_codes():
    assert binary_to_gray(np.arange(8)).tolist() == [0, 1, 3, 2, 6, 7, 5, 4]


@given(st.integers(1, 12))
def test_boundary_bit_is_the_bit_that_flips(n_bits):
    m = np.arange(1, 2**n_bits)
    b = boundary_bit(m, n_bits)
    for bit in range(n_bits):
        flips = gray_bit(m, bit, n_bits) != gray_bit(m - 1, bit, n_bits)
        assert np.array_equal(flips, b == bit)
    assert boundary_bit(np.array([0, 2**n_bits]), n_bits).tolist() == [-1, -1]


def test_bad_inputs():
    with pytest.raises(GlassgaugeError, match="integers"):
        binary_to_gray(np.array([1.5]))
    with pytest.raises(GlassgaugeError, match="non-negative"):
        gray_to_binary(np.array([-1]))
    with pytest.raises(GlassgaugeError, match="bit"):
        gray_bit(np.array([1]), 3, 3)
