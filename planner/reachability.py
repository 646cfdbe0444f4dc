"""Compiled kernels of the reachability analysis (TOPP-RA's method) on a path grid.

Per grid point i the limits read ``A[i] u + B[i] x <= G[i]`` (u = s̈, x = ṡ², one column per limit
row) and ``x <= xmax[i]``. Segment i (between points i and i+1, length ``delta[i]``) is driven with
a constant u, so x is linear in s over it: ``x_{i+1} = x_i + 2 delta_i u``. The segment's
constraints are those of point i at ``(u, x_i)`` and those of point i+1 at ``(u, x_i + 2 delta u)``
(the "interpolation" discretisation: both ends of every segment are admissible).

Every problem here has two variables. Instead of an LP solver per step, the feasible u for a given x
is an interval obtained by one pass over the rows, and the largest controllable x is found by
bisection on x (the controllable set is an interval because it is the projection of a convex
polygon); the bisection keeps its feasible end, so the returned x is always admissible.
``*.py_func`` are the pure-Python twins used by tests.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Upper bound on ṡ² (m²/s²) when no limit bounds the speed (100 m/s).
X_CAP = 1.0e4
_N_BISECT = 60
_TOL = 1.0e-9


@njit(cache=True)
def segment_u_interval(A, B, G, xmax, delta, i, x, lo_next, hi_next):
    """Admissible u on segment i when ``x_i = x`` and ``x_{i+1}`` must lie in [lo_next, hi_next].

    Args:
        A, B, G: limit rows per grid point, Shape (N + 1, m) each.
        xmax: speed-squared bound per grid point (m²/s²), Shape (N + 1,).
        delta: segment lengths (m), Shape (N,).

    Returns:
        ``(u_lo, u_hi)`` in m/s²; empty when ``u_lo > u_hi``.
    """
    d2 = 2.0 * delta[i]
    u_lo = -math.inf
    u_hi = math.inf
    m = A.shape[1]
    for j in range(m):
        for end in range(2):
            if end == 0:
                alpha = A[i, j]
                rhs = G[i, j] - B[i, j] * x
            else:
                alpha = A[i + 1, j] + d2 * B[i + 1, j]
                rhs = G[i + 1, j] - B[i + 1, j] * x
            scale = 1.0 + abs(G[i + end, j])
            if alpha > _TOL:
                v = rhs / alpha
                if v < u_hi:
                    u_hi = v
            elif alpha < -_TOL:
                v = rhs / alpha
                if v > u_lo:
                    u_lo = v
            elif rhs < -_TOL * scale:
                return 1.0, -1.0
    # x_{i+1} = x + d2 u must respect the next point's speed bound and controllable set.
    top = min(hi_next, xmax[i + 1])
    v = (top - x) / d2
    if v < u_hi:
        u_hi = v
    v = (max(lo_next, 0.0) - x) / d2
    if v > u_lo:
        u_lo = v
    return u_lo, u_hi


@njit(cache=True)
def _feasible(A, B, G, xmax, delta, i, x, lo_next, hi_next):
    u_lo, u_hi = segment_u_interval(A, B, G, xmax, delta, i, x, lo_next, hi_next)
    return u_lo <= u_hi + _TOL * (1.0 + abs(u_hi))


@njit(cache=True)
def controllable_sets(A, B, G, xmax, delta, hi_out):
    """Backward pass: the largest x at each grid point from which rest at the end is reachable.

    Writes ``hi_out`` (Shape (N + 1,)); the controllable set at point i is ``[0, hi_out[i]]``.

    Returns:
        -1 when every set is non-empty, else the index of the first (from the end) empty set.
    """
    n = A.shape[0]
    hi_out[n - 1] = 0.0
    for i in range(n - 2, -1, -1):
        nxt = hi_out[i + 1]
        if not _feasible(A, B, G, xmax, delta, i, 0.0, 0.0, nxt):
            return i
        top = min(xmax[i], X_CAP)
        if _feasible(A, B, G, xmax, delta, i, top, 0.0, nxt):
            hi_out[i] = top
            continue
        lo = 0.0
        hi = top
        for _ in range(_N_BISECT):
            mid = 0.5 * (lo + hi)
            if _feasible(A, B, G, xmax, delta, i, mid, 0.0, nxt):
                lo = mid
            else:
                hi = mid
            if hi - lo <= 1e-13 * (1.0 + hi):
                break
        hi_out[i] = lo
    return -1


@njit(cache=True)
def greedy_forward(A, B, G, xmax, delta, hi, x_out, u_out):
    """Forward pass from rest: the largest admissible u per segment that stays controllable.

    Writes ``x_out`` (Shape (N + 1,), m²/s²) and ``u_out`` (Shape (N,), m/s²).
    """
    n = A.shape[0]
    x_out[0] = 0.0
    for i in range(n - 1):
        x = x_out[i]
        u_lo, u_hi = segment_u_interval(A, B, G, xmax, delta, i, x, 0.0, hi[i + 1])
        u = u_hi if u_hi >= u_lo else u_lo
        nxt = x + 2.0 * delta[i] * u
        # Rounding must not leave the controllable set nor make x negative.
        if nxt > hi[i + 1]:
            nxt = hi[i + 1]
        if nxt < 0.0:
            nxt = 0.0
        u_out[i] = (nxt - x) / (2.0 * delta[i])
        x_out[i + 1] = nxt


@njit(cache=True)
def maximum_velocity_curve(A, B, G, xmax, out):
    """Largest x per grid point with some admissible u (the speed limit curve), Shape (N + 1,)."""
    n = A.shape[0]
    m = A.shape[1]
    for i in range(n):
        lo = 0.0
        hi = min(xmax[i], X_CAP)
        for it in range(_N_BISECT + 1):
            x = hi if it == 0 else 0.5 * (lo + hi)
            u_lo = -math.inf
            u_hi = math.inf
            ok = True
            for j in range(m):
                rhs = G[i, j] - B[i, j] * x
                if A[i, j] > _TOL:
                    u_hi = min(u_hi, rhs / A[i, j])
                elif A[i, j] < -_TOL:
                    u_lo = max(u_lo, rhs / A[i, j])
                elif rhs < -_TOL * (1.0 + abs(G[i, j])):
                    ok = False
            ok = ok and u_lo <= u_hi + _TOL * (1.0 + abs(u_hi))
            if it == 0:
                if ok:
                    lo = hi
                    break
                continue
            if ok:
                lo = x
            else:
                hi = x
        out[i] = lo


def solve(
    A: np.ndarray, B: np.ndarray, G: np.ndarray, xmax: np.ndarray, delta: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Backward controllable sets then the forward greedy pass.

    Args:
        A, B, G: Shape (N + 1, m); xmax: Shape (N + 1,); delta: Shape (N,), m.

    Returns:
        ``(x (N + 1,), u (N,), hi (N + 1,), failed_index)``; ``failed_index`` is -1 on success,
        otherwise the grid point where no admissible motion exists (x and u are then zeros).
    """
    A = np.ascontiguousarray(A, dtype=float)
    B = np.ascontiguousarray(B, dtype=float)
    G = np.ascontiguousarray(G, dtype=float)
    xmax = np.ascontiguousarray(xmax, dtype=float)
    delta = np.ascontiguousarray(delta, dtype=float)
    n = A.shape[0]
    hi = np.zeros(n)
    failed = controllable_sets(A, B, G, xmax, delta, hi)
    x = np.zeros(n)
    u = np.zeros(n - 1)
    if failed >= 0:
        return x, u, hi, int(failed)
    greedy_forward(A, B, G, xmax, delta, hi, x, u)
    return x, u, hi, -1


