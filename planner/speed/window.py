"""A profile re-solved under new tightening factors only over a window around where they changed.

The time-optimal profile (``planner.speed.profile``) is the forward greedy pass inside the
backward controllable sets (``planner.speed.reachability``). When τ changes only on grid points
[lo, hi], the new profile x* is nowhere above the parent's x (the limits are only tighter) and
differs from it only in a neighbourhood: the window [a, b] of grid points, a < lo, b > hi. The
window's problem is the parent's dense problem restricted to the segments [a, b) with its ends
at the parent's speeds: the forward pass starts at x(a) and the backward pass ends at x(b) (as
bounds: ``_bounded_solve``). Its solution is the new profile's over the window when both ends
are reached:

- left: the window's controllable set at a holds the parent's x(a), so the parent's motion up to
  a (its limits unchanged) is still admissible and leads into it; the greedy pass, never above
  the parent's and never below an admissible motion, takes it up to a;
- right: the window's motion arrives at x(b), where the parent's goes on under unchanged limits,
  so the joined motion is admissible, and no admissible motion is faster anywhere in the window
  (any is admissible for the window's problem, whose greedy pass is the fastest).

An end that is not reached moves out (the window doubles its margin on that side) until it is,
or the window is the whole route (then it is the full re-solve itself). The dense check runs on
the window's segments; every other segment keeps the parent's motion and limits, which passed it.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import partial

import numpy as np

from planner.speed import reachability
from planner.speed.profile import (
    Profile,
    _Setup,
    _solve_dense,
    _timed,
    binding_runs,
    profile_setup,
)

#: A window's first margin on either side of the changed τ (m); it doubles on a side whose
#: end the new profile does not reach.
MARGIN_M = 2.0
#: Relative tolerance on x (m²/s²) at a window's end for the end to count as reached.
REJOIN_RTOL = 1e-9


def _bounded_solve(x_start: float, x_end: float):
    """``reachability.solve`` with the forward pass starting at ``x_start`` (or lower, where the
    controllable set is lower) and the backward pass ending at most at ``x_end`` (m²/s²).

    One free segment (no rows, length 1 m) is put before the grid and one after it: from rest,
    a free segment reaches any x at the grid's first point, clipped there at ``x_start``; from
    any x at the last point, one reaches rest, clipped there at ``x_end``. They are taken off
    again (the dense check never sees them).
    """

    def solve(SA, SB, SG, xmax, delta, hint=None, n_rows=None, reuse=None):
        n = delta.size
        pad2 = lambda a: np.concatenate([np.zeros((1, a.shape[1])), a, np.zeros((1, a.shape[1]))])  # noqa: E731
        bound = np.concatenate([[0.0], xmax, [0.0]])
        bound[1] = min(bound[1], x_start)
        bound[-2] = min(bound[-2], x_end)
        rows = np.full(n, SA.shape[1], np.int64) if n_rows is None else n_rows
        hint = np.full(n + 1, math.inf) if hint is None else hint
        if reuse is not None:
            reuse = (
                np.concatenate([[0.0], reuse[0], [0.0]]),
                np.concatenate([[True], reuse[1], [True]]),
            )
        used = max(int(rows.max()), 1)
        x, u, hi, failed = reachability.solve(
            pad2(SA[:, :used]), pad2(SB[:, :used]), pad2(SG[:, :used]), bound,
            np.concatenate([[1.0], delta, [1.0]]), np.concatenate([[math.inf], hint, [math.inf]]),
            np.concatenate([[0], rows, [0]]), reuse,
        )  # fmt: skip
        return x[1:-1], u[1:-1], hi[1:-1], (failed - 1 if failed > 0 else min(failed, 0))

    return solve


def _window_setup(st: _Setup, a: int, b: int) -> _Setup:
    """``st`` restricted to its segments [a, b) (grid points a..b), every array a slice (its
    dense samples: q per segment, its distinct points: q − 1 per segment and the last); its
    bounds at τ = 1 made from the slices (``_Setup.bounds``)."""
    q = st.frac.size
    dense = slice(a * q, b * q)
    points = slice(a * (q - 1), b * (q - 1) + 1)
    grid, segs = slice(a, b + 1), slice(a, b)
    return replace(
        st,
        s=st.s[grid],
        delta=st.delta[segs],
        A=st.A[grid],
        B=st.B[grid],
        slack=st.slack[grid],
        xmax_raw=st.xmax_raw[grid],
        seg=st.seg[dense] - a,
        s_dense=st.s_dense[dense],
        bend=st.bend[dense],
        parts=tuple(p[points] for p in st.parts),
        off=st.off[dense],
        peak2=st.peak2[segs],
        cap_kind=st.cap_kind[segs],
        seg_cap=st.seg_cap[segs],
        rim_x=st.rim_x[grid],
        untightened=None,
    )


def _solve_window(
    st: _Setup, parent: Profile, tau: np.ndarray, tau_speed: np.ndarray, a: int, b: int
) -> tuple[np.ndarray, np.ndarray, int, float, bool, bool]:
    """The window [a, b]'s (x (b − a + 1,), u (b − a,), re-solves, smallest dense force slack N,
    left end reached, right end reached) under τ, τ_speed (Shape (N + 1,) each)."""
    sub = _window_setup(st, a, b)
    xmax = sub.bounds(tau_speed[a : b + 1])[1]
    x0, x1 = float(parent.x[a]), float(parent.x[b])
    solve = _bounded_solve(x0, x1)
    x, u, rounds, slack = _solve_dense(sub, tau[a : b + 1], tau_speed[a : b + 1], xmax, solve)
    left = a == 0 or x[0] >= x0 - REJOIN_RTOL * (1.0 + x0)
    right = b == st.s.size - 1 or x[-1] >= x1 - REJOIN_RTOL * (1.0 + x1)
    return x, u, rounds, slack, left, right


def _changed(parent: Profile, tau: np.ndarray) -> tuple[int, int] | None:
    """First and last grid point whose τ differs from the parent's (``None`` if none)."""
    idx = np.flatnonzero(tau != parent.tightening)
    return (int(idx[0]), int(idx[-1])) if idx.size else None


