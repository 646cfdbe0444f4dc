"""Compiled kernels of the reachability analysis (TOPP-RA's method) on a path grid.

At arc length s the limits read ``A(s) u + B(s) x <= G(s)`` (u = s̈, x = ṡ², one column per limit
row), and ``x <= xmax[i]`` at grid point i. Segment i (between points i and i+1, length
``delta[i]``) is driven with a constant u, so x is linear in s over it:
``x_{i+1} = x_i + 2 delta_i u``, and every sample at s inside it gives a row linear in
(u, x_i): ``(A + 2 (s − s_i) B) u + B x_i <= G``. With the two ends only, this is TOPP-RA's
"interpolation" discretisation; with samples inside, the limits hold inside the segment too.

Every problem here has two variables. Instead of an LP solver per step, the feasible u for a given x
is an interval obtained by one pass over the rows, and the largest controllable x is found by
bisection on x (the controllable set is an interval because it is the projection of a convex
polygon); the bisection keeps its feasible end, so the returned x is always admissible.
``dynamics.jit.python_twin(kernel)`` is a kernel's pure-Python twin the tests run (its helpers
have no CPython wrapper, so a kernel's ``py_func`` alone cannot call them).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dynamics.jit import INLINED, INNER, KERNEL
from planner.kernels import larger, smaller

#: Upper bound on ṡ² (m²/s²) when no limit bounds the speed (100 m/s).
X_CAP = 1.0e4
_N_BISECT = 60
_TOL = 1.0e-9


@njit(**INLINED)
def _u_bounds(SA, SB, SG, n_rows, xmax, delta, i, x, lo_next, hi_next):
    """``segment_u_interval`` over the first ``n_rows`` rows of segment i only, with the slopes
    d u / d x of the binding bounds (``_largest_controllable``'s Newton steps; unused, LLVM
    drops them from the other callers, which it inlines this into).

    Returns ``(u_lo, u_hi, slope_lo, slope_hi, ok)``; ``ok`` is False (and the interval
    ``(1, −1)``, empty) when a row without u rejects x.
    """
    d2 = 2.0 * delta[i]
    u_lo = -math.inf
    u_hi = math.inf
    s_lo = 0.0
    s_hi = 0.0
    for r in range(n_rows):
        alpha = SA[i, r]
        rhs = SG[i, r] - SB[i, r] * x
        if alpha > _TOL:
            v = rhs / alpha
            if v < u_hi:
                u_hi = v
                s_hi = -SB[i, r] / alpha
        elif alpha < -_TOL:
            v = rhs / alpha
            if v > u_lo:
                u_lo = v
                s_lo = -SB[i, r] / alpha
        elif rhs < -_TOL * (1.0 + abs(SG[i, r])):
            return 1.0, -1.0, 0.0, 0.0, False
    # x_{i+1} = x + d2 u must respect the next point's speed bound and controllable set.
    top = smaller(hi_next, xmax[i + 1])
    v = (top - x) / d2
    if v < u_hi:
        u_hi = v
        s_hi = -1.0 / d2
    v = (larger(lo_next, 0.0) - x) / d2
    if v > u_lo:
        u_lo = v
        s_lo = -1.0 / d2
    return u_lo, u_hi, s_lo, s_hi, True


@njit(**KERNEL)
def segment_u_interval(SA, SB, SG, xmax, delta, i, x, lo_next, hi_next):
    """Admissible u on segment i when ``x_i = x`` and ``x_{i+1}`` must lie in [lo_next, hi_next].

    Args:
        SA, SB, SG: the segment's limit rows ``SA u + SB x_i <= SG`` (x at the start of the
            segment; samples inside it are already folded in), Shape (N, R) each.
        xmax: speed-squared bound per grid point (m²/s²), Shape (N + 1,).
        delta: segment lengths (m), Shape (N,).

    Returns:
        ``(u_lo, u_hi)`` in m/s²; empty when ``u_lo > u_hi``.
    """
    bounds = _u_bounds(SA, SB, SG, SA.shape[1], xmax, delta, i, x, lo_next, hi_next)
    return bounds[0], bounds[1]


@njit(**INLINED)
def _feasible(SA, SB, SG, n_rows, xmax, delta, i, x, lo_next, hi_next):
    bounds = _u_bounds(SA, SB, SG, n_rows, xmax, delta, i, x, lo_next, hi_next)
    return bounds[0] <= bounds[1] + _TOL * (1.0 + abs(bounds[1]))


@njit(**INNER)
def _largest_controllable(SA, SB, SG, n_rows, xmax, delta, i, top, hi_next):
    """Largest x in [0, top] with an admissible u on segment i (x = 0 known admissible).

    The admissible u for a given x is [max of lower lines, min of upper lines], so
    ``gap(x) = u_hi − u_lo`` is concave and piecewise linear, and the answer is its largest
    root (or ``top``). Newton's step from the right along the binding pair of lines never
    overshoots a concave function's root, so it lands on it in a few steps; the bisection is
    the fallback (degenerate slopes, rows without u, rounding). The result is admissible by
    the same test as ``_feasible``.
    """
    x = top
    for _ in range(2 * n_rows + 8):
        u_lo, u_hi, s_lo, s_hi, ok = _u_bounds(SA, SB, SG, n_rows, xmax, delta, i, x, 0.0, hi_next)
        if not ok:
            break
        if u_lo <= u_hi + _TOL * (1.0 + abs(u_hi)):
            return x
        slope = s_hi - s_lo
        if not slope < 0.0:
            break
        step = x - (u_hi - u_lo) / slope
        if not step < x:
            break
        if step <= 0.0:
            return 0.0
        x = step
    lo = 0.0
    hi = x
    for _ in range(_N_BISECT):
        mid = 0.5 * (lo + hi)
        if _feasible(SA, SB, SG, n_rows, xmax, delta, i, mid, 0.0, hi_next):
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * (1.0 + hi):
            break
    return lo


@njit(**KERNEL)
def passes(SA, SB, SG, n_rows, xmax, delta, hint, prev, dirty, hi, x_out, u_out, backward, forward):
    """The backward pass (``backward``), then the forward pass (``forward``), over the first
    ``n_rows[i]`` rows of each segment i: one kernel for both, so that a fresh install
    compiles what they share once (``solve`` runs both, the tests each alone).

    Args:
        SA, SB, SG: segment rows ``SA u + SB x <= SG`` (a force row's bound in N, the speed
            row's in m²/s²), Shape (N, R); n_rows: how many of them take part per segment,
            Shape (N,).
        hint: an upper bound of each controllable set (``inf`` where unknown; m²/s², as every
            set's bound), Shape (N + 1,):
            valid for a problem at most as loose as the one it came from (rows only added or
            lowered), because the sets can only shrink; where the hint is still feasible it is
            the answer, elsewhere the search runs on [0, hint].
        prev, dirty: the sets of an earlier problem, Shape (N + 1,), that differs from this one
            only in the segments with ``dirty[i]`` (rows, or xmax at either end), Shape (N,):
            a clean segment whose successor's set is unchanged keeps its set (it is the same
            function of the same numbers).
        hi: the controllable sets ``[0, hi[i]]``, Shape (N + 1,): written by the backward
            pass, read by the forward one.
        x_out, u_out: written by the forward pass from rest, the largest admissible u per
            segment that stays controllable: x (Shape (N + 1,), m²/s²), u (Shape (N,), m/s²).

    Returns:
        -1 when every set is non-empty (or the backward pass did not run), else the index of
        the first (from the end) empty set (and the forward pass does not run).
    """
    n = SA.shape[0] + 1
    if backward:
        hi[n - 1] = 0.0
        for i in range(n - 2, -1, -1):
            nxt = hi[i + 1]
            if not dirty[i] and nxt == prev[i + 1]:
                hi[i] = prev[i]
                continue
            cnt = n_rows[i]
            if not _feasible(SA, SB, SG, cnt, xmax, delta, i, 0.0, 0.0, nxt):
                return i
            top = smaller(smaller(xmax[i], X_CAP), hint[i])
            hi[i] = _largest_controllable(SA, SB, SG, cnt, xmax, delta, i, top, nxt)
    if forward:
        x_out[0] = 0.0
        for i in range(n - 1):
            x = x_out[i]
            bounds = _u_bounds(SA, SB, SG, n_rows[i], xmax, delta, i, x, 0.0, hi[i + 1])
            u = bounds[1] if bounds[1] >= bounds[0] else bounds[0]
            nxt = x + 2.0 * delta[i] * u
            # Rounding must not leave the controllable set nor make x negative.
            if nxt > hi[i + 1]:
                nxt = hi[i + 1]
            if nxt < 0.0:
                nxt = 0.0
            u_out[i] = (nxt - x) / (2.0 * delta[i])
            x_out[i + 1] = nxt
    return -1


@njit(**KERNEL)
def controllable_sets_reuse(SA, SB, SG, n_rows, xmax, delta, hint, prev, dirty, hi_out):
    """``passes``' backward pass alone: writes ``hi_out`` (Shape (N + 1,)), the controllable
    set at point i is ``[0, hi_out[i]]``; returns as ``passes``."""
    none = np.empty(0)
    return passes(
        SA, SB, SG, n_rows, xmax, delta, hint, prev, dirty, hi_out, none, none, True, False
    )


@njit(**KERNEL)
def controllable_sets_active(SA, SB, SG, n_rows, xmax, delta, hint, hi_out):
    """``controllable_sets_reuse`` with every segment computed afresh."""
    n = SA.shape[0] + 1
    return controllable_sets_reuse(
        SA, SB, SG, n_rows, xmax, delta, hint, hint, np.ones(n - 1, np.bool_), hi_out
    )


@njit(**KERNEL)
def controllable_sets(SA, SB, SG, xmax, delta, hi_out):
    """Backward pass: the largest x at each grid point from which rest at the end is reachable.

    Writes ``hi_out`` (Shape (N + 1,)); the controllable set at point i is ``[0, hi_out[i]]``.

    Returns:
        -1 when every set is non-empty, else the index of the first (from the end) empty set.
    """
    n_rows = np.full(SA.shape[0], SA.shape[1], np.int64)
    hint = np.full(SA.shape[0] + 1, math.inf)
    return controllable_sets_active(SA, SB, SG, n_rows, xmax, delta, hint, hi_out)


@njit(**KERNEL)
def controllable_sets_hinted(SA, SB, SG, xmax, delta, hint, hi_out):
    """``controllable_sets`` when an upper bound of each set is known (``hint``, Shape (N + 1,)).

    For a problem whose constraints are at least as tight as the one ``hint`` was computed
    for (a refinement that only lowers SG and xmax), the sets can only shrink; so where the hint
    is still feasible it is the answer, and elsewhere the bisection runs on [0, hint]. Writes
    ``hi_out`` (Shape (N + 1,)) and returns as ``controllable_sets``.
    """
    n_rows = np.full(SA.shape[0], SA.shape[1], np.int64)
    return controllable_sets_active(SA, SB, SG, n_rows, xmax, delta, hint, hi_out)


@njit(**KERNEL)
def greedy_forward_active(SA, SB, SG, n_rows, xmax, delta, hi, x_out, u_out):
    """``passes``' forward pass alone (``greedy_forward`` over the first ``n_rows[i]`` rows of
    each segment i)."""
    none = np.empty(0, np.bool_)
    passes(SA, SB, SG, n_rows, xmax, delta, hi, hi, none, hi, x_out, u_out, False, True)


@njit(**KERNEL)
def greedy_forward(SA, SB, SG, xmax, delta, hi, x_out, u_out):
    """Forward pass from rest: the largest admissible u per segment that stays controllable.

    Writes ``x_out`` (Shape (N + 1,), m²/s²) and ``u_out`` (Shape (N,), m/s²).
    """
    n_rows = np.full(SA.shape[0], SA.shape[1], np.int64)
    greedy_forward_active(SA, SB, SG, n_rows, xmax, delta, hi, x_out, u_out)


@njit(**KERNEL)
def maximum_velocity_curve(A, B, G, xmax, out):
    """Largest x per grid point with some admissible u (the speed limit curve), Shape (N + 1,)."""
    n = A.shape[0]
    m = A.shape[1]
    for i in range(n):
        lo = 0.0
        hi = smaller(xmax[i], X_CAP)
        for it in range(_N_BISECT + 1):
            x = hi if it == 0 else 0.5 * (lo + hi)
            u_lo = -math.inf
            u_hi = math.inf
            ok = True
            for j in range(m):
                rhs = G[i, j] - B[i, j] * x
                if A[i, j] > _TOL:
                    u_hi = smaller(u_hi, rhs / A[i, j])
                elif A[i, j] < -_TOL:
                    u_lo = larger(u_lo, rhs / A[i, j])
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
    SA: np.ndarray,
    SB: np.ndarray,
    SG: np.ndarray,
    xmax: np.ndarray,
    delta: np.ndarray,
    hint: np.ndarray | None = None,
    n_rows: np.ndarray | None = None,
    reuse: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Backward controllable sets then the forward greedy pass.

    Args:
        SA, SB, SG: segment rows (the module docstring's), Shape (N, R); xmax: Shape (N + 1,);
            delta: Shape (N,), m.
        hint: the controllable sets' upper ends ``hi`` of a problem at most as tight as this
            one (e.g. the previous refinement of the same profile), Shape (N + 1,); see
            ``passes``.
        n_rows: only the first ``n_rows[i]`` rows of segment i take part, Shape (N,) int;
            every row when not given.
        reuse: ``(prev, dirty)`` of ``passes``: the sets of a problem that
            differs from this one only in the segments flagged dirty, Shapes (N + 1,), (N,).

    Returns:
        ``(x (N + 1,), u (N,), hi (N + 1,), failed_index)``; ``failed_index`` is -1 on success,
        otherwise the grid point where no admissible motion exists (x and u are then zeros).
    """
    # One memory layout (C) whatever the caller's: every layout is a kernel specialisation of its
    # own, and the dense problem's rows are transposed views (F), which cost a fresh install a
    # second compile of these kernels (~2 s) against a copy of a few kB to MB per solve here.
    # Only the columns some segment uses are copied: the dense LP leaves room for every sample's
    # rows and uses a few (copying them all was a quarter of an example plan's CPU time).
    if n_rows is not None and SA.shape[0]:
        used = max(int(n_rows.max()), 1)
        SA, SB, SG = SA[:, :used], SB[:, :used], SG[:, :used]
    SA = np.ascontiguousarray(SA, dtype=float)
    SB = np.ascontiguousarray(SB, dtype=float)
    SG = np.ascontiguousarray(SG, dtype=float)
    xmax = np.ascontiguousarray(xmax, dtype=float)
    delta = np.ascontiguousarray(delta, dtype=float)
    n = SA.shape[0] + 1
    if n_rows is None:
        n_rows = np.full(n - 1, SA.shape[1], np.int64)
    hint = np.full(n, math.inf) if hint is None else np.ascontiguousarray(hint, dtype=float)
    hi = np.zeros(n)
    # Without ``reuse`` every segment is dirty: one specialisation of ``passes`` to compile on a
    # fresh install either way.
    prev, dirty = (hint, np.ones(n - 1, np.bool_)) if reuse is None else reuse
    x = np.zeros(n)
    u = np.zeros(n - 1)
    # Both passes in one call; after a failed backward pass the forward one does not run (x
    # and u stay zeros).
    failed = passes(SA, SB, SG, n_rows, xmax, delta, hint, prev, dirty, hi, x, u, True, True)
    return x, u, hi, int(failed)


