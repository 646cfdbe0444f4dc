"""Arc-length differentials of a parametric B-spline path in one compiled pass per point.

``PathSpline.differentials`` needs r'(u), r''(u), r'''(u) and the chain rule to d/ds at every
point of a profile's grids (a 1.4 km route's geometry table alone is 280 000 points). Evaluated
as three B-spline passes (scipy) and some twenty numpy array operations, that was about 0.4 µs a
point; here every point is one loop iteration.

The arithmetic is scipy's and numpy's, operation for operation, so the results are the same to
the bit on this build: each derivative is evaluated from its own B-spline (scipy's
``BSpline.derivative``, whose coefficients the caller passes), by the Cox-de Boor recursion of
scipy's ``_deBoor_D`` and the coefficient sum in its order; the powers ``σ³`` and ``σ⁵`` are
libm's ``pow`` as numpy's ``**`` calls it (numba's integer power would multiply instead, one
rounding off). Where numpy's own ``pow`` is a SIMD one (AVX-512 builds) the numpy expression
itself differs from libm's by an ulp or so, far below any limit's tolerance.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dynamics.jit import INLINED, KERNEL


@njit(**INLINED)
def _interval(t: np.ndarray, k: int, x: float, prev: int) -> int:
    """The knot span ``t[l] <= x < t[l + 1]`` (the last span for x at the end), searched from
    the previous point's as scipy's ``find_interval`` does (``x`` inside the knots' range)."""
    n = t.size - k - 1
    ell = prev if k < prev < n else k
    while x < t[ell] and ell != k:
        ell -= 1
    ell += 1
    while x >= t[ell] and ell != n:
        ell += 1
    return ell - 1


@njit(**KERNEL, error_model="numpy")
def arc_differentials(u, t, k, c1, c2, c3):
    """d1, d2, d3 = d^k r / ds^k (Shape (N, 2) each), κ and dκ/ds (Shape (N,) each) at the
    parameters ``u`` (Shape (N,), inside the knots' range) of a path whose parameter
    derivatives r', r'', r''' are the B-splines of degrees ``k``, k − 1, k − 2 (k >= 2) with
    coefficients ``c1``, ``c2``, ``c3`` (Shape (n_i, 2)) on the knots ``t``, ``t[1:-1]``,
    ``t[2:-2]`` (scipy's ``BSpline.derivative``).

    The three share their knots, so the Cox-de Boor recursion of r' (degree k) passes through
    the basis values of r''' and r'' on its way (its stages k − 2 and k − 1 are theirs: the
    same operations on the same knots, the same bits), and they are summed as it goes.

    With σ = |r'|, g = 1/σ (d/ds = g d/du), g' = −(r'·r'')/σ³ and
    g'' = −(|r''|² + r'·r''')/σ³ + 3 (r'·r'')²/σ⁵: d1 = g r', d2 = g g' r' + g² r'',
    d3 = g ((g'² + g g'') r' + 3 g g' r'' + g² r'''); κ = d1 × d2 and dκ/ds = d1 × d3 (since
    d2 × d2 = 0)."""
    n = u.size
    d1, d2, d3 = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2))
    kap, dkap = np.empty(n), np.empty(n)
    h, hh = np.empty(k + 1), np.empty(k + 1)
    # r''', r'', r' at the point, in the order the recursion has them; np.empty then a fill: see
    # planner.kernels (allocations)
    der = np.empty((3, 2))
    der[:] = 0.0
    coefs = (c3, c2, c1)
    ell = k
    for i in range(n):
        x = u[i]
        ell = _interval(t, k, x, ell)
        base = ell - k  # every derivative's first non-zero coefficient
        h[0] = 1.0
        for j in range(k + 1):
            if j > 0:  # the basis values of degree j from those of degree j - 1
                for q in range(j):
                    hh[q] = h[q]
                h[0] = 0.0
                for m in range(1, j + 1):
                    xb = t[ell + m]
                    xa = t[ell + m - j]
                    if xb == xa:
                        h[m] = 0.0
                        continue
                    w = hh[m - 1] / (xb - xa)
                    h[m - 1] += w * (xb - x)
                    h[m] = w * (x - xa)
            o = j - (k - 2)
            if o >= 0:  # degree j is that of derivative 3 - o: its coefficient sum
                c = coefs[o]
                vx = 0.0
                vy = 0.0
                for a in range(j + 1):
                    vx += c[base + a, 0] * h[a]
                    vy += c[base + a, 1] * h[a]
                der[o, 0], der[o, 1] = vx, vy
        cx, cy, bx, by, ax, ay = der[0, 0], der[0, 1], der[1, 0], der[1, 1], der[2, 0], der[2, 1]
        norm = np.hypot(ax, ay)
        sig = 1e-12 if norm < 1e-12 else norm
        dot12 = ax * bx + ay * by
        sig3 = sig**3.0
        g = 1.0 / sig
        g1 = -dot12 / sig3
        g2 = -((bx * bx + by * by) + (ax * cx + ay * cy)) / sig3 + 3.0 * (dot12 * dot12) / sig**5.0
        gg1, gg = g * g1, g * g
        p, q, r = g1 * g1 + g * g2, 3.0 * g * g1, gg
        d1[i, 0], d1[i, 1] = g * ax, g * ay
        d2[i, 0], d2[i, 1] = gg1 * ax + gg * bx, gg1 * ay + gg * by
        d3[i, 0] = g * ((p * ax + q * bx) + r * cx)
        d3[i, 1] = g * ((p * ay + q * by) + r * cy)
        kap[i] = d1[i, 0] * d2[i, 1] - d1[i, 1] * d2[i, 0]
        dkap[i] = d1[i, 0] * d3[i, 1] - d1[i, 1] * d3[i, 0]
    return d1, d2, d3, kap, dkap
