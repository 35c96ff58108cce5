"""The rigid-sphere series of :func:`fakes.sim.sphere_head.sphere_response`, compiled.

The renderer asks for new ear responses at every hop while the head turns (a few hundred
series a second with a moving head and two sources); in numpy the series' loop held the GIL
for milliseconds each time, starving the live loop's other threads. Here the recurrences of
all frequencies advance together, term by term, as real and imaginary float64 arrays (so the
inner loop over frequencies vectorises), with the GIL released; a frequency stops adding terms
once it has converged.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(error_model="numpy", cache=True, nogil=True, fastmath={"contract", "arcp", "nsz"})
def sphere_series(mu, rho, x, threshold):
    """Duda & Martens (1998) eq. (8) per normalised frequency μ = 2πfa/c (F,), source at
    ρ = r/a, cos θ = ``x``: the pressure ratio (F,) complex in numpy's sign convention.

    A frequency adds terms until m > μ + 3 and its last two terms are below ``threshold`` of
    its sum (two: on the sphere's equator the odd Legendre terms vanish), or m = 1000. The
    Hankel recurrences grow like (2m)!/(μρ)^m and (2m)!/μ^m; only their ratio enters the
    terms, so a frequency's pair is rescaled together before it overflows (a near source at
    low frequency).
    """
    F = mu.size
    # z = 1/(iμρ) = −i/(μρ) and 1/(iμ) = −i/μ: purely imaginary
    zr = -1.0 / (mu * rho)          # imaginary parts
    za = -1.0 / mu
    # q_{m} = −(2m−1) z q_{m−1} + q_{m−2}, q_0 = z, q_1 = z(1 − z); complex (re, im)
    qr2r = np.zeros(F)
    qr2i = zr.copy()
    qr1r = zr * zr                  # z(1 − z) = z − z² with z = i·zr: −zr²·i² = zr² real part
    qr1i = zr.copy()
    qa2r = np.zeros(F)
    qa2i = za.copy()
    qa1r = za * za
    qa1i = za.copy()
    # total = zr/(za(za − 1)) + 3x zr(zr − 1)/(za(2za² − 2za + 1)), complex
    tr = np.empty(F)
    ti = np.empty(F)
    for n in range(F):
        z_r = 1j * zr[n]
        z_a = 1j * za[n]
        t = z_r / (z_a * (z_a - 1.0)) + 3.0 * x * z_r * (z_r - 1.0) / (
            z_a * (2.0 * z_a * z_a - 2.0 * z_a + 1.0))
        tr[n] = t.real
        ti[n] = t.imag
    small = np.zeros(F, np.int64)
    done = np.zeros(F, np.bool_)
    p2 = 1.0
    p1 = x
    thr2 = threshold * threshold
    left = F
    m = 2
    while m <= 1000 and left > 0:
        p = ((2 * m - 1) * x * p1 - (m - 1) * p2) / m
        k = -(2 * m - 1)
        for n in range(F):
            if done[n]:
                continue
            # qr = k·z_r·qr1 + qr2 with z_r = i·zr: i·zr·(a + ib) = −zr·b + i·zr·a
            qrr = k * (-zr[n] * qr1i[n]) + qr2r[n]
            qri = k * (zr[n] * qr1r[n]) + qr2i[n]
            qar = k * (-za[n] * qa1i[n]) + qa2r[n]
            qai = k * (za[n] * qa1r[n]) + qa2i[n]
            # den = (m + 1)·z_a·qa − qa1
            dr = (m + 1) * (-za[n] * qai) - qa1r[n]
            di = (m + 1) * (za[n] * qar) - qa1i[n]
            inv = 1.0 / (dr * dr + di * di)
            cr = (2 * m + 1) * p * qrr
            ci = (2 * m + 1) * p * qri
            termr = (cr * dr + ci * di) * inv
            termi = (ci * dr - cr * di) * inv
            tr[n] += termr
            ti[n] += termi
            qr2r[n] = qr1r[n]
            qr2i[n] = qr1i[n]
            qr1r[n] = qrr
            qr1i[n] = qri
            qa2r[n] = qa1r[n]
            qa2i[n] = qa1i[n]
            qa1r[n] = qar
            qa1i[n] = qai
            if qar * qar + qai * qai > 1e200:     # |qa| > 1e100: den² stays finite
                qr2r[n] *= 1e-100
                qr2i[n] *= 1e-100
                qr1r[n] *= 1e-100
                qr1i[n] *= 1e-100
                qa2r[n] *= 1e-100
                qa2i[n] *= 1e-100
                qa1r[n] *= 1e-100
                qa1i[n] *= 1e-100
            if termr * termr + termi * termi <= thr2 * (tr[n] * tr[n] + ti[n] * ti[n]):
                small[n] += 1
            else:
                small[n] = 0
            if small[n] >= 2 and m + 1 > mu[n] + 3.0:
                done[n] = True
                left -= 1
        p2 = p1
        p1 = p
        m += 1
    out = np.empty(F, np.complex128)
    for n in range(F):
        total = tr[n] + 1j * ti[n]
        # D&M's sign convention is e^{+iωt}; conjugate to numpy's (delay ↔ e^{−iωt})
        out[n] = np.conj(rho * np.exp(-1j * mu[n]) * total / (1j * mu[n]))
    return out
