"""Vectorisable float32 maths for the numba kernels (imported by them, so lazily: this
module imports numba).

numba's ``math.exp`` is a scalar library call here, which keeps a loop around it scalar;
these work on contiguous runs from the floats' bits, with integer and float arithmetic only,
which LLVM vectorises.
"""

from __future__ import annotations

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
