"""Nominal floor forces along a plan: eq. (1) inverse dynamics of the planned motion.

The plan dict keeps only the closed-loop simulation's minimum vertical force, not its time
series; this recomputes F_z,i(t) for the *planned* (nominal) motion so the viewer can plot
min_i F_z,i(t) against F_safe. The accelerations come from the samples: speed times the unit
tangent gives the velocity (first differences of positions only), whose time derivative is the
acceleration; the yaw acceleration is the time derivative of ω.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from api.exports.samples import ExportError, PathSamples, path_samples
from dynamics import Vehicle
from dynamics.model import inverse_dynamics_batch


def planned_accelerations(samples: PathSamples) -> np.ndarray:
    """(ax, ay, q3ddot) of the planned motion at each sample (m/s², m/s², rad/s²). Shape (N, 3)."""
    t = samples.t_s
    keep = np.concatenate(([True], np.diff(t) > 1e-9))
    if keep.sum() < 2:
        raise ExportError("the path's time stamps do not advance; no accelerations to compute")
    tk, xy, s, v, w = (
        t[keep],
        samples.xy_m[keep],
        samples.s_m[keep],
        samples.v_mps[keep],
        samples.omega_radps[keep],
    )
    if np.ptp(s) <= 0:
        raise ExportError("the path has zero length")
    s_strict = s + 1e-12 * np.arange(s.size)  # np.gradient needs distinct abscissae
    tangent = np.gradient(xy, s_strict, axis=0)
    tangent /= np.maximum(np.hypot(tangent[:, 0], tangent[:, 1]), 1e-12)[:, None]
    velocity = v[:, None] * tangent
    accel = np.column_stack([np.gradient(velocity, tk, axis=0), np.gradient(w, tk)])
    out = np.empty((t.size, 3))
    # Repeated time stamps take the values of the previous distinct one.
    out[:] = accel[np.cumsum(keep) - 1]
    return out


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
