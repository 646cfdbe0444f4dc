"""The sampled path of a stored plan, parsed once and checked, for every export format.

A stored plan is the JSON of ``PlanResult.to_dict()`` (DESIGN §5): ``path`` is a list of samples
``{t, x, y, yaw, v}`` (s, m, m, rad, m/s) at ≤ 0.1 s or ≤ 0.1 m spacing. The exports are pure
functions of that dict; this module turns it into arrays and rejects what cannot be exported with
an :class:`ExportError` a user can act on.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np


class ExportError(ValueError):
    """A plan cannot be exported in the requested form (not ``ok``, no path, bad numbers...)."""


@dataclass(frozen=True)
class PathSamples:
    """The chosen path of a plan as arrays.

    Attributes:
        t_s: time stamps from the start of the motion (s). Shape (N,), non-decreasing.
        xy_m: positions of the mass centre's floor projection, map frame (m). Shape (N, 2).
        yaw_rad: heading q3, unwrapped so that consecutive values differ by less than π (rad).
            Shape (N,).
        v_mps: planned translational speed (m/s). Shape (N,), ≥ 0.
        s_m: arc length along the polyline through the samples (m). Shape (N,), s_m[0] = 0.
        omega_radps: planned yaw rate (rad/s), from the plan's ``omega`` when given, else from
            finite differences of ``yaw_rad`` over ``t_s``. Shape (N,).
    """

    t_s: np.ndarray
    xy_m: np.ndarray
    yaw_rad: np.ndarray
    v_mps: np.ndarray
    s_m: np.ndarray
    omega_radps: np.ndarray

    @property
    def length_m(self) -> float:
        """Arc length of the sample polyline (m)."""
        return float(self.s_m[-1])

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


_REQUIRED_KEYS = ("t", "x", "y", "yaw", "v")


def plan_status(plan: Mapping) -> str:
    """The plan's ``status`` string, or an :class:`ExportError` when the dict is not a plan."""
    if not isinstance(plan, Mapping):
        raise ExportError(f"a plan must be a JSON object, got {type(plan).__name__}")
    status = plan.get("status")
    if not isinstance(status, str):
        raise ExportError("the plan has no 'status'; is this a PlanResult dict?")
    return status


def path_samples(plan: Mapping) -> PathSamples:
    """Parse and check ``plan["path"]``.

    Raises:
        ExportError: the plan's status is not ``ok``, it has fewer than two samples, a sample lacks
            one of t, x, y, yaw, v or holds a non-finite number, time runs backwards, a speed is
            negative, or the path has no length.
    """
    status = plan_status(plan)
    if status != "ok":
        raise ExportError(
            f"plan status is {status!r}: only a plan with status 'ok' has a path to export"
        )
    path = plan.get("path")
    if not isinstance(path, list) or len(path) < 2:
        raise ExportError("the plan's 'path' must be a list of at least two samples")
    rows = []
    for i, sample in enumerate(path):
        if not isinstance(sample, Mapping):
            raise ExportError(f"path sample {i} is not an object")
        missing = [k for k in _REQUIRED_KEYS if k not in sample]
        if missing:
            raise ExportError(f"path sample {i} lacks {', '.join(missing)}")
        try:
            row = [float(sample[k]) for k in _REQUIRED_KEYS]
            omega = sample.get("omega")
            row.append(float(omega) if omega is not None else math.nan)
        except (TypeError, ValueError) as exc:
            raise ExportError(f"path sample {i} holds a non-numeric value") from exc
        if not all(math.isfinite(x) for x in row[:5]):
            raise ExportError(f"path sample {i} holds a non-finite number (NaN or inf)")
        rows.append(row)
    a = np.asarray(rows, dtype=float)
    t, xy, yaw, v = a[:, 0], a[:, 1:3], a[:, 3], a[:, 4]
    if np.any(np.diff(t) < 0.0):
        raise ExportError("path time stamps 't' must be non-decreasing")
    if np.any(v < 0.0):
        raise ExportError("path speeds 'v' must be ≥ 0 m/s")
    s = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))))
    if s[-1] <= 1e-9:
        raise ExportError("the path has zero length; nothing to drive")
    yaw = np.unwrap(yaw)
    omega = a[:, 5] if np.all(np.isfinite(a[:, 5])) else _yaw_rate(t, yaw)
    return PathSamples(t_s=t, xy_m=xy, yaw_rad=yaw, v_mps=v, s_m=s, omega_radps=omega)


def _yaw_rate(t_s: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """Finite-difference yaw rate (rad/s), zero across repeated time stamps. Shape (N,)."""
    dt = np.diff(t_s)
    dyaw = np.diff(yaw_rad)
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.where(dt > 1e-12, dyaw / np.where(dt > 1e-12, dt, 1.0), 0.0)
    # Each sample gets the larger of its two neighbouring interval rates, so no peak is lost.
    left = np.concatenate(([rate[0]], rate))
    right = np.concatenate((rate, [rate[-1]]))
    return np.where(np.abs(left) > np.abs(right), left, right)


def wrap_angle(angle_rad: float) -> float:
    """``angle_rad`` wrapped into [−π, π] (rad)."""
    return math.remainder(float(angle_rad), math.tau)
