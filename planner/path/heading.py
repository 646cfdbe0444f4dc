"""The vehicle's yaw along a path: q3(s) from the start pose's yaw to the goal's.

The triangle is anisotropic (it tips over sooner towards a wheel than towards an edge, and each
wheel pushes only along f_i), so the yaw in between is a free choice that changes how fast the path
can be driven. Two families:

- ``tangent``: q3 = path tangent angle + a constant offset (the body keeps its attitude relative
  to the motion);
- ``fixed``: q3 held at a constant value (no yaw rate in the middle of the path).

Either is joined to the start and goal yaw by C² quintic blends over ``blend_m`` at each end, so
q3, q3' and q3'' are continuous and the blends add no jump in yaw acceleration at their seams.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Protocol

import numpy as np

#: Offsets by which the triangle's limits repeat (120°, its rotational symmetry).
SYMMETRY_RAD = 2.0 * math.pi / 3.0


class ArcLengthPath(Protocol):
    """What the heading and profile need from a path (``planner.path.splines.PathSpline`` has)."""

    length_m: float

    def position(self, s: np.ndarray) -> np.ndarray: ...

    def derivative(self, s: np.ndarray, order: int = 1) -> np.ndarray: ...

    def curvature(self, s: np.ndarray) -> np.ndarray: ...

    def curvature_derivative(self, s: np.ndarray) -> np.ndarray: ...


def _smoothstep(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic 0→1 blend on [0, 1] with zero first and second derivatives at both ends."""
    z = np.clip(z, 0.0, 1.0)
    s = z**3 * (10.0 - 15.0 * z + 6.0 * z * z)
    ds = 30.0 * z * z * (1.0 - z) ** 2
    dds = 60.0 * z * (1.0 - z) * (1.0 - 2.0 * z)
    return s, ds, dds


