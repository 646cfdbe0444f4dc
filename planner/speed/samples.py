"""The chosen path sampled in time, for the answer and the exports (DESIGN §5)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.speed.profile import Profile


@dataclass(frozen=True)
class PathSamples:
    """The chosen path sampled in time. Every array Shape (N,).

    Attributes:
        t (s), x, y (m), yaw (rad), v (m/s, speed of the mass centre), omega (rad/s, yaw rate),
        s (m, arc length), accel (m/s², path acceleration s̈).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    s: np.ndarray
    accel: np.ndarray


def sample_path(profile: Profile, dt_s: float = 0.05, ds_m: float = 0.1) -> PathSamples:
    """The profile sampled at the grid times and every ``dt_s`` (and at most ``ds_m`` apart)."""
    t_grid = np.arange(0.0, profile.duration_s, dt_s)
    # The profile grid is at most ds_m apart in s when ds_m >= its spacing; add midpoints if not.
    s_step = float(np.max(np.diff(profile.s)))
    extra = max(int(math.ceil(s_step / ds_m)), 1)
    t_s = np.interp(
        np.linspace(0.0, profile.length_m, extra * (profile.s.size - 1) + 1), profile.s, profile.t
    )
    t = np.unique(np.concatenate([t_grid, t_s, [profile.duration_s]]))
    # Drop near-duplicates (they would collide once rounded for JSON); keep the end time.
    keep = np.concatenate([[True], np.diff(t) > 1e-3])
    t = t[keep]
    t[-1] = profile.duration_s
    s, sdot, sddot = profile.states_at(t)
    pos = profile.path.position(s)
    q, dq, _ = profile.heading.evaluate(profile.path, s)
    return PathSamples(
        t=t, x=pos[:, 0], y=pos[:, 1], yaw=q, v=sdot, omega=dq * sdot, s=s, accel=sddot
    )
