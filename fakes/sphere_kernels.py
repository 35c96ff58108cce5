"""The rigid-sphere series of :func:`fakes.sphere_head.sphere_response`, compiled.

The renderer asks for a new pair of ear responses at every hop while the head turns (a few
thousand series a second with a moving head and several emitters); in numpy the series' loop
holds the GIL for milliseconds each time, which starves the live loop's other threads. Here
each frequency runs its own recurrence, with the GIL released.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def sphere_series(mu, rho, x, threshold):
    """Duda & Martens (1998) eq. (8) per normalised frequency μ = 2πfa/c (F,), source at
    ρ = r/a, cos θ = ``x``: the pressure ratio (F,) complex in numpy's sign convention. Terms
    are added until m > μ + 3 and the last two are below ``threshold`` of the sum (two: on
    the sphere's equator the odd Legendre terms vanish), or m = 1000. The two Hankel
    recurrences grow like (2m)!/(μρ)^m and (2m)!/μ^m; only their ratio enters the terms, so
    both are rescaled together before they overflow (a near source at low frequency).
    """
    out = np.empty(mu.size, np.complex128)
    for n in range(mu.size):
        m_mu = mu[n]
        zr = 1.0 / (1j * m_mu * rho)
        za = 1.0 / (1j * m_mu)
        qr2 = zr
        qr1 = zr * (1.0 - zr)
        qa2 = za
        qa1 = za * (1.0 - za)
        p2 = 1.0
        p1 = x
        total = zr / (za * (za - 1.0))
        total += 3.0 * x * zr * (zr - 1.0) / (za * (2.0 * za * za - 2.0 * za + 1.0))
        m = 2
        m_min = m_mu + 3.0
        small = 0
        while m <= 1000:
            qr = -(2 * m - 1) * zr * qr1 + qr2
            qa = -(2 * m - 1) * za * qa1 + qa2
            p = ((2 * m - 1) * x * p1 - (m - 1) * p2) / m
            term = (2 * m + 1) * p * qr / ((m + 1) * za * qa - qa1)
            total += term
            m += 1
            qr2, qr1, qa2, qa1, p2, p1 = qr1, qr, qa1, qa, p1, p
            if abs(qa1) > 1e150:
                qr2 *= 1e-150
                qr1 *= 1e-150
                qa2 *= 1e-150
                qa1 *= 1e-150
            small = small + 1 if abs(term) <= threshold * abs(total) else 0
            if m > m_min and small >= 2:
                break
        # D&M's sign convention is e^{+iωt}; conjugate to numpy's (delay ↔ e^{−iωt})
        out[n] = np.conj(rho * np.exp(-1j * m_mu) * total / (1j * m_mu))
    return out
