"""vmath's log and cosine: accurate, and the same bits in Python and in compiled code."""

import math
from fractions import Fraction

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from numba import njit

from adaptive_contact.vmath import cos_turns, log_unit

# the uniform draws' range: ((z >> 11) + 0.5) 2^-53 lies in [2^-54, 1]
EDGES = [
    2.0**-54,
    2.0**-53,
    2.0**-32,
    2.0**-16 * 1.5,
    0.5,
    math.sqrt(0.5),
    math.nextafter(math.sqrt(0.5), 0.0),
]
EDGES += [1.0 - 2.0**-53, 1.0, 0.25, 0.125, 0.375, 0.75, 1e-10]


def _cos_reference(u: float) -> float:
    """cos(2 pi u) with the reduction to the nearest quarter turn made exactly."""
    j = round(4 * u)
    r = float((Fraction(u) - Fraction(j, 4)) * Fraction(2 * math.pi))
    return [math.cos(r), -math.sin(r), -math.cos(r), math.sin(r)][j % 4]


def _samples():
    rng = np.random.default_rng(5)
    return np.concatenate([rng.random(4000), 2.0 ** -rng.uniform(0.0, 54.0, 2000), EDGES]).tolist()


def test_log_unit_is_within_two_ulp_of_the_c_library_on_the_draws_range():
    worst = max(abs(log_unit(u) - math.log(u)) / math.ulp(math.log(u)) for u in _samples() if u != 1.0)
    assert worst <= 2.0
    assert log_unit(1.0) == 0.0


def test_cos_turns_is_within_an_ulp_of_one_of_the_exactly_reduced_cosine():
    worst = max(abs(cos_turns(u) - _cos_reference(u)) for u in _samples())
    assert worst <= 2.0**-53  # 1.1e-16: half an ulp of 1
    assert [cos_turns(u) for u in (0.0, 0.5, 1.0)] == [1.0, -1.0, 1.0]


@njit(error_model="numpy")
def _compiled(us, out):
    for i in range(us.size):  # a lane loop, as the vectorised loop's draws are
        out[0, i] = log_unit(us[i])
        out[1, i] = cos_turns(us[i])


def test_compiled_code_gives_pythons_bits():
    us = np.array(_samples())
    out = np.empty((2, us.size))
    _compiled(us, out)
    assert np.array_equal(out[0], [log_unit(u) for u in us.tolist()])
    assert np.array_equal(out[1], [cos_turns(u) for u in us.tolist()])


@given(st.floats(min_value=2.0**-54, max_value=1.0))
def test_log_unit_of_any_draw_is_close_to_the_c_librarys(u):
    assert abs(log_unit(u) - math.log(u)) <= 2.0 * math.ulp(math.log(u))