@njit(**KERNEL, forceinline=True)
def limit_row(parts, lim, p, r):
    """Row r of ``A u + B x <= S`` at point p: ``(a F_r, b F_r, bound_r − c F_r)``.

    Args:
        parts: eq. (1)'s s̈, ṡ² and static parts (a, b, c), Shape (P, 6) each, drive then
            vertical columns (``profile.force_coefficients``' a, b, c).
        lim: the limits ``F w <= bound`` by the nonzero entries of each row of F (m, 6):
            (columns (m, K) int, values (m, K), counts (m,) int, bound (m,)); most limit rows
            touch one or two of the six forces. The sums run in ascending column order, so
            they equal the dense products (whose zero terms add nothing).
    """
    fa, fb, fc = parts
    cols, coefs, nnz, bound = lim
    acc_a = 0.0
    acc_b = 0.0
    acc_c = 0.0
    for t in range(nnz[r]):
        j = cols[r, t]
        f = coefs[r, t]
        acc_a += fa[p, j] * f
        acc_b += fb[p, j] * f
        acc_c += fc[p, j] * f
    return acc_a, acc_b, bound[r] - acc_c


@njit(**KERNEL)
def dense_check(
    parts, lim, off, tau_d, bend, dxmax, x, u, n_f, margin_n, speed_margin, todo, bad, slack,
    found,
):  # fmt: skip
    """Check a profile on dense samples inside its segments (both ends included).

    Sample q of segment k (index ``i = k n_f + q``) is the distinct point ``k (n_f − 1) + q`` of
    ``parts`` (a segment's last sample is the next one's first) and is evaluated with the
    segment's u and ``x = x_k + off_i u``. A sample must keep a slack of ``margin_n`` plus the
    share ``bend_i`` of the largest second difference of that slack around it where it is
    convex, and its squared speed must stay below ``1 − speed_margin`` of its bound, between
    samples too. Between two samples a smooth slack dips below them by at most an eighth of
    its second difference (quadratic model; a quarter is the share kept, for safety); a slack
    with a kink (a jump of its slope, e.g. where a yaw blend ends) dips by up to half of the
    larger of the two second differences beside the kink (a V whose tip lies midway), and by
    up to all of the one it has in a segment's first or last interval (the other lies beyond
    the segment's end, where the u differs): the caller gives those samples that share.

    Args:
        parts, lim: as ``limit_row``; the force bounds are ``tau_d (bound − F c)``.
        off: ``2 (s_i − s_k)`` per sample, Shape (M,); tau_d: tightening factor per sample,
            Shape (M,); bend: the share of the second difference each sample keeps beyond
            ``margin_n``, Shape (M,); dxmax: speed² bound per sample, Shape (M,).
        x: Shape (N + 1,); u: Shape (N,).
        todo: which segments to check, Shape (N,) bool (the others keep their results: a
            segment's check depends on its own x and u only).
        bad, slack: written per checked segment: failing samples and speed intervals, and the
            smallest force slack (N), Shape (N,) each.
        found: written, the failing rows of the checked segments, ``(segment, row, need)``
            per entry, row ``q (m + 1) + j`` (j = m: the sample's speed row), Shape
            (3, capacity >= M (m + 1)): for a force row the slack (N) its sample needs; for a
            speed row next to a failing speed interval, the slack (m²/s²) below ``dxmax`` that
            x must keep there (the x that brings the interval's peak to ``1 − 2 speed_margin``
            of its bound).

    Returns:
        ``(failing samples and speed intervals, smallest force slack in N, entries written)``.
    """
    fa, fb, fc = parts
    cols, coefs, nnz, bound = lim
    n_seg = u.shape[0]
    m = cols.shape[0]
    m1 = m + 1
    vals = np.empty((n_f, m))
    curv = np.empty((n_f + 2, m))  # np.empty then a fill: see planner.kernels (allocations)
    curv[:] = 0.0
    xs = np.empty(n_f)
    rim_need = np.empty(n_f)
    w = np.empty(6)
    n_found = 0
    for k in range(n_seg):
        if not todo[k]:
            continue
        n_bad = 0
        min_slack = math.inf
        uk = u[k]
        for q in range(n_f):
            i = k * n_f + q
            p = k * (n_f - 1) + q
            xq = x[k] + off[i] * uk
            xs[q] = xq
            rim_need[q] = 0.0
            # The wheel forces beyond τ-scaled static load: w = τ c + a u + b x.
            t = tau_d[i]
            for j in range(6):
                w[j] = t * fc[p, j] + fa[p, j] * uk + fb[p, j] * xq
            for r in range(m):
                acc = 0.0
                for e in range(nnz[r]):
                    acc += coefs[r, e] * w[cols[r, e]]
                v = t * bound[r] - acc
                vals[q, r] = v
                if v < min_slack:
                    min_slack = v
        # A sample keeps its share of the largest second difference around it (row q + 1 of
        # curv is sample q's, zero at the ends and beyond; the docstring says why). Half the
        # change to the neighbours, a Lipschitz bound, took up to 0.1 % of the traversal time
        # where the slack merely falls steeply.
        for q in range(1, n_f - 1):
            for r in range(m):
                curv[q + 1, r] = larger(vals[q - 1, r] - 2.0 * vals[q, r] + vals[q + 1, r], 0.0)
        for q in range(n_f):
            share = bend[k * n_f + q]
            for r in range(m):
                need = margin_n + share * larger(larger(curv[q, r], curv[q + 1, r]), curv[q + 2, r])
                if vals[q, r] < need:
                    n_bad += 1
                    found[0, n_found] = k
                    found[1, n_found] = q * m1 + r
                    found[2, n_found] = need
                    n_found += 1
        # Between two samples x is linear and the inverse speed bound (∝ squared rim coefficient)
        # is modelled linear too: their product peaks inside the interval when their slopes have
        # opposite signs, so take its exact maximum there.
        for q in range(n_f - 1):
            i = k * n_f + q
            x0 = xs[q]
            x1 = xs[q + 1]
            w0 = 1.0 / dxmax[i] if dxmax[i] < math.inf else 0.0
            w1 = 1.0 / dxmax[i + 1] if dxmax[i + 1] < math.inf else 0.0
            peak = larger(x0 * w0, x1 * w1)
            dx = x1 - x0
            dw = w1 - w0
            if dx * dw < 0.0:
                tt = -(x0 * dw + w0 * dx) / (2.0 * dx * dw)
                if 0.0 < tt < 1.0:
                    peak = larger(peak, (x0 + tt * dx) * (w0 + tt * dw))
            if peak > 1.0 - speed_margin:
                n_bad += 1
                rho = (1.0 - 2.0 * speed_margin) / peak
                rim_need[q] = larger(rim_need[q], dxmax[i] - rho * x0)
                rim_need[q + 1] = larger(rim_need[q + 1], dxmax[i + 1] - rho * x1)
        for q in range(n_f):
            if rim_need[q] > 0.0:
                found[0, n_found] = k
                found[1, n_found] = q * m1 + m
                found[2, n_found] = rim_need[q]
                n_found += 1
        bad[k] = n_bad
        slack[k] = min_slack
    total = 0
    lowest = math.inf
    for k in range(n_seg):
        total += bad[k]
        lowest = smaller(lowest, slack[k])
    return total, lowest, n_found


