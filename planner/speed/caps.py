"""Speed caps along a path: operating limits and site speed zones as bounds on x = ṡ².

Each cap is one more linear constraint per grid point of the profile (``planner.profile``):

- the vehicle's ``max_speed_mps``: ṡ <= v (S is arc-length parameterised, so ṡ is its speed);
- ``max_yaw_rate_radps``: |dq3/ds| ṡ <= ω, i.e. x <= ω² / (dq3/ds)²;
- a speed zone: ṡ <= v_zone wherever the footprint (the circle of the swept radius about S)
  overlaps the zone.

The caps are evaluated at samples no further apart than ``CAP_SPACING_M`` and a segment's cap is
the least over its samples (both ends included), applied at both its grid points: x is linear in
s within a segment, so the cap then holds at every instant of the segment. A zone counts as
overlapped at a sample within the swept radius plus half the sample spacing of it, so no instant
between samples is missed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely

from dynamics.vehicle import Vehicle

#: Largest spacing (m) of the samples the caps are evaluated at.
CAP_SPACING_M = 0.02

#: Labels of the caps, as reported per profile part (``Profile.binding``).
CAP_LABELS = ("max_speed", "max_yaw_rate", "speed_zone")


@dataclass(frozen=True, eq=False)
class SpeedZones:
    """A map's speed zones, ready for point queries (shared by every query on the map).

    Attributes:
        polygons: the zones, Shape (Z,) object array of shapely polygons.
        limits_mps: their speed limits (m/s), Shape (Z,).
        names: their labels.
    """

    polygons: np.ndarray
    limits_mps: np.ndarray
    names: tuple[str, ...] = ()
    _tree: shapely.STRtree = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_tree", shapely.STRtree(self.polygons))

    @classmethod
    def of(cls, zones) -> SpeedZones | None:
        """From ``planner.maps.SpeedZone`` objects; ``None`` when there are none."""
        zones = tuple(zones)
        if not zones:
            return None
        polys = np.empty(len(zones), dtype=object)
        polys[:] = [z.polygon for z in zones]
        return cls(polys, np.array([z.max_speed_mps for z in zones]), tuple(z.name for z in zones))

    def limit_at(self, xy: np.ndarray, radius_m: float) -> np.ndarray:
        """Least zone limit (m/s) over the zones within ``radius_m`` of each point; inf where
        none. ``xy`` Shape (N, 2); returns Shape (N,)."""
        pts = shapely.points(np.asarray(xy, float).reshape(-1, 2))
        out = np.full(len(pts), math.inf)
        idx_pt, idx_zone = self._tree.query(pts, predicate="dwithin", distance=radius_m)
        np.minimum.at(out, idx_pt, self.limits_mps[idx_zone])
        return out

    def __getstate__(self) -> dict:
        return {"polygons": self.polygons, "limits_mps": self.limits_mps, "names": self.names}

    def __setstate__(self, state: dict) -> None:
        for k, v in state.items():
            object.__setattr__(self, k, v)
        self.__post_init__()


def _samples(s: np.ndarray) -> tuple[np.ndarray, int]:
    """Samples per segment (N, q) including both ends, q - 1 steps at most CAP_SPACING_M."""
    delta = np.diff(s)
    q = max(2, int(math.ceil(float(np.max(delta)) / CAP_SPACING_M)) + 1)
    frac = np.linspace(0.0, 1.0, q)
    return s[:-1, None] + frac[None, :] * delta[:, None], q


def segment_caps(
    path, heading, vehicle: Vehicle, s: np.ndarray, zones: SpeedZones | None
) -> tuple[np.ndarray, np.ndarray]:
    """Per segment the least speed² cap (m²/s², Shape (N,), inf where none) and which cap it is
    (index into ``CAP_LABELS``, -1 for none, Shape (N,) int).

    Args:
        path: arc-length path of the mass centre; heading: its yaw law; s: grid (N + 1,), m.
    """
    op = vehicle.operating
    n_seg = s.size - 1
    caps = np.full((len(CAP_LABELS), n_seg), math.inf)
    caps[0] = op.speed_cap_mps**2
    yaw = op.yaw_rate_cap_radps
    if not math.isfinite(yaw) and zones is None:
        return _least(caps)
    at, q = _samples(s)
    flat = at.reshape(-1)
    if math.isfinite(yaw):
        dq = np.abs(heading.evaluate(path, flat)[1]).reshape(n_seg, q)
        with np.errstate(divide="ignore", over="ignore"):
            caps[1] = np.min(np.where(dq > 0, (yaw / np.maximum(dq, 1e-300)) ** 2, math.inf), 1)
    if zones is not None:
        step = float(np.max(np.diff(s))) / (q - 1)
        reach = vehicle.swept_radius_m + 0.5 * step
        v = zones.limit_at(path.position(flat), reach).reshape(n_seg, q)
        caps[2] = np.min(v, axis=1) ** 2
    return _least(caps)


def _least(caps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    kind = np.argmin(caps, axis=0)
    least = caps[kind, np.arange(caps.shape[1])]
    return least, np.where(np.isfinite(least), kind, -1)


def grid_caps(seg_caps: np.ndarray) -> np.ndarray:
    """Speed² cap per grid point (N + 1,): the least of the segments on either side."""
    out = np.full(seg_caps.size + 1, math.inf)
    out[:-1] = seg_caps
    out[1:] = np.minimum(out[1:], seg_caps)
    return out
