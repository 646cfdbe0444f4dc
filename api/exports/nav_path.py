"""nav_msgs/Path-shaped JSON of a plan (ROS 2 field names), with the speed profile beside it.

``poses[i]`` is a ``geometry_msgs/PoseStamped``: the stamp is ``stamp_s + t_i`` (s), the position
the mass centre's floor projection (m, z = 0) and the orientation the yaw as a unit quaternion
about z. ``speed_profile[i]`` holds the same sample's time, arc length, speed and yaw rate, which
nav_msgs/Path has no place for.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from api.exports.samples import ExportError, path_samples, wrap_angle


def ros_time(seconds: float) -> dict:
    """``builtin_interfaces/Time`` of ``seconds`` (s ≥ 0): ``{"sec": int, "nanosec": int}``."""
    if not math.isfinite(seconds) or seconds < 0.0:
        raise ExportError(f"a ROS time stamp must be a finite number ≥ 0 s, got {seconds!r}")
    # Split before scaling: epoch seconds × 1e9 would exceed a double's 53-bit mantissa.
    whole = math.floor(seconds)
    carry, nanosec = divmod(round((seconds - whole) * 1e9), 1_000_000_000)
    sec = whole + carry
    return {"sec": int(sec), "nanosec": int(nanosec)}


def yaw_quaternion(yaw_rad: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of rotations by ``yaw_rad`` about z. Shape (N, 4)."""
    half = 0.5 * np.asarray(yaw_rad, dtype=float)
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1)


def plan_to_nav_path(plan: Mapping, *, frame_id: str = "map", stamp_s: float = 0.0) -> dict:
    """The plan's path as nav_msgs/Path JSON plus ``speed_profile``.

    Args:
        plan: a stored plan (``PlanResult.to_dict()``).
        frame_id: the ROS frame of the map (the plan's coordinates are in the map frame).
        stamp_s: time of the motion's start (s since the epoch, or 0 for relative stamps).

    Raises:
        ExportError: the plan is not ``ok``, its path is unusable, or ``stamp_s`` is negative.
    """
    if not frame_id or not isinstance(frame_id, str):
        raise ExportError("frame_id must be a non-empty string")
    samples = path_samples(plan)
    quats = yaw_quaternion(samples.yaw_rad)
    poses = []
    for i in range(len(samples)):
        x, y = samples.xy_m[i]
        qx, qy, qz, qw = quats[i]
        poses.append(
            {
                "header": {"stamp": ros_time(stamp_s + samples.t_s[i]), "frame_id": frame_id},
                "pose": {
                    "position": {"x": float(x), "y": float(y), "z": 0.0},
                    "orientation": {"x": float(qx), "y": float(qy), "z": float(qz), "w": float(qw)},
                },
            }
        )
    profile = [
        {
            "t": float(samples.t_s[i]),
            "s": float(samples.s_m[i]),
            "v": float(samples.v_mps[i]),
            "yaw": wrap_angle(samples.yaw_rad[i]),
            "omega": float(samples.omega_radps[i]),
        }
        for i in range(len(samples))
    ]
    return {
        "header": {"stamp": ros_time(stamp_s), "frame_id": frame_id},
        "poses": poses,
        "speed_profile": profile,
        "units": {"t": "s", "s": "m", "v": "m/s", "yaw": "rad", "omega": "rad/s"},
        "duration_s": float(samples.t_s[-1] - samples.t_s[0]),
        "length_m": samples.length_m,
    }