@njit(**KERNEL)
def limit_rows_at(parts, lim, at, A, B, S):
    """``limit_row`` of every limit row at the points ``at`` (Shape (K,) int): writes A, B, S,
    Shape (K, m) each (row i: point ``at[i]``; ``A u + B x <= S`` with u = s̈ in m/s², x = ṡ²
    in m²/s² and S in N).

    The one compiled form of the rows: the grid-only problem's at every grid point, the dense
    problem's at every distinct sample point, and the rows that join a dense LP at their
    samples' points (``apply_needs``).
    """
    for i in range(at.shape[0]):
        p = at[i]
        for r in range(A.shape[1]):
            A[i, r], B[i, r], S[i, r] = limit_row(parts, lim, p, r)


#: Extra share of the need a row gets each further time it is tightened (doubling).
_GROWTH = 0.05


def _refuse_repeats(k: np.ndarray, r: np.ndarray, width: int) -> None:
    """``ValueError`` naming the first (segment k, row r) entry given twice, Shapes (n,) each.

    ``apply_needs`` places and tightens each entry once: a repeated entry would be stored twice
    or tightened once (the loop it replaced did both in turn). ``dense_check`` names each once,
    so reaching this is a planner bug, not bad input."""
    key, first = np.unique(k * width + r, return_index=True)
    if key.size != k.size:
        twice = np.setdiff1d(np.arange(k.size), first)[0]
        raise ValueError(f"apply_needs: segment {k[twice]}, row {r[twice]} named twice")