def _wrap(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class Heading:
    """A yaw law q3(s) along one path.

    Attributes:
        mode: ``"tangent"`` or ``"fixed"``.
        offset_rad: tangent mode: offset of the yaw from the tangent angle; fixed mode: the held
            yaw itself (rad).
        start_yaw_rad, goal_yaw_rad: yaw at s = 0 and s = L (rad), already unwrapped to the
            representation nearest the middle law.
        blend_m: length of each end blend (m).
        length_m: path length L (m).
        table_s, table_theta: unwrapped tangent angle on a coarse grid, used only to choose the
            branch of atan2 at arbitrary s. Shape (K,) each.
        middle_ends: the middle law's yaw (rad) at s = 0 and L on the path the law was made
            for (``make_heading``), which every evaluation blends from.
    """

    mode: str
    offset_rad: float
    start_yaw_rad: float
    goal_yaw_rad: float
    blend_m: float
    length_m: float
    table_s: np.ndarray
    table_theta: np.ndarray
    middle_ends: tuple[float, float]

    @property
    def seams(self) -> tuple[float, ...]:
        """Arc lengths (m) inside the path where the blends give q3'' a kink (its slope jumps):
        where each end blend meets the middle law (the quintic's third derivative is not zero
        at its ends). Shape (≤ 2,), ascending. The path's own kinks (a tangent law's q3'' is
        κ', which kinks at a cubic's knots: ``PathSpline.kinks``) are not among them."""
        inside = {self.blend_m, self.length_m - self.blend_m}
        return tuple(sorted(s for s in inside if 0.0 < s < self.length_m))

    def middle(self, path: ArcLengthPath, s: np.ndarray) -> tuple[np.ndarray, ...]:
        """The law without its end blends: (q3, q3', q3''), Shape (N,) each."""
        s = np.asarray(s, float).reshape(-1)
        tangent = _law_tangent(self.mode, path, s, self.table_s, self.table_theta)
        q = _middle_yaw(self.mode, self.offset_rad, tangent)
        if self.mode == "fixed":
            return q, np.zeros(s.size), np.zeros(s.size)
        return q, path.curvature(s), path.curvature_derivative(s)

    def evaluate(self, path: ArcLengthPath, s: np.ndarray) -> tuple[np.ndarray, ...]:
        """q3 (rad), dq3/ds (rad/m), d²q3/ds² (rad/m²) at arc lengths s. Shape (N,) each."""
        s = np.asarray(s, float).reshape(-1)
        q, dq, ddq = self.middle(path, s)
        q, dq, ddq = q.copy(), dq.copy(), ddq.copy()  # (the path's may be its memoised arrays)
        ell = self.blend_m
        # Each end blend changes only the points within blend_m of its end (beyond, its weight
        # is 1 and its slopes 0): evaluated there alone, in the same operations.
        near = self._blended(s / ell, self.start_yaw_rad - self.middle_ends[0])
        if near is not None:
            at, gap, (w, dw, ddw) = near
            q[at] = q[at] + gap * (1.0 - w)
            dq[at] = dq[at] - gap * dw / ell
            ddq[at] = ddq[at] - gap * ddw / ell**2
        near = self._blended((self.length_m - s) / ell, self.goal_yaw_rad - self.middle_ends[1])
        if near is not None:
            at, gap, (w, dw, ddw) = near
            q[at] = q[at] + gap * (1.0 - w)
            dq[at] = dq[at] + gap * dw / ell
            ddq[at] = ddq[at] - gap * ddw / ell**2
        return q, dq, ddq

    @staticmethod
    def _blended(z: np.ndarray, gap: float) -> tuple[np.ndarray, float, tuple] | None:
        """The points of an end blend (its coordinate ``z`` = distance from the end / blend_m
        below 1), the yaw gap it closes (rad) and its ``_smoothstep`` there; None if none."""
        at = np.flatnonzero(z < 1.0)
        return (at, gap, _smoothstep(z[at])) if at.size else None


def _tangent_angle(
    path: ArcLengthPath, s: np.ndarray, table_s: np.ndarray, table_theta: np.ndarray
) -> np.ndarray:
    """The path's tangent angle (rad) at arc lengths s, on the branch of the unwrapped table
    (``Heading.table_s``, ``table_theta``). Shape (N,)."""
    d = path.derivative(s, 1)
    raw = np.arctan2(d[:, 1], d[:, 0])
    ref = np.interp(s, table_s, table_theta)
    return ref + _wrap(raw - ref)


def _law_tangent(
    mode: str, path: ArcLengthPath, s: np.ndarray, table_s: np.ndarray, table_theta: np.ndarray
) -> np.ndarray:
    """What ``_middle_yaw`` reads of the path at arc lengths s: a tangent law's tangent angle
    (rad, ``_tangent_angle``); zeros for a fixed law, which reads none. Shape (N,)."""
    if mode == "tangent":
        return _tangent_angle(path, s, table_s, table_theta)
    return np.zeros(s.size)


def _middle_yaw(mode: str, offset_rad: float, tangent: np.ndarray) -> np.ndarray:
    """The middle law's yaw q3 (rad) from the tangent angle (rad) at the same points
    (``_law_tangent``): tangent + offset, or the held yaw ``offset_rad``. Shape (N,)."""
    if mode == "fixed":
        return np.full(tangent.shape, offset_rad)
    return tangent + offset_rad


def _tangent_table(path: ArcLengthPath, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    s = np.linspace(0.0, path.length_m, max(n, 2))
    d = path.derivative(s, 1)
    return s, np.unwrap(np.arctan2(d[:, 1], d[:, 0]))


def _nearest(value: float, target: float, period: float) -> float:
    """The representative of ``value`` modulo ``period`` closest to ``target``."""
    return target + float(_wrap_period(value - target, period))


def _wrap_period(a: float, period: float) -> float:
    return (a + period / 2.0) % period - period / 2.0


def default_blend_m(length_m: float) -> float:
    """End-blend length (m): up to 1.5 m, never more than a third of the path."""
    return min(1.5, length_m / 3.0)


def make_heading(
    path: ArcLengthPath,
    start_yaw_rad: float,
    goal_yaw_rad: float,
    mode: str,
    offset_rad: float = 0.0,
    blend_m: float | None = None,
    symmetric: bool = True,
    table: tuple[np.ndarray, np.ndarray] | None = None,
) -> Heading:
    """Build a yaw law; the middle law's branch is picked to need the least rotation at the ends.

    Args:
        mode: ``"tangent"`` (offset from the tangent) or ``"fixed"`` (``offset_rad`` is the yaw).
        symmetric: the vehicle's limits repeat every 120° (no payload offset), so the middle law
            may be shifted by multiples of 120° to shorten the start blend.
        table: the path's unwrapped tangent angle table (``Heading.table_s``, ``table_theta``),
            when already made for another law on the same path; made here otherwise.
    """
    for name, value in (("start yaw", start_yaw_rad), ("goal yaw", goal_yaw_rad)):
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")
    if mode not in ("tangent", "fixed"):
        raise ValueError(f"heading mode must be 'tangent' or 'fixed', got {mode!r}")
    length = float(path.length_m)
    ell = default_blend_m(length) if blend_m is None else float(blend_m)
    if not (0.0 < ell <= length / 2.0 + 1e-12):
        raise ValueError(f"blend length must be in (0, L/2] = (0, {length / 2:.3f}] m, got {ell}")
    table_s, table_theta = _tangent_table(path) if table is None else table
    period = SYMMETRY_RAD if symmetric else 2.0 * math.pi
    ends = _law_tangent(mode, path, np.array([0.0, length]), table_s, table_theta)
    q0 = float(_middle_yaw(mode, offset_rad, ends)[0])
    shift = _nearest(q0, start_yaw_rad, period) - q0
    offset = offset_rad + shift
    q_ends = _middle_yaw(mode, offset, ends)
    middle_ends = (float(q_ends[0]), float(q_ends[1]))
    goal = _nearest(goal_yaw_rad, middle_ends[1], 2.0 * math.pi)
    return Heading(
        mode, offset, float(start_yaw_rad), goal, ell, length, table_s, table_theta, middle_ends
    )


def heading_options(
    path: ArcLengthPath,
    start_yaw_rad: float,
    goal_yaw_rad: float,
    n_offsets: int = 6,
    symmetric: bool = True,
) -> list[Heading]:
    """The yaw laws worth comparing on a path: tangent + offsets over one symmetry period, and
    held fixed at the start's or the goal's yaw."""
    period = SYMMETRY_RAD if symmetric else 2.0 * math.pi
    # One tangent table for every law (it depends on the path alone).
    law = partial(
        make_heading, path, start_yaw_rad, goal_yaw_rad, symmetric=symmetric,
        table=_tangent_table(path),
    )  # fmt: skip
    out = [law("tangent", k * period / n_offsets) for k in range(n_offsets)]
    out += [law("fixed", yaw) for yaw in (start_yaw_rad, goal_yaw_rad)]
    return out
