"""Elementary functions as arithmetic and selects only: no call to the C library, so a loop over
many runs that uses them compiles to vector instructions, and the same operations evaluated by
the readable path, the per-run compiled loop and the vectorised loop give the same bits (where
the compiled code does not fuse multiply-adds: see :mod:`adaptive_contact.fast.lanes`).

- :func:`sincos`: (sin x, cos x) for |x| up to about 1e5, within about 1 ulp.
- :func:`log_unit`: the natural log of u in [2^-54, 1] (the range of the counter-based uniform
  draws of :mod:`adaptive_contact.plants.sensors`), within about 2 ulp.
- :func:`cos_turns`: cos(2 pi u) for u in [0, 1], within about 2 ulp.

The kernels are compiled functions that numba inlines into whatever compiled loop calls them
(``inline="always"``); called from Python (the readable path's draws), they run compiled.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# --- sin and cos --------------------------------------------------------------------------------
# x = k pi/2 + r, |r| <= pi/4: pi/2 in three parts (Cody-Waite). _P1 keeps 33 bits, so k * _P1
# is exact for |k| < 2^20; _P3 is the rounding error of the double pi/2 (sin(pi_double) / 2).
_HALF_PI = math.pi / 2.0
_m, _e = math.frexp(_HALF_PI)
_P1 = math.ldexp(math.floor(_m * 2.0**33) / 2.0**33, _e)
_P2 = _HALF_PI - _P1
_P3 = math.sin(math.pi) / 2.0
_TWO_OVER_PI = 2.0 / math.pi
_TWO_PI = 2.0 * math.pi
# Taylor coefficients: on |r| <= pi/4 the first omitted terms are below 1e-16 (r^17/17!, r^18/18!).
_S1, _S2, _S3, _S4, _S5, _S6, _S7 = [(-1.0) ** k / math.factorial(2 * k + 1) for k in range(1, 8)]
_C1, _C2, _C3, _C4, _C5, _C6, _C7, _C8 = [(-1.0) ** k / math.factorial(2 * k) for k in range(1, 9)]

# Beyond about 3e6 rad the reduction's error grows (9e-10 at 1e7): references whose argument
# omega t + phi can pass this bound run in the per-run loop (joint angles stay far below it).
SINCOS_MAX_ARG = 1e5


@njit(inline="always", error_model="numpy")
def _sin_cos_in_quadrant(r, quadrant):
    """(sin, cos) of r + quadrant pi/2, |r| <= pi/4 (a little beyond is as good) and quadrant in
    {0, 1, 2, 3}: the Taylor polynomials of r, then the quadrant's swap and signs."""
    z = r * r
    s = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * (_S6 + z * _S7))))))
    c = 1.0 + z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * (_C6 + z * (_C7 + z * _C8)))))))
    odd = quadrant == 1.0 or quadrant == 3.0
    sx = c if odd else s
    cx = s if odd else c
    if quadrant >= 2.0:
        sx = -sx
    if quadrant == 1.0 or quadrant == 2.0:
        cx = -cx
    return sx, cx


@njit(inline="always", error_model="numpy")
def sincos(x):
    """(sin x, cos x) within about 1 ulp for |x| up to about 1e5, as arithmetic and selects only."""
    k = np.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - k * _P1) - k * _P2) - k * _P3
    return _sin_cos_in_quadrant(r, k - 4.0 * np.floor(k * 0.25))


@njit(inline="always", error_model="numpy")
def cos_turns(u):
    """cos(2 pi u) for u in [0, 1]: u - j / 4 is exact (Sterbenz) for the nearest quarter j / 4,
    so the one rounding of the reduced argument is that of its product with 2 pi."""
    j = np.floor(4.0 * u + 0.5)
    return _sin_cos_in_quadrant((u - 0.25 * j) * _TWO_PI, j - 4.0 * np.floor(j * 0.25))[1]


# --- log ----------------------------------------------------------------------------------------
# ln 2 in two parts (fdlibm's): e * _LN2_HI is exact for |e| < 2^11.
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_SQRT_HALF = math.sqrt(0.5)
# log x = 2 atanh(s), s = (x - 1) / (x + 1): 2 sum s^(2k+1) / (2k+1); on x in [sqrt 1/2, sqrt 2),
# |s| <= 0.1716, the first omitted term (k = 11) is below 1e-18 of the sum.
_A0, _A1, _A2, _A3, _A4, _A5, _A6, _A7, _A8, _A9, _A10 = [2.0 / (2 * k + 1) for k in range(11)]


@njit(inline="always", error_model="numpy")
def log_unit(u):
    """The natural log of u in [2^-54, 1], as arithmetic and selects: u scaled by powers of two
    (exactly) into [sqrt 1/2, sqrt 2), then the atanh series."""
    x, e = u, 0.0
    if x < 2.0**-32:
        x, e = x * 2.0**32, e - 32.0
    if x < 2.0**-16:
        x, e = x * 2.0**16, e - 16.0
    if x < 2.0**-8:
        x, e = x * 2.0**8, e - 8.0
    if x < 2.0**-4:
        x, e = x * 2.0**4, e - 4.0
    if x < 2.0**-2:
        x, e = x * 2.0**2, e - 2.0
    if x < 0.5:
        x, e = x * 2.0, e - 1.0
    if x < _SQRT_HALF:
        x, e = x * 2.0, e - 1.0
    s = (x - 1.0) / (x + 1.0)
    z = s * s
    p = _A0 + z * (
        _A1
        + z
        * (_A2 + z * (_A3 + z * (_A4 + z * (_A5 + z * (_A6 + z * (_A7 + z * (_A8 + z * (_A9 + z * _A10))))))))
    )
    return e * _LN2_HI + (e * _LN2_LO + s * p)