def apply_needs(
    found: np.ndarray, n_found: int, parts: tuple, lim: tuple, off: np.ndarray,
    tau_d: np.ndarray, dxmax: np.ndarray, n_f: int, margin_n: float, keep: float,
    SA: np.ndarray, SB: np.ndarray, SG: np.ndarray, slot: np.ndarray, n_rows: np.ndarray,
    tightened: np.ndarray, dirty: np.ndarray,
) -> tuple[int, int]:  # fmt: skip
    """Act on a dense check's failing rows, in place: the LP's arrays are the profile
    solver's own working state (``_refine``'s), updated here as by the kernel this replaced,
    an exception to the planner's no-writes-into-arguments rule.

    Row r of segment k is row ``j = r mod (m + 1)`` of its sample q (index ``i = k n_f + q``,
    distinct point ``p = k (n_f − 1) + q``): over (u_k, x_k) a force row
    ``(a_j + off_i b_j) u + b_j x_k <= τ_i S_j`` (``limit_row``), or (j = m) the speed row
    ``off_i u + x_k <= dxmax_i``. A row not yet in its segment's LP joins it at the solver's
    margin: ``max(τ S − margin_n, 0)``, or ``keep dxmax``; the rows joining a segment take its
    next places in the order given. A row in it keeps the slack its sample needs below its
    untightened bound: ``SG = max(min(SG, bound − need × f), 0)`` with
    ``f = 1 + 0.05 (2^k − 1)`` for a row tightened k times before (exact the first time, a
    little more each time after, so that corrections oscillating between neighbouring samples
    still converge).

    numpy on the entries, not a compiled kernel: a check flags a few dozen rows (up to 38 in
    a 1.4 km route's plan), a few microseconds' work compiled, and the kernel was 0.6 s of a
    fresh install's first plan. The rows' numbers come from the compiled ``limit_rows_at``.

    Args:
        found, n_found: the check's ``(segment, row, need)`` entries (``dense_check``), each
            (segment, row) at most once.
        parts, lim: as ``limit_row``; off: ``2 (s_i − s_k)`` per sample, Shape (M,);
            tau_d, dxmax: tightening factor and speed² bound per sample, Shape (M,) each.
        margin_n: the solver's force margin (N); keep: the factor on a speed² bound as its row
            joins.
        SA, SB, SG: the LP, the first ``n_rows[k]`` rows of segment k, Shape (N, R) each
            (R = n_f (m + 1), room for every row), updated.
        slot: 1 + the place of row r of segment k in the LP, 0 while not in, Shape (N, R) int.
        n_rows: Shape (N,) int; tightened: per LP row, Shape (N, R) uint8; both updated.
        dirty: set True for every segment whose rows changed, Shape (N,) bool.

    Returns:
        ``(rows added, rows tightened)``.
    """
    m = lim[0].shape[0]
    k = found[0, :n_found].astype(np.int64)
    r = found[1, :n_found].astype(np.int64)
    need = found[2, :n_found]
    _refuse_repeats(k, r, slot.shape[1])
    dirty[k] = True
    q, j = np.divmod(r, m + 1)
    i = k * n_f + q
    # The speed rows' (a, b, bound), then the force rows' from their samples' limit rows.
    a, b, g = off[i], np.ones(n_found), dxmax[i]  # fancy indexing: fresh arrays
    force = np.flatnonzero(j < m)
    rows = np.empty((3, force.size, m))
    limit_rows_at(parts, lim, k[force] * (n_f - 1) + q[force], rows[0], rows[1], rows[2])
    row_a, row_b, row_slack = rows[:, np.arange(force.size), j[force]]
    a[force] = row_a + off[i[force]] * row_b
    b[force] = row_b
    g[force] = tau_d[i[force]] * row_slack
    c = slot[k, r].astype(np.int64) - 1
    new = np.flatnonzero(c < 0)
    # A joining row's place: its segment's next, after those joining it earlier in the order.
    kn = k[new]
    by_seg = np.argsort(kn, kind="stable")
    ranked = kn[by_seg]
    rank = np.empty(new.size, np.int64)
    rank[by_seg] = np.arange(new.size) - np.searchsorted(ranked, ranked, side="left")
    place = n_rows[kn] + rank
    SA[kn, place] = a[new]
    SB[kn, place] = b[new]
    joined = g[new] - margin_n
    SG[kn, place] = np.where(j[new] == m, g[new] * keep, np.where(joined < 0.0, 0.0, joined))
    slot[kn, r[new]] = place + 1
    n_rows += np.bincount(kn, minlength=n_rows.size)
    old = np.flatnonzero(c >= 0)
    ko, co = k[old], c[old]
    v = g[old] - need[old] * (1.0 + _GROWTH * (2.0 ** tightened[ko, co] - 1.0))
    v = np.where(SG[ko, co] < v, SG[ko, co], v)
    SG[ko, co] = np.where(v > 0.0, v, 0.0)
    tightened[ko, co] += 1
    return int(new.size), int(old.size)