def windowed_profile(parent: Profile, tau: np.ndarray, tighten_speed: bool = True) -> Profile:
    """``parent`` (default limits) re-solved under tightening factors τ (Shape (N + 1,)),
    the same profile as ``time_optimal_profile(..., s_grid=parent.s, tightening=tau,
    zones=parent.zones, tighten_speed=tighten_speed).shaped(parent.shaping_s)`` (to float
    rounding), solved over a window only (module docstring).

    ``parent`` must have been solved with the same ``tighten_speed``. Its
    ``dense_min_margin_n`` becomes the least of the parent's and the window's (a lower bound
    of the new profile's: the window's samples are re-checked, not the rest).
    """
    tau = np.asarray(tau, dtype=float)
    if tau.shape != parent.s.shape or not np.all((tau > 0.0) & (tau <= 1.0)):
        raise ValueError("tightening factors must lie in (0, 1], one per grid point")
    tau_speed = tau if tighten_speed else np.ones(tau.size)
    span = _changed(parent, tau)
    if span is None:
        return replace(parent, tightening=tau)
    st = profile_setup(parent.path, parent.heading, parent.vehicle, parent.s, zones=parent.zones)
    last = parent.s.size - 1
    # A grid-only parent (no dense check) is no part of the dense profile: the whole route.
    left_m = right_m = math.inf if math.isnan(parent.dense_min_margin_n) else MARGIN_M
    while True:
        a = int(np.searchsorted(parent.s, parent.s[max(span[0] - 1, 0)] - left_m))
        b = int(np.searchsorted(parent.s, parent.s[min(span[1] + 1, last)] + right_m))
        a, b = max(min(a, span[0] - 1), 0), min(max(b, span[1] + 1), last)
        # Even: the speed box rises at even points first, then at odd ones (``_raised_box``).
        a -= a % 2
        x_w, u_w, rounds, slack, left, right = _solve_window(st, parent, tau, tau_speed, a, b)
        if left and right:
            break
        left_m, right_m = left_m * (1 if left else 2), right_m * (1 if right else 2)
    x, u = parent.x.copy(), parent.u.copy()
    x[a : b + 1] = x_w
    u[a:b] = u_w
    slack = min(slack, parent.dense_min_margin_n)
    return _assembled(parent, st, x, u, tau, tau_speed, rounds, slack)


def _assembled(
    parent: Profile,
    st: _Setup,
    x: np.ndarray,
    u: np.ndarray,
    tau: np.ndarray,
    tau_speed: np.ndarray,
    refinements: int,
    min_slack: float,
) -> Profile:
    """``parent`` with the motion x (N + 1,), u (N,) under τ, τ_speed, as ``profile._solve``
    builds a profile (times from x, its binding runs computed on first use)."""
    sdot, t = _timed(st.s, st.delta, x)
    return replace(
        parent,
        x=x,
        sdot=sdot,
        u=u,
        t=t,
        duration_s=float(t[-1]) + parent.shaping_s,
        tightening=tau,
        dense_min_margin_n=float(min_slack),
        refinements=refinements,
        bound_by=partial(binding_runs, st, x, u, tau, tau_speed),
    )
