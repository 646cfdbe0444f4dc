"""Nominal floor forces along a plan: eq. (1) inverse dynamics of the planned motion.

The plan dict keeps only the closed-loop simulation's minimum vertical force, not its time
series; this recomputes F_z,i(t) for the *planned* (nominal) motion so the viewer can plot
min_i F_z,i(t) against F_safe. The accelerations come from the samples: speed times the unit
tangent gives the velocity (first differences of positions only), whose time derivative is the
acceleration; the yaw acceleration is the time derivative of ω. It is the nominal model's view
(no burden, no tracking error), typically a little above what the verification saw.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from api.exports.samples import ExportError, PathSamples, path_samples
from dynamics import Vehicle
from dynamics.model import inverse_dynamics_batch

#: Least spacing (m, s) between the samples differentiated: the plan merges a time grid and an
#: arc-length grid, so neighbours can be 0.2 ms apart, where its 0.1 mm rounding would dominate.
MIN_DS_M = 0.05
MIN_DT_S = 0.02


def _spaced(s_m: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Indices of a subsequence at least MIN_DS_M and MIN_DT_S apart, ends included. Shape (K,)."""
    keep = [0]
    for i in range(1, s_m.size - 1):
        if s_m[i] - s_m[keep[-1]] >= MIN_DS_M and t_s[i] - t_s[keep[-1]] >= MIN_DT_S:
            keep.append(i)
    if t_s[-1] - t_s[keep[-1]] < 0.5 * MIN_DT_S and len(keep) > 1:
        keep.pop()
    keep.append(s_m.size - 1)
    return np.asarray(keep)


def planned_accelerations(samples: PathSamples) -> np.ndarray:
    """(ax, ay, q3ddot) of the planned motion at each sample (m/s², m/s², rad/s²). Shape (N, 3).

    Differentiated on a subsequence of well-spaced samples and interpolated back in time.
    """
    t, s = samples.t_s, samples.s_m
    if t[-1] - t[0] <= 0 or s[-1] <= 0:
        raise ExportError("the path's time or length does not advance; no accelerations")
    idx = _spaced(s, t)
    if idx.size < 3:
        return np.zeros((t.size, 3))
    tk, sk, xy = t[idx], s[idx], samples.xy_m[idx]
    tangent = np.gradient(xy, sk, axis=0)
    tangent /= np.maximum(np.hypot(tangent[:, 0], tangent[:, 1]), 1e-12)[:, None]
    velocity = samples.v_mps[idx, None] * tangent
    accel_k = np.column_stack(
        [np.gradient(velocity, tk, axis=0), np.gradient(samples.omega_radps[idx], tk)]
    )
    return np.column_stack([np.interp(t, tk, accel_k[:, j]) for j in range(3)])


def plan_vertical_forces(plan: Mapping, vehicle: Vehicle | None = None) -> dict:
    """Nominal vertical floor forces along the plan (JSON-ready).

    Returns:
        ``{"t_s": [...], "min_vertical_force_n_series": [...], "vertical_n": [[A, B, C], ...],
        "f_safe_n": .., "min_nominal_n": .., "verified_min_vertical_force_n": .. | None,
        "model": "nominal"}``; forces in N, times in s.

    Raises:
        ExportError: the plan has no usable path.
    """
    vehicle = vehicle or Vehicle()
    samples = path_samples(plan)
    accel = planned_accelerations(samples)
    _, vertical = inverse_dynamics_batch(vehicle, samples.yaw_rad, samples.omega_radps, accel)
    fz_min = vertical.min(axis=1)
    verified = plan.get("min_vertical_force_n")
    return {
        "model": "nominal",
        "t_s": samples.t_s.tolist(),
        "min_vertical_force_n_series": fz_min.tolist(),
        "vertical_n": vertical.tolist(),
        "f_safe_n": float(plan.get("f_safe_n") or vehicle.f_safe),
        "min_nominal_n": float(fz_min.min()),
        "verified_min_vertical_force_n": float(verified) if verified is not None else None,
    }
