"""Closed-form arc-length-parameterised paths (straight segments, circular arcs).

They follow the interface of ``planner.path.splines.PathSpline`` that the speed profile consumes
(``length_m``, ``position``, ``derivative``, ``tangent``, ``curvature``, ``curvature_derivative``),
so the profile can be checked against closed forms and benchmarked without the route pipeline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _check_s(s: np.ndarray) -> np.ndarray:
    arr = np.asarray(s, dtype=float).reshape(-1)
    if not np.all(np.isfinite(arr)):
        raise ValueError("arc length s must be finite")
    return arr


@dataclass(frozen=True)
class StraightPath:
    """Segment from ``start`` in direction ``heading_rad`` of length ``length_m`` (m)."""

    start: tuple[float, float]
    heading_rad: float
    length_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.length_m) and self.length_m > 0.0):
            raise ValueError(f"length_m must be a finite positive number, got {self.length_m!r}")

    def position(self, s: np.ndarray) -> np.ndarray:
        """Points at arc length s (m). Shape (N, 2)."""
        s = _check_s(s)
        d = np.array([math.cos(self.heading_rad), math.sin(self.heading_rad)])
        return np.asarray(self.start, float)[None, :] + s[:, None] * d[None, :]

    def derivative(self, s: np.ndarray, order: int = 1) -> np.ndarray:
        """d^order position / ds^order. Shape (N, 2)."""
        s = _check_s(s)
        if order == 1:
            d = np.array([math.cos(self.heading_rad), math.sin(self.heading_rad)])
            return np.broadcast_to(d, (s.size, 2)).copy()
        return np.zeros((s.size, 2))

    def tangent(self, s: np.ndarray) -> np.ndarray:
        """Unit tangent. Shape (N, 2)."""
        return self.derivative(s, 1)

    def curvature(self, s: np.ndarray) -> np.ndarray:
        """Signed curvature (1/m). Shape (N,)."""
        return np.zeros(_check_s(s).size)

    def curvature_derivative(self, s: np.ndarray) -> np.ndarray:
        """d curvature / ds (1/m²). Shape (N,)."""
        return np.zeros(_check_s(s).size)


@dataclass(frozen=True)
class ArcPath:
    """Circular arc of radius ``radius_m`` about ``center``, from polar angle ``start_angle_rad``,
    turning left (counter-clockwise) when ``left`` else right, of length ``length_m``."""

    center: tuple[float, float]
    radius_m: float
    start_angle_rad: float
    length_m: float
    left: bool = True

    def __post_init__(self) -> None:
        for name in ("radius_m", "length_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite positive number, got {value!r}")

    @property
    def _sign(self) -> float:
        return 1.0 if self.left else -1.0

    def _angle(self, s: np.ndarray) -> np.ndarray:
        return self.start_angle_rad + self._sign * _check_s(s) / self.radius_m

    def position(self, s: np.ndarray) -> np.ndarray:
        """Points at arc length s (m). Shape (N, 2)."""
        a = self._angle(s)
        c = np.asarray(self.center, float)
        return c[None, :] + self.radius_m * np.column_stack([np.cos(a), np.sin(a)])

    def derivative(self, s: np.ndarray, order: int = 1) -> np.ndarray:
        """d^order position / ds^order. Shape (N, 2)."""
        if order < 1:
            raise ValueError(f"order must be >= 1, got {order}")
        a = self._angle(s)
        k = self._sign / self.radius_m
        # d/ds of (cos a, sin a) is k (−sin a, cos a): each order rotates by 90° and scales by k.
        rot = a + order * math.pi / 2.0
        return self.radius_m * k**order * np.column_stack([np.cos(rot), np.sin(rot)])

    def tangent(self, s: np.ndarray) -> np.ndarray:
        """Unit tangent. Shape (N, 2)."""
        return self.derivative(s, 1)

    def curvature(self, s: np.ndarray) -> np.ndarray:
        """Signed curvature (1/m, positive turning left). Shape (N,)."""
        return np.full(_check_s(s).size, self._sign / self.radius_m)

    def curvature_derivative(self, s: np.ndarray) -> np.ndarray:
        """d curvature / ds (1/m²). Shape (N,)."""
        return np.zeros(_check_s(s).size)
