"""A weighted smoothing spline by one banded solve per trial smoothing, ends pinned.

FITPACK's parametric smoothing (``splprep`` with ``s``) adds knots one at a time and searches its
smoothing parameter for each knot set; on a route of a few hundred data points that is several
milliseconds, most of a route query. Its criterion (DIERCKX, "Curve and surface fitting with
splines", §5.2) is the smallest sum of squared jumps of the k-th derivative at the knots subject
to ``sum(w_i² |r(u_i) − d_i|²) <= s``. With a knot at every data parameter the same criterion is
the penalised least-squares problem

    minimise  sum(w_i² |B(u_i) c − d_i|²) + λ |J c|²,    J c: those jumps,

whose normal equations are banded (bandwidth k + 1) and symmetric positive definite; as λ → ∞
it tends to the least-squares polynomial, where FITPACK starts. λ is found so that the weighted
residual matches ``s`` (the residual grows monotonically with λ; regula falsi on log λ to
:data:`RESIDUAL_RTOL`). The first and last coefficients are the end points themselves (a clamped
B-spline starts at its first coefficient), so the curve starts and ends exactly at the poses
instead of by large end weights. The band algebra is compiled (numba): a solve is microseconds,
where numpy's per-call overhead would be most of the fit again.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dynamics.jit import KERNEL
from planner.kernels import larger, smaller

#: Relative tolerance of the weighted residual against the requested smoothing.
RESIDUAL_RTOL = 0.05
#: Search steps on log λ at most (each one banded Cholesky solve).
MAX_STEPS = 30
#: Range of λ searched, relative to the scale of the data term over that of the penalty (wider
#: loses digits: the smaller term drowns in the larger one's rounding).
LAMBDA_RANGE = (1e-9, 1e7)


@njit(**KERNEL)
def _normal_equations(first, vals, w2, n, bw):
    """``Σ w² b bᵀ`` over rows b (``vals[r]`` at columns ``first[r] ..``) in lower band storage
    ``band[i, d] = A[i, i - d]``, Shape (n, bw + 1): the data term, and the penalty."""
    band = np.empty((n, bw + 1))  # np.empty then a fill: see planner.kernels (allocations)
    band[:] = 0.0
    for r in range(len(first)):
        c0 = first[r]
        for a in range(vals.shape[1]):
            va = w2[r] * vals[r, a]
            for b in range(a + 1):
                band[c0 + a, a - b] += va * vals[r, b]
    return band


@njit(**KERNEL)
def _rhs(first, vals, w2, y, n):
    """``Σ w² b yᵀ``, Shape (n, 2)."""
    rhs = np.empty((n, 2))
    rhs[:] = 0.0
    for r in range(len(first)):
        for a in range(vals.shape[1]):
            va = w2[r] * vals[r, a]
            rhs[first[r] + a, 0] += va * y[r, 0]
            rhs[first[r] + a, 1] += va * y[r, 1]
    return rhs


@njit(**KERNEL)
def _basis_rows(t, u, k):
    """The non-zero B-spline values at each ``u`` (each a knot ``t[k + i]``, interior of the
    range): ``vals`` Shape (N, k + 1) at columns ``first ..`` (Cox-de Boor, "The NURBS Book"
    A2.2)."""
    n = len(u)
    vals = np.empty((n, k + 1))
    vals[:] = 0.0
    first = np.empty(n, np.int64)
    left = np.empty(k + 1)
    left[:] = 0.0
    right = np.empty(k + 1)
    right[:] = 0.0
    j = k
    for i in range(n):
        x = u[i]
        if x < t[j]:  # u not increasing here: search from the start again
            j = k
        while t[j + 1] <= x:  # from the previous point's span (the same first span found)
            j += 1
        first[i] = j - k
        vals[i, 0] = 1.0
        for r in range(1, k + 1):
            left[r] = x - t[j + 1 - r]
            right[r] = t[j + r] - x
            saved = 0.0
            for q in range(r):
                temp = vals[i, q] / (right[q + 1] + left[r - q])
                vals[i, q] = saved + right[q + 1] * temp
                saved = left[r - q] * temp
            vals[i, r] = saved
    return first, vals


@njit(**KERNEL)
def _jump_stencils(t, k, n):
    """Rows of the linear map from the coefficients to the jumps of the k-th derivative at the
    interior knots: row i over coefficients i .. i + k + 1, Shape (n - k - 1, k + 2).

    The k-th derivative is constant on each span: ``k`` levels of the derivative recurrence
    ``c'_i = (k - l + 1) (c_{i+1} − c_i) / (t_{i+k+1} − t_{i+l})`` give it, then consecutive
    differences its jumps (FITPACK's smoothness measure, any knot spacing).
    """
    rows = np.empty((n, k + 1))  # row i over coefficients i .., first level + 1 entries used
    rows[:] = 1.0
    for level in range(1, k + 1):
        for i in range(n - level):
            f = (k - level + 1) / (t[i + k + 1] - t[i + level])
            for q in range(level, 0, -1):
                rows[i, q] = f * (rows[i + 1, q - 1] - rows[i, q] * (q < level))
            rows[i, 0] = -f * rows[i, 0]
    m = n - k - 1
    jumps = np.empty((m, k + 2))
    jumps[:] = 0.0
    for i in range(m):
        for q in range(k + 1):
            jumps[i, q + 1] += rows[i + 1, q]
            jumps[i, q] -= rows[i, q]
    return jumps


@njit(**KERNEL)
def _solve_pinned(data, pen, lam, rhs, e0, e1):
    """Coefficients (Shape (n, 2)) minimising the penalised problem with the first fixed to
    ``e0`` and the last to ``e1``: banded Cholesky of the inner rows. ``ok`` False when the
    matrix is not positive definite."""
    n, w = data.shape
    bw = w - 1
    c = np.empty((n, 2))
    c[:] = 0.0
    c[0, 0], c[0, 1] = e0[0], e0[1]
    c[n - 1, 0], c[n - 1, 1] = e1[0], e1[1]
    m = n - 2
    low = np.empty((m, w))
    low[:] = 0.0
    z = np.empty((m, 2))
    z[:] = 0.0
    for i in range(m):
        full = i + 1
        for d in range(w):
            low[i, d] = data[full, d] + lam * pen[full, d]
        z[i, 0] = rhs[full, 0]
        z[i, 1] = rhs[full, 1]
        if full <= bw:  # A[full, 0] moves to the right-hand side
            a0 = data[full, full] + lam * pen[full, full]
            z[i, 0] -= a0 * e0[0]
            z[i, 1] -= a0 * e0[1]
        if n - 1 - full <= bw:  # A[n - 1, full]
            d = n - 1 - full
            a1 = data[n - 1, d] + lam * pen[n - 1, d]
            z[i, 0] -= a1 * e1[0]
            z[i, 1] -= a1 * e1[1]
    for i in range(m):  # Cholesky in place: low[i, d] = L[i, i - d]
        for d in range(smaller(bw, i), -1, -1):
            j = i - d
            s = low[i, d]
            for q in range(larger(larger(i - bw, j - bw), 0), j):
                s -= low[i, i - q] * low[j, j - q]
            if d == 0:
                if not s > 0.0:
                    return c, False
                low[i, 0] = math.sqrt(s)
            else:
                low[i, d] = s / low[j, 0]
    for i in range(m):  # L z' = z
        for col in range(2):
            s = z[i, col]
            for q in range(larger(i - bw, 0), i):
                s -= low[i, i - q] * z[q, col]
            z[i, col] = s / low[i, 0]
    for i in range(m - 1, -1, -1):  # Lᵀ x = z'
        for col in range(2):
            s = z[i, col]
            for q in range(i + 1, smaller(i + bw, m - 1) + 1):
                s -= low[q, q - i] * z[q, col]
            z[i, col] = s / low[i, 0]
    for i in range(m):
        c[i + 1, 0], c[i + 1, 1] = z[i, 0], z[i, 1]
    return c, True


@njit(**KERNEL)
def _residual(first, vals, w2, y, c):
    """``Σ w² |B c − y|²``."""
    total = 0.0
    for r in range(len(first)):
        px, py = -y[r, 0], -y[r, 1]
        for a in range(vals.shape[1]):
            px += vals[r, a] * c[first[r] + a, 0]
            py += vals[r, a] * c[first[r] + a, 1]
        total += w2[r] * (px * px + py * py)
    return total


def _match(solve, target: float, lo: float, hi: float) -> np.ndarray:
    """The coefficients whose residual is ``target`` within :data:`RESIDUAL_RTOL`, searched on
    log λ in [lo, hi] by regula falsi on (log λ, log residual) (Illinois: the residual is
    smooth and increasing in log λ); the end of the range when the target is outside it."""
    c_lo, f_lo = solve(math.exp(lo))
    if f_lo >= target:
        return c_lo
    c_hi, f_hi = solve(math.exp(hi))
    if f_hi <= target:
        return c_hi
    g = math.log(target)
    g_lo, g_hi = math.log(max(f_lo, 1e-300)) - g, math.log(f_hi) - g
    side = 0
    for _ in range(MAX_STEPS):
        mid = hi - g_hi * (hi - lo) / (g_hi - g_lo)
        if not lo < mid < hi:
            mid = 0.5 * (lo + hi)
        c, f = solve(math.exp(mid))
        if abs(f - target) <= RESIDUAL_RTOL * target:
            return c
        gm = math.log(max(f, 1e-300)) - g
        if gm < 0.0:
            lo, g_lo, c_lo = mid, gm, c
            g_hi *= 0.5 if side == -1 else 1.0
            side = -1
        else:
            hi, g_hi = mid, gm
            g_lo *= 0.5 if side == 1 else 1.0
            side = 1
    return c_lo


def penalised_fit(
    data: np.ndarray, u: np.ndarray, weights: np.ndarray, k: int, smoothing: float
) -> tuple:
    """A parametric spline of degree ``k`` through ``data[0]`` and ``data[-1]`` whose weighted
    residual is about ``smoothing`` (or the least the knots allow).

    Args:
        data: points, Shape (N, 2), m, N >= k + 1.
        u: their parameters, strictly increasing from 0 to 1, Shape (N,).
        weights: per point, Shape (N,) (the ends' are not used: the ends are interpolated).
        k: degree, 1 <= k <= N - 1.
        smoothing: target of ``sum(w_i² |r(u_i) − d_i|²)``, > 0.

    Returns:
        FITPACK's ``tck`` form: (knots Shape (M + k + 1,), [x coefficients, y coefficients] each
        Shape (M,), k), M = N + k - 1.

    Raises:
        ValueError: the normal equations are not positive definite (an unusable weighting).
    """
    inner = np.asarray(u, dtype=float)
    t = np.concatenate((np.zeros(k), inner, np.ones(k)))
    n_c = len(t) - k - 1
    first, vals = _basis_rows(t, inner[1:-1], k)  # the ends are pinned, not fitted
    y = np.ascontiguousarray(data[1:-1], dtype=float)
    w2 = np.ascontiguousarray(weights, dtype=float)[1:-1] ** 2
    band = _normal_equations(first, vals, w2, n_c, k + 1)
    rhs = _rhs(first, vals, w2, y, n_c)
    jumps = _jump_stencils(t, k, n_c)
    pen = _normal_equations(np.arange(len(jumps)), jumps, np.ones(len(jumps)), n_c, k + 1)
    e0, e1 = np.asarray(data[0], float), np.asarray(data[-1], float)
    scale = float(band[:, 0].sum() / max(pen[:, 0].sum(), 1e-300))

    def solve(lam: float) -> tuple[np.ndarray, float]:
        c, ok = _solve_pinned(band, pen, lam, rhs, e0, e1)
        if not ok:
            raise ValueError("the smoothing fit's normal equations are not positive definite")
        return c, _residual(first, vals, w2, y, c)

    best = _match(solve, smoothing, *(math.log(scale * f) for f in LAMBDA_RANGE))
    return t, [best[:, 0].copy(), best[:, 1].copy()], k
