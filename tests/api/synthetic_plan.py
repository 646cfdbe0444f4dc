"""A plan dict with known geometry (line, quarter circle, line) for export tests.

The path is built here from closed forms, independently of the planner, so exports can be checked
against exact positions, arc lengths and headings.
"""

from __future__ import annotations

import math

import numpy as np

STRAIGHT_1_M = 5.0
RADIUS_M = 2.0
STRAIGHT_2_M = 3.0
ARC_M = 0.5 * math.pi * RADIUS_M
LENGTH_M = STRAIGHT_1_M + ARC_M + STRAIGHT_2_M
V_STRAIGHT_MPS = 2.0
V_ARC_MPS = 1.0
ACCEL_MPS2 = 1.0


def exact_position(s_m: np.ndarray) -> np.ndarray:
    """Position at arc length ``s_m`` (m). Shape (N, 2)."""
    s = np.asarray(s_m, dtype=float)
    out = np.empty((s.shape[0], 2))
    a = s <= STRAIGHT_1_M
    out[a] = np.c_[s[a], np.zeros(a.sum())]
    b = (s > STRAIGHT_1_M) & (s <= STRAIGHT_1_M + ARC_M)
    phi = (s[b] - STRAIGHT_1_M) / RADIUS_M
    out[b] = np.c_[STRAIGHT_1_M + RADIUS_M * np.sin(phi), RADIUS_M * (1 - np.cos(phi))]
    c = s > STRAIGHT_1_M + ARC_M
    out[c] = np.c_[
        np.full(c.sum(), STRAIGHT_1_M + RADIUS_M), RADIUS_M + s[c] - STRAIGHT_1_M - ARC_M
    ]
    return out


def speed_limit(s_m: np.ndarray) -> np.ndarray:
    """Curvature speed limit (m/s). Shape (N,)."""
    s = np.asarray(s_m, dtype=float)
    on_arc = (s > STRAIGHT_1_M) & (s <= STRAIGHT_1_M + ARC_M)
    return np.where(on_arc, V_ARC_MPS, V_STRAIGHT_MPS)


def synthetic_plan(ds_m: float = 0.05, yaw_end_rad: float = 0.5 * math.pi) -> dict:
    """A ``PlanResult.to_dict()``-shaped plan along the line–arc–line path."""
    n = int(math.ceil(LENGTH_M / ds_m)) + 1
    s = np.linspace(0.0, LENGTH_M, n)
    step = s[1] - s[0]
    lim = speed_limit(s)
    v = lim.copy()
    v[0] = 0.0
    for i in range(1, n):  # forward pass: acceleration limit
        v[i] = min(lim[i], math.sqrt(v[i - 1] ** 2 + 2 * ACCEL_MPS2 * step))
    v[-1] = 0.0
    for i in range(n - 2, -1, -1):  # backward pass: braking limit
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * ACCEL_MPS2 * step))
    t = np.concatenate(([0.0], np.cumsum(2 * step / (v[:-1] + v[1:]))))
    xy = exact_position(s)
    yaw = yaw_end_rad * s / LENGTH_M
    path = [
        {
            "t": float(t[i]),
            "x": float(xy[i, 0]),
            "y": float(xy[i, 1]),
            "yaw": float(yaw[i]),
            "v": float(v[i]),
        }
        for i in range(n)
    ]
    cand_xy = exact_position(np.linspace(0, LENGTH_M, 40)) + np.array([0.0, 0.3])
    return {
        "id": "p-test",
        "status": "ok",
        "duration_s": float(t[-1]),
        "length_m": LENGTH_M,
        "min_vertical_force_n": 600.0,
        "path": path,
        "candidates": [
            {"rank": 0, "status": "chosen", "length_m": LENGTH_M, "points": xy[::10].tolist()},
            {"rank": 1, "status": "slower", "length_m": LENGTH_M + 0.1, "points": cand_xy.tolist()},
        ],
    }


def exact_nurbs() -> dict:
    """The line–arc–line path as an exact rational quadratic NURBS (``Nurbs.to_dict()`` form).

    Lines are quadratic Béziers with a middle control point; the quarter circle is the classic
    rational Bézier with middle weight cos 45°. Knots double at the joins (G1 there, like the
    path itself).
    """
    c = STRAIGHT_1_M
    r = RADIUS_M
    cps = [
        (0.0, 0.0, 1.0),
        (c / 2, 0.0, 1.0),
        (c, 0.0, 1.0),
        (c + r, 0.0, math.sqrt(0.5)),
        (c + r, r, 1.0),
        (c + r, r + STRAIGHT_2_M / 2, 1.0),
        (c + r, r + STRAIGHT_2_M, 1.0),
    ]
    u1 = STRAIGHT_1_M / LENGTH_M
    u2 = (STRAIGHT_1_M + ARC_M) / LENGTH_M
    return {
        "degree": 2,
        "knotVector": [0.0, 0.0, 0.0, u1, u1, u2, u2, 1.0, 1.0, 1.0],
        "controlPoints": [{"x": x, "y": y, "weight": w} for x, y, w in cps],
    }