@njit(cache=True)
def dense_check(dA, dB, dG, dxmax, s_dense, s, x, u, n_f, margin_n, speed_margin, worst, ratio):
    """Check a profile on dense samples inside its segments (both ends included).

    Samples ``k * n_f .. (k + 1) * n_f - 1`` belong to segment k and are evaluated with its u and
    x linear in s. A sample must keep a slack of ``margin_n`` plus half the change of that slack to
    its neighbours (a smooth slack can dip below two samples between them), and its squared speed
    must stay below ``1 − speed_margin`` (minus the same neighbour guard) of its bound.

    Args:
        dA, dB, dG: limit rows at the samples, Shape (M, m); dxmax: speed² bound, Shape (M,).
        s_dense: Shape (M,); s: grid, Shape (N + 1,); x: Shape (N + 1,); u: Shape (N,).
        worst: written, the largest slack shortfall per segment and row (N), Shape (N, m).
        ratio: written, per segment the factor the speed² bound must shrink by (1 = fine),
            Shape (N,).

    Returns:
        ``(number of failing samples, smallest slack over all samples in N)``.
    """
    n_seg = u.shape[0]
    m = dA.shape[1]
    bad = 0
    min_slack = math.inf
    for k in range(n_seg):
        ratio[k] = 1.0
        for j in range(m):
            worst[k, j] = 0.0
        base = k * n_f
        for j in range(m):
            prev = 0.0
            cur = 0.0
            for q in range(n_f):
                i = base + q
                xd = x[k] + 2.0 * u[k] * (s_dense[i] - s[k])
                val = dG[i, j] - dA[i, j] * u[k] - dB[i, j] * xd
                if val < min_slack:
                    min_slack = val
                if q == 0:
                    cur = val
                    continue
                # val is sample q; check sample q-1 with both of its neighbours known.
                change = abs(val - cur)
                if q > 1:
                    change = max(change, abs(cur - prev))
                need = margin_n + 0.5 * change
                if cur < need:
                    bad += 1
                    if need - cur > worst[k, j]:
                        worst[k, j] = need - cur
                prev = cur
                cur = val
            need = margin_n + 0.5 * abs(cur - prev)
            if cur < need:
                bad += 1
                if need - cur > worst[k, j]:
                    worst[k, j] = need - cur
        prev = 0.0
        cur = 0.0
        for q in range(n_f):
            i = base + q
            xd = x[k] + 2.0 * u[k] * (s_dense[i] - s[k])
            load = xd / dxmax[i] if dxmax[i] < math.inf else 0.0
            change = 0.0
            if q > 0:
                change = abs(load - cur)
            if q > 1:
                change = max(change, abs(cur - prev))
            if q > 0:
                need = 1.0 - speed_margin - 0.5 * change
                if cur > need:
                    bad += 1
                    ratio[k] = min(ratio[k], need / cur)
            prev = cur
            cur = load
        need = 1.0 - speed_margin - 0.5 * abs(cur - prev)
        if cur > need:
            bad += 1
            ratio[k] = min(ratio[k], need / cur)
    return bad, min_slack
