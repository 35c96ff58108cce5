"""Vectorisable float32 maths for the numba kernels (imported by them, so lazily: this
module imports numba).

numba's ``math.exp``, ``math.log`` and ``math.atan2`` are scalar library calls here, which
keep a loop around them scalar; these work from the floats' bits or by polynomials, with
integer and float arithmetic only, which LLVM vectorises.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# exp(t) for t ≤ 0 over a run
#
# exp(t) = 2^n · 2^r with n = floor(t log2 e), r ∈ [0, 1), and 2^r ≈ Q5(r), a degree-5
# polynomial (Chebyshev fit on [0, 1] converted to a power series with numpy.polynomial;
# max relative error 2.3e-7, about two float32 roundings). t below −87 (2^−126) gives 2^−126
# times Q5, not 0: the filter's likelihoods only need the ratio, and 1e-38 is zero to it.

_Q0, _Q1, _Q2 = np.float32(0.99999976), np.float32(0.6931568), np.float32(0.24013169)
_Q3, _Q4, _Q5 = np.float32(0.05587656), np.float32(0.00894058), np.float32(0.00189438)
_LOG2E = np.float32(1.4426950408889634)


@njit(error_model="numpy", fastmath=True, inline="always", nogil=True)
def exp_neg_run(x, scale):
    """x[f] ← exp(x[f]) in place for a contiguous float32 run of values ≤ 0; ``scale``:
    int32 scratch of the same length."""
    sf = scale.view(np.float32)
    for f in range(x.size):
        t = max(x[f] * _LOG2E, np.float32(-126.0))
        n = np.floor(t)
        r = t - n
        scale[f] = (np.int32(n) + np.int32(127)) << np.int32(23)
        x[f] = ((((_Q5 * r + _Q4) * r + _Q3) * r + _Q2) * r + _Q1) * r + _Q0
    for f in range(x.size):
        x[f] *= sf[f]


# −p ln p and ln(1 + x) from the float's bits (the exploration's joint entropy, the
# auditory model's log-sum-exp)
#
# ``np.log`` is not vectorised by numba on this machine, so log2(p) = e + log2(m) with
# p = m·2^e, m ∈ [1, 2), and log2(m) ≈ (m − 1)·P5(m), a degree-5 polynomial fitted on [1, 2]
# (Chebyshev fit converted to a power series with numpy.polynomial; max error 1.9e-5 in log2,
# so an entropy is within 1.3e-5·Σp nats of the exact value). Integer and float arithmetic
# only, which LLVM vectorises over a contiguous run.

_C0, _C1, _C2 = np.float32(3.11075639), np.float32(-3.30890996), np.float32(2.58092798)
_C3, _C4, _C5 = np.float32(-1.22147409), np.float32(0.31554175), np.float32(-0.0341732)
_LN2 = np.float32(0.6931471805599453)


@njit(error_model="numpy", fastmath=True, inline="always", nogil=True)
def _ln_of_bits(bits, m):
    """ln p from p's float32 bits (int32) and its mantissa m ∈ [1, 2) as a float."""
    e = np.float32(((bits >> 23) & 0xFF) - 127)
    poly = ((((_C5 * m + _C4) * m + _C3) * m + _C2) * m + _C1) * m + _C0
    return (e + (m - np.float32(1.0)) * poly) * _LN2


@njit(error_model="numpy", fastmath=True, inline="always", nogil=True)
def _mantissas(bits, mant):
    """mant[f] ← the bits of p's mantissa as a float in [1, 2), p's bits in ``bits``."""
    for f in range(bits.size):
        mant[f] = (bits[f] & 0x007FFFFF) | 0x3F800000


@njit(error_model="numpy", fastmath=True, inline="always", nogil=True)
def neg_plogp_add(row, acc, mant):
    """acc[f] −= row[f] ln row[f] for a contiguous float32 ``row`` (values > 0); ``mant``:
    int32 scratch of the same length."""
    bits = row.view(np.int32)
    mf = mant.view(np.float32)
    _mantissas(bits, mant)
    for f in range(row.size):
        acc[f] -= row[f] * _ln_of_bits(bits[f], mf[f])


@njit(error_model="numpy", fastmath=True, inline="always", nogil=True)
def ln1p_run(x, mant):
    """x[f] ← ln(1 + x[f]) in place for a contiguous float32 run of values in [0, 1]
    (within 1.3e-5 of the exact value: the log2 polynomial above, on 1 + x ∈ [1, 2]);
    ``mant``: int32 scratch of the same length."""
    for f in range(x.size):
        x[f] = np.float32(1.0) + x[f]
    bits = x.view(np.int32)
    mf = mant.view(np.float32)
    _mantissas(bits, mant)
    for f in range(x.size):
        x[f] = _ln_of_bits(bits[f], mf[f])


# atan in float32 without a library call, so that the reprojection loop vectorises (scalar
# libm atan2 calls keep it scalar): the argument reduced to [−tan π/8, tan π/8] by
# atan x = π/2 + atan(−1/x) and atan x = π/4 + atan((x − 1)/(x + 1)), then an odd
# degree-9 polynomial. The reduction and the
# coefficients are those of the Cephes library's atanf (S. L. Moshier); max error 2.4e-7 rad
# against math.atan2 (tests/vision/test_stereo_kernels.py).
_PI_2 = np.float32(math.pi / 2)
_PI_4 = np.float32(math.pi / 4)
_TAN_3PI_8 = np.float32(2.414213562373095)
_TAN_PI_8 = np.float32(0.4142135623730950)
_AT0, _AT1 = np.float32(8.05374449538e-2), np.float32(-1.38776856032e-1)
_AT2, _AT3 = np.float32(1.99777106478e-1), np.float32(-3.33329491539e-1)


@njit(error_model="numpy", inline="always", nogil=True)
def atan2_pos(num, den):
    """atan2(num, den) for float32 ``den`` > 0 (a line of sight in front of the camera),
    branch-free so that a loop over pixels vectorises."""
    x = num / den
    ax = abs(x)
    big = ax > _TAN_3PI_8
    mid = ax > _TAN_PI_8
    one = np.float32(1.0)
    t = -one / ax if big else ((ax - one) / (ax + one) if mid else ax)
    y0 = _PI_2 if big else (_PI_4 if mid else np.float32(0.0))
    z = t * t
    r = y0 + (((_AT0 * z + _AT1) * z + _AT2) * z + _AT3) * z * t + t
    return r if x >= np.float32(0.0) else -r


@njit(error_model="numpy", inline="always", nogil=True)
def atan2_f32(y, x):
    """atan2(y, x) in float32 for any x (from :func:`atan2_pos`), in [−π, π]; NaN for
    (0, 0)."""
    a = atan2_pos(y, abs(x))
    pi = np.float32(math.pi)
    return a if x >= np.float32(0.0) else ((pi if y >= np.float32(0.0) else -pi) - a)

