"""Smoothing splines that stay inside the territory, arc-length parameterised (DESIGN §4.5).

A candidate route (a polyline with clearance) becomes a quintic (C⁴, so curvature and its
derivative are continuous) parametric smoothing spline. Each data point may deviate by at most
its clearance minus the margin; the smoothing weights are set from that allowance, and where the
fitted spline comes closer to the territory boundary than the margin the weights there are raised
and the smoothing reduced, until the spline keeps the margin everywhere; the last resort is the
interpolating cubic through the densely resampled polyline. The margin is checked against the
boundary's exact distances (1-Lipschitz: a sample certifies the arc length by which its clearance
exceeds the demand, either side of it), starting from the pre-check's samples at and between the
data points (as densely as the data points' clearance over the demand asks) and halving only the
stretches their reaches leave uncovered.

The spline's own parameter u is re-parameterised by arc length numerically: s(u) by Gauss–Legendre
quadrature of |r'(u)| per sub-interval, u(s) by a cubic Hermite interpolant with the exact slope
du/ds = 1/|r'(u)|. Derivatives with respect to s follow from the chain rule.
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import shapely
from numba import njit
from scipy.interpolate import BSpline, CubicHermiteSpline, PPoly, splprep
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

from dynamics.jit import KERNEL
from planner.graph.weights import resample_polyline
from planner.path.differentials import arc_differentials
from planner.path.penalised_fit import penalised_fit
from planner.space.clearance import exact_boundary_distance, geometry_boundary_index

#: Data-point spacing (m) of the resampled route the spline is fitted to.
FIT_STEP_M = 0.25
#: Spacing (m, of the control polygon's length) of the arc-length table's uniform grid.
ARC_TABLE_STEP_M = 0.1
#: Intervals of the arc-length table's uniform grid at least.
ARC_TABLE_MIN = 200
#: Largest per-point deviation scale (m) of the smoothing fit.
MAX_SIGMA_M = 0.3
#: A refit raises the weights of the data points within this many of a violation by this factor.
REFIT_WINDOW_POINTS = 4
REFIT_WEIGHT_GAIN = 4.0
#: A data point where the route turns by more than this (deg, between its directions over two
#: points either side) with an allowance below :data:`CORNER_ALLOWANCE_M` (m) is a corner the
#: smoothing would cut by more than the allowance: the first fit raises the weights around it
#: as a refit would (on narrow aisles 60 % of the first fits failed at such corners, none after).
CORNER_TURN_DEG = 15.0
CORNER_ALLOWANCE_M = 0.2
#: Arc-length spacing (m) of the margin check's first samples when no pre-check has sampled the
#: curve (the fit's own pre-check has: its samples are the check's first level).
SEED_STEP_M = 0.1
#: The fit's pre-check samples each data interval (of arc length h, between data points whose
#: clearance exceeds the largest demand by d at least) at ceil(h / (2 SEED_COVER d)) points,
#: :data:`SEED_MIN_PER` to :data:`SEED_MAX_PER`: about as densely as the dense check's
#: halving would end up sampling it (two samples whose clearance exceeds the demand by d
#: cover 2 d of arc between them), so that one batch of exact distances replaces its rounds.
#: In 0.3 m wide aisle territory (d ~ 0.05 m at a 0.1 m margin) two per interval covered 292
#: of 1071 stretches of a fit and the first halving round sampled almost the whole curve again.
SEED_COVER = 0.8
SEED_MIN_PER = 2
SEED_MAX_PER = 8
#: A stretch of curve between two samples is halved until their reaches cover it, down to this
#: length (m); one still uncovered then is judged a violation.
FINE_STEP_M = 1e-3
#: Slack (m) of the cover test, in the lenient direction (reaches adding to w − slack cover a
#: stretch of arc length w): a resolution, not an arc-length error bound. The table's arc
#: lengths are off by up to 9e-5 m between its nodes (forward Hermite s(u); u(s) 5.5e-5 m) on a
#: 40 m quintic with tight corners, but a slack in the conservative direction cannot certify a
#: curve whose pose is on the boundary (demand 0 there, the clearance growing from 0 at a slope
#: just under 1): 1 µm accepts that. What a certified stretch keeps is therefore the demand
#: less about 1e-4 m (the table's error plus the slack), not less 1 µm.
COVER_TOL_M = 1e-6
#: Gauss-Legendre nodes per arc-table interval: on the narrow-aisle candidates (~150 m quintics)
#: 4 nodes give every s within 4e-10 m of 8 nodes' (6: 6e-14 m) at 5 evaluations of r' per
#: interval instead of 7 (the table was the largest evaluation cost of a fit).
_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(4)


class SplineError(ValueError):
    """No spline through the route keeps the required margin (or the route is unusable)."""


@dataclass(frozen=True)
class Nurbs:
    """A (non-rational in effect) NURBS curve for VDA 5050 trajectories.

    Attributes:
        degree: polynomial degree p.
        knots: clamped knot vector normalised to [0, 1], Shape (M + p + 1,).
        control_points: Shape (M, 2), m.
        weights: all 1, Shape (M,).
    """

    degree: int
    knots: np.ndarray
    control_points: np.ndarray
    weights: np.ndarray

    def to_dict(self) -> dict:
        """JSON-ready form (the VDA 5050 ``trajectory`` fields plus the degree)."""
        return {
            "degree": int(self.degree),
            "knotVector": self.knots.tolist(),
            "controlPoints": [
                {"x": float(x), "y": float(y), "weight": float(w)}
                for (x, y), w in zip(self.control_points, self.weights, strict=True)
            ],
        }


@dataclass(frozen=True)
class PathSpline:
    """An arc-length parameterised planar path of the mass centre.

    All methods take s in metres from the start (scalar or Shape (N,)); s is clipped to
    [0, length_m]. Vector results are Shape (N, 2) (or (2,) for a scalar s).
    """

    tck: tuple
    length_m: float
    u_of_s: CubicHermiteSpline

    def _u(self, s) -> tuple[np.ndarray, bool]:
        arr = np.asarray(s, dtype=float)
        if np.any(~np.isfinite(arr)):
            raise ValueError("arc length s must be finite")
        scalar = arr.ndim == 0
        u = np.clip(self.u_of_s(np.clip(np.atleast_1d(arr), 0.0, self.length_m)), 0.0, 1.0)
        return u, scalar

    @cached_property
    def _curves(self) -> dict[int, BSpline]:
        """r(u) and its parameter derivatives as B-splines of both coordinates, each built when
        first needed (a margin check needs only r; a profile the first three derivatives): an
        evaluation is then one pass per order (``splev`` differentiates again per call and
        coordinate)."""
        return {}

    @cached_property
    def kinks(self) -> tuple[float, ...]:
        """Arc lengths (m) of the interior knots when the degree p is below 5, ascending; empty
        for a quintic. A spline of degree p is C^(p−1): at a knot its p-th derivative jumps, so
        for p <= 4 the slope of S''' (p = 3: S''' itself) jumps there, and with it the slope
        of the profile's limits, which read S'' and, through κ' (a tangent yaw law's q3''),
        S''' (``planner.speed.profile.bend_shares``); a quintic's first jump is in S⁽⁵⁾."""
        t, _, k = self.tck
        if k >= 5:
            return ()
        knots = np.unique(np.asarray(t, float)[k + 1 : len(t) - k - 1])
        # u(s) is monotone: its table's nodes invert it (every knot is one: ``_power_table``).
        s_nodes = self.u_of_s.x
        s = np.interp(knots, self.u_of_s(s_nodes), s_nodes)
        return tuple(float(v) for v in s if 0.0 < v < self.length_m)

    def _raw(self, u: np.ndarray, order: int) -> np.ndarray:
        curves = self._curves
        if order not in curves:
            if 0 not in curves:
                curves[0] = _curve(self.tck)
            curves[order] = curves[0].derivative(order) if order else curves[0]
        return curves[order](u)

    @staticmethod
    def _out(v: np.ndarray, scalar: bool) -> np.ndarray:
        return v[0] if scalar else v

    def position(self, s) -> np.ndarray:
        """Points r(s), m."""
        u, scalar = self._u(s)
        return self._out(self._raw(u, 0), scalar)

    def differentials(self, s: np.ndarray) -> dict[str, np.ndarray]:
        """Every arc-length differential at once, from one evaluation of the parameter derivatives.

        Args:
            s: arc lengths (m), Shape (N,).

        Returns:
            ``d1``, ``d2``, ``d3``: d^k r / ds^k, Shape (N, 2) each; ``k``: signed curvature (1/m)
            and ``dk``: its derivative dκ/ds (1/m²), Shape (N,) each.
        """
        u, _ = self._u(np.atleast_1d(np.asarray(s, dtype=float)))
        curves = self._curves
        for order in (1, 2, 3):
            if order not in curves:
                self._raw(u[:0], order)  # builds and keeps r(u)'s derivative of this order
        c1, c2, c3 = (np.ascontiguousarray(curves[order].c) for order in (1, 2, 3))
        first = curves[1]
        # (one compiled pass per point: the chain rule and the cross products as numpy did them)
        d1, d2, d3, k, dk = arc_differentials(
            np.ascontiguousarray(u), np.ascontiguousarray(first.t), int(first.k), c1, c2, c3
        )
        return {"d1": d1, "d2": d2, "d3": d3, "k": k, "dk": dk}

    def derivative(self, s, order: int = 1) -> np.ndarray:
        """d^order r / ds^order for order 1..3 (unit tangent, curvature vector, its rate)."""
        if order not in (1, 2, 3):
            raise ValueError(f"derivative order must be 1, 2 or 3, got {order!r}")
        return self._out(self.differentials(s)[f"d{order}"], np.ndim(s) == 0)

    def tangent(self, s) -> np.ndarray:
        """Unit tangent dr/ds."""
        return self.derivative(s, 1)

    def curvature(self, s) -> np.ndarray:
        """Signed curvature κ(s) = r_s × r_ss (1/m), positive turning left."""
        return self._out(self.differentials(s)["k"], np.ndim(s) == 0)

    def curvature_derivative(self, s) -> np.ndarray:
        """dκ/ds (1/m²): ``r_s × r_sss`` since ``r_ss × r_ss = 0``."""
        return self._out(self.differentials(s)["dk"], np.ndim(s) == 0)

    def sample(self, ds_m: float) -> np.ndarray:
        """Points at arc-length spacing at most ``ds_m``, both ends included. Shape (N, 2)."""
        return self.position(self.sample_s(ds_m))

    def sample_s(self, ds_m: float) -> np.ndarray:
        """The arc lengths :meth:`sample` uses. Shape (N,)."""
        if not (math.isfinite(ds_m) and ds_m > 0.0):
            raise ValueError(f"sample spacing must be a positive length, got {ds_m!r}")
        n = max(int(math.ceil(self.length_m / ds_m)), 1) + 1
        return np.linspace(0.0, self.length_m, n)

    def to_nurbs(self) -> Nurbs:
        """The spline as a NURBS: knots in [0, 1], control points, unit weights."""
        t, c, k = self.tck
        m = len(t) - k - 1
        knots = (np.asarray(t) - t[0]) / (t[-1] - t[0])
        cps = np.column_stack([np.asarray(c[0])[:m], np.asarray(c[1])[:m]])
        return Nurbs(degree=int(k), knots=knots, control_points=cps, weights=np.ones(m))


def _curve(tck: tuple) -> BSpline:
    """r(u) of a FITPACK ``tck`` as one B-spline of both coordinates (one compiled pass per
    evaluation instead of ``splev``'s one per coordinate). Built without BSpline's input checks
    (0.14 ms, a tenth of a failed fit attempt's cost): a ``tck`` here is FITPACK's or
    ``penalised_fit``'s, valid by construction."""
    t, c, k = tck
    n = len(t) - k - 1
    coef = np.column_stack([c[0][:n], c[1][:n]]).astype(float, copy=False)
    return BSpline.construct_fast(np.ascontiguousarray(t, dtype=float), coef, int(k))


def _tables(curve: BSpline) -> tuple[PPoly, np.ndarray, np.ndarray, np.ndarray]:
    """r(u) of ``curve`` (``_curve``'s) in power form on each knot span, and its arc-length
    table: u grid, s(u) and |r'(u)| on it, Shapes (n + 1,) (``_power_table``, compiled: the
    power form evaluates r(u) at about a quarter of de Boor's (BSpline's) cost per point, which
    pays on the ~10⁴ points of a long route's margin check).

    Every knot span (one polynomial piece, where |r'| is smooth) is split into intervals of at
    most :data:`ARC_TABLE_STEP_M` of its control polygon's length (an upper bound of the
    curve's), each integrated by Gauss-Legendre; :data:`ARC_TABLE_MIN` intervals at least.
    """
    c = np.ascontiguousarray(curve.c, dtype=float)
    polygon = float(np.sum(np.hypot(*np.diff(c, axis=0).T)))
    # a float either way: an int (ARC_TABLE_MIN) is a second specialisation, compiled again
    density = float(max(polygon / ARC_TABLE_STEP_M, ARC_TABLE_MIN))
    t = np.ascontiguousarray(curve.t, dtype=float)
    x, coef, u, s, speed = _power_table(t, c, int(curve.k), density, _GAUSS_X, _GAUSS_W)
    return PPoly.construct_fast(coef, x), u, s, speed


@njit(**KERNEL, error_model="numpy")
def _power_table(t, c, k, density, gauss_x, gauss_w):
    """r(u) of the B-spline (knots ``t``, coefficients ``c`` Shape (n, 2), degree ``k``) in power
    form on each knot span, and its arc-length table, in one pass.

    Power form: the derivatives of orders 0..k at each span's left breakpoint (the local
    control points differentiated, then de Boor's algorithm at the breakpoint), divided by m!:
    ``coef[k - m, i]`` multiplies ``(u - x_i)^m`` (``PPoly``'s layout), Shape (k + 1, S, 2),
    breakpoints ``x`` Shape (S + 1,). Table: every span split into ``ceil(du * density)``
    intervals (at least one), each integrated by Gauss-Legendre (``gauss_x``, ``gauss_w`` on
    [-1, 1]) of |r'(u)| from the power form: u, s(u) and |r'(u)| at the interval ends,
    Shapes (N + 1,).
    """
    n = len(t) - k - 1
    x = np.empty(n - k + 1)
    span = np.empty(n - k, dtype=np.int64)  # index j of each span: t[j] <= u < t[j + 1]
    m_x = 0
    for j in range(k, n):
        if t[j + 1] > t[j]:
            x[m_x] = t[j]
            span[m_x] = j
            m_x += 1
    x[m_x] = t[n]
    x = x[: m_x + 1]
    coef = np.zeros((k + 1, m_x, 2))
    local = np.empty((k + 1, 2))
    work = np.empty((k + 1, 2))
    for i in range(m_x):
        j = span[i]
        for p in range(k + 1):
            local[p, 0], local[p, 1] = c[j - k + p, 0], c[j - k + p, 1]
        fact = 1.0
        for m in range(k + 1):
            if m > 0:  # the local control points of the m-th derivative (k - m + 1 of them)
                fact *= m
                for p in range(k - m + 1):
                    g = j - k + p
                    den = t[g + k + 1] - t[g + m]
                    f = (k - m + 1) / den if den > 0.0 else 0.0
                    local[p, 0] = f * (local[p + 1, 0] - local[p, 0])
                    local[p, 1] = f * (local[p + 1, 1] - local[p, 1])
            q = k - m  # its degree: de Boor at u = t[j]
            for p in range(q + 1):
                work[p, 0], work[p, 1] = local[p, 0], local[p, 1]
            for r in range(1, q + 1):
                for p in range(q, r - 1, -1):
                    lo = t[p + j - q]
                    den = t[p + 1 + j - r] - lo
                    a = (t[j] - lo) / den if den > 0.0 else 0.0
                    work[p, 0] = (1.0 - a) * work[p - 1, 0] + a * work[p, 0]
                    work[p, 1] = (1.0 - a) * work[p - 1, 1] + a * work[p, 1]
            coef[k - m, i, 0] = work[q, 0] / fact
            coef[k - m, i, 1] = work[q, 1] / fact
    per = np.empty(m_x, dtype=np.int64)
    for i in range(m_x):
        per[i] = max(int(math.ceil((x[i + 1] - x[i]) * density)), 1)
    total = int(per.sum())
    u = np.empty(total + 1)
    s = np.empty(total + 1)
    speed = np.empty(total + 1)
    s[0] = 0.0
    n_g = len(gauss_x)
    at = 0
    for i in range(m_x):
        width = x[i + 1] - x[i]
        du = width / per[i]
        # each interval's start, then its Gauss nodes; the last span also closes at u = x[-1]
        for q in range(per[i] + 1 if i == m_x - 1 else per[i]):
            acc = 0.0
            for g in range(n_g + 1 if q < per[i] else 1):
                if g == 0:
                    v = q * du if q < per[i] else width
                else:
                    v = (q + 0.5 * (1.0 + gauss_x[g - 1])) * du
                dx, dy = 0.0, 0.0  # r'(v) by Horner
                for m in range(k, 0, -1):
                    dx = dx * v + m * coef[k - m, i, 0]
                    dy = dy * v + m * coef[k - m, i, 1]
                norm = math.sqrt(dx * dx + dy * dy)
                if g == 0:
                    u[at + q] = x[i] + v if q < per[i] else x[i + 1]
                    speed[at + q] = norm
                else:
                    acc += gauss_w[g - 1] * norm
            if q < per[i]:
                s[at + q + 1] = s[at + q] + 0.5 * du * acc
        at += per[i]
    return x, coef, u, s, speed


def _make_path_spline(
    tck: tuple,
) -> tuple[PathSpline, PPoly, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The path of ``tck``, its power form and its arc-length table (u, s(u), |r'(u)|, Shapes
    (n + 1,), ``_tables``); the spline keeps the r(u) it was measured with."""
    curve = _curve(tck)
    power, u, s, speed = _tables(curve)
    if not np.all(np.isfinite(s)):
        raise SplineError("the fitted spline is not finite")
    if np.any(speed <= 1e-9) or np.any(s[1:] <= s[:-1]):
        raise SplineError(
            "the fitted spline has a cusp (zero speed); the route doubles back on itself"
        )
    spline = PathSpline(tck=tck, length_m=float(s[-1]), u_of_s=_hermite(s, u, 1.0 / speed))
    spline._curves[0] = curve
    return spline, power, (u, s, speed)


def _hermite(x: np.ndarray, y: np.ndarray, dydx: np.ndarray) -> CubicHermiteSpline:
    """``CubicHermiteSpline(x, y, dydx)`` (Shapes (n,), x strictly increasing, all finite, as the
    caller has checked), its coefficients computed as scipy's constructor does, without that
    constructor's input preparation (0.9 ms of a 2.6 ms arc-length table on a Nav2 query)."""
    dx = x[1:] - x[:-1]
    slope = (y[1:] - y[:-1]) / dx
    t = (dydx[:-1] + dydx[1:] - 2 * slope) / dx
    c = np.empty((4, len(x) - 1))
    c[0] = t / dx
    c[1] = (slope - dydx[:-1]) / dx - t
    c[2] = dydx[:-1]
    c[3] = y[:-1]
    return CubicHermiteSpline.construct_fast(c, np.ascontiguousarray(x, dtype=float), True)


def _clean(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise SplineError(f"route points must have shape (K, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise SplineError("route points must be finite")
    keep = np.concatenate(([True], _norm(pts[1:] - pts[:-1]) > 1e-9))
    pts = pts.compress(keep, axis=0)
    if len(pts) < 2:
        raise SplineError("a route needs at least two distinct points")
    return pts


def _guarded(
    geom, q: np.ndarray, dist: np.ndarray, inside: np.ndarray, required_m, below_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The inside test and the demand of points ``q`` (Shape (N, 2)) with clearance ``dist``.

    ``inside`` (Shape (N,) bool) marks the points already known inside; GEOS tests the others
    (a closed set: a point on the boundary is in). The demand ``required_m`` is evaluated only
    where it can matter, outside or closer than ``below_m`` (at least the largest demand plus
    the caller's tolerance); elsewhere it is -inf. Returns (inside, demand), Shape (N,) each.
    """
    inside = _inside(geom, q, inside)
    return inside, _demand_at(required_m, q, ~inside | (dist < below_m), -np.inf)


def _demand_at(required_m, p: np.ndarray, where: np.ndarray, fill: float) -> np.ndarray:
    """The demand ``required_m`` (m) at the points ``p`` (Shape (N, 2)) where ``where``
    (Shape (N,) bool), evaluated only there (it costs a tree query per call); ``fill``
    elsewhere. Shape (N,)."""
    out = np.full(len(p), fill, dtype=float)
    at = np.flatnonzero(where)
    if len(at):
        out[at] = required_m(_rows(p, at))
    return out


def _inside(geom, q: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Whether points ``q`` (Shape (N, 2)) are in ``geom``: true where ``known`` (Shape (N,)
    bool), GEOS tests the others (a closed set: a point on the boundary is in). Shape (N,)."""
    inside = known.copy()
    test = np.flatnonzero(~inside)
    if len(test):
        inside[test] = shapely.intersects_xy(geom, q[test, 0], q[test, 1])
    return inside


def _position(spline: PathSpline, s: np.ndarray, curve: PPoly | None) -> np.ndarray:
    """``spline.position(s)``, r(u) evaluated by ``curve`` (its power form) if given."""
    if curve is None:
        return spline.position(s)
    # (s is the check's own, finite and within the length: ``_u``'s checks are not needed)
    return curve(np.clip(spline.u_of_s(s), 0.0, 1.0))


@dataclass(frozen=True)
class _Samples:
    """Points of a curve, all inside the territory, ascending along it.

    Attributes:
        at: their parameter (u of the curve, or arc length s, m), Shape (N,).
        p: the points, Shape (N, 2), m.
        clear: a lower bound of each one's distance to the boundary (m), Shape (N,).
        exact: where ``clear`` is the distance itself, Shape (N,) bool.
        demand: the clearance required there (m), NaN where not evaluated, Shape (N,).
    """

    at: np.ndarray
    p: np.ndarray
    clear: np.ndarray
    exact: np.ndarray
    demand: np.ndarray


def _uniform_samples(spline: PathSpline, geom, index, curve: PPoly | None) -> _Samples:
    """The curve every :data:`SEED_STEP_M` of arc length at most, measured and tested by GEOS
    (the check's first level when no pre-check has sampled it), at arc lengths ``at``."""
    s = spline.sample_s(min(SEED_STEP_M, spline.length_m / 8.0))
    p = _position(spline, s, curve)
    inside = shapely.intersects_xy(geom, p[:, 0], p[:, 1])
    clear = np.where(inside, exact_boundary_distance(index, p), -np.inf)
    return _Samples(s, p, clear, np.ones(len(s), bool), np.full(len(s), np.nan))


def _demand_where_needed(demand, clear, p, required_m, below_m, required_max_m) -> np.ndarray:
    """``demand`` (Shape (N,), NaN: not evaluated) evaluated where a sample's clearance
    ``clear`` (Shape (N,)) is below ``below_m`` (m, at least the largest demand; Shape (N,) or
    scalar); elsewhere NaN becomes the largest demand, never less than the true one, so a
    stretch certified with it keeps the true one too. A new array, Shape (N,)."""
    unknown = np.isnan(demand)
    fresh = _demand_at(required_m, p, unknown & (clear < below_m), np.nan)
    out = np.where(unknown, fresh, demand)
    return np.where(np.isnan(out), required_max_m, out)


def _reach(
    required_m,
    p: np.ndarray,
    clear: np.ndarray,
    q: np.ndarray,
    required_max_m: float,
    needed_m: np.ndarray | float,
) -> np.ndarray:
    """Arc length (m, Shape (N,)) either side of samples ``p`` (Shape (N, 2), clearance or a
    lower bound of it ``clear``, demand ``q``, Shape (N,) each, m) over which the curve keeps
    the demand, up to ``needed_m`` (m; what a cover can use): with r = min(c − q, needed) and U
    an upper bound of the demand over the disc of radius r (the pointwise demand may rise
    within it), min(c − U, r): a point at arc length t <= that, within t of the sample, has
    clearance >= c − t >= U. ``required_m.upper`` gives U (the smaller the disc, the tighter);
    a demand without one is bounded by the largest, ``required_max_m``. Asked only where q is
    below the largest (elsewhere U = q)."""
    reach = np.minimum(np.maximum(clear - q, 0.0), needed_m)
    low = np.flatnonzero((reach > 0.0) & (q < required_max_m))
    if len(low):
        upper = getattr(required_m, "upper", None)
        u = np.full(len(low), required_max_m) if upper is None else upper(_rows(p, low), reach[low])
        reach[low] = np.clip(clear[low] - u, 0.0, reach[low])
    return reach


def _violations(
    spline: PathSpline,
    geom,
    required_m,
    index,
    required_max_m: float,
    curve: PPoly | None = None,
    seed: _Samples | None = None,
) -> tuple[np.ndarray, float]:
    """Arc lengths (m, Shape (M,)) near which the spline comes closer to the boundary than
    required, or leaves the territory, and how near (m): every point of the curve that does lies
    within that distance of one of them. None (M = 0): the whole curve keeps the demand.

    ``required_m(points (N, 2)) -> (N,)`` is the margin demanded at each point, never more than
    ``required_max_m`` (its ``upper``, as :class:`_Demand`'s, bounds it over discs; see
    :func:`_reach`); ``curve`` the spline's power form (``_tables``) to evaluate r(u) with;
    ``seed`` samples at arc lengths ``at`` including both ends (the pre-check's, or
    :func:`_uniform_samples`). The verdict holds for the whole curve, not only the samples: the
    distance to the boundary is 1-Lipschitz and a point at arc length t from a sample is within t
    of it, so a sample with clearance c (a lower bound suffices) keeps the demand over arc
    length c − U either side of it, U an upper bound of the demand within c − q of it (q its
    own; :func:`_reach`). A stretch between neighbours that their reaches do not cover is
    measured exactly at its ends (a bound may be too weak), then halved until covered, until a
    sample in it violates (flagged) or down to :data:`FINE_STEP_M` (its middle
    flagged).
    """
    seed = _uniform_samples(spline, geom, index, curve) if seed is None else seed
    s, clear, exact = seed.at, seed.clear.copy(), seed.exact.copy()
    w = s[1:] - s[:-1]
    # (measuring a bound exactly only raises it: the demand is needed at fewer points after)
    q = _demand_where_needed(seed.demand, clear, seed.p, required_m, required_max_m, required_max_m)
    # (a reach past the neighbours is of no use: the longer adjacent stretch caps it)
    needed = np.empty(len(s))
    needed[:-1], needed[-1] = w, 0.0
    needed[1:] = np.maximum(needed[1:], w)
    reach = _reach(required_m, seed.p, clear, q, required_max_m, needed)  # 0 where clear < q
    for _ in range(2):  # the second pass after measuring the uncovered stretches' ends
        bad = exact & (clear < q - 1e-9)
        settled = bad[:-1] | bad[1:]
        gaps = np.flatnonzero(~settled & (reach[:-1] + reach[1:] < w - COVER_TOL_M))
        ends = np.zeros(len(s), bool)
        ends[gaps], ends[gaps + 1] = True, True
        loose = np.flatnonzero(ends & ~exact)
        if len(loose) == 0:
            break
        p_loose = _rows(seed.p, loose)
        clear[loose], exact[loose] = exact_boundary_distance(index, p_loose), True
        again = (p_loose, clear[loose], q[loose], required_max_m, needed[loose])
        reach[loose] = _reach(required_m, *again)
    tol = float(np.max(w[settled], initial=0.0))
    ends = (s[gaps], s[gaps + 1], clear[gaps], clear[gaps + 1], reach[gaps], reach[gaps + 1])
    flagged, tol_halved = _halved(spline, ends, geom, required_m, index, required_max_m, curve)
    return np.sort(_joined(s[bad], flagged)), max(tol, tol_halved)


def _joined(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a`` then ``b`` (np.r_'s result at a fraction of its cost per call)."""
    return np.concatenate((a, b))


def _halved(
    spline: PathSpline,
    ends: tuple,
    geom,
    required_m,
    index,
    required_max_m: float,
    curve: PPoly | None,
) -> tuple[np.ndarray, float]:
    """The uncovered stretches of :func:`_violations` halved until each is covered or flagged.

    ``ends``: per stretch (Shape (K,) each) the arc lengths of its ends (m), their clearance and
    reach (m), both ends inside. A midpoint within an end's clearance of that end is inside as it
    is; GEOS tests the others. A stretch down to :data:`FINE_STEP_M` is flagged unless its
    midpoint alone certifies it. Returns the flagged arc lengths (Shape (M,), m) and the distance
    (m) within which they locate every violating point of these stretches.
    """
    sa, sb, ca, cb, ra, rb = ends
    flagged, tol = [], 0.0
    while len(sa):
        w = sb - sa
        mid = 0.5 * (sa + sb)
        pm = _position(spline, mid, curve)
        cm = exact_boundary_distance(index, pm)
        inside = _inside(geom, pm, (ca > mid - sa) | (cb > sb - mid))
        # a stretch this short is judged by its midpoint alone (every point of it within w / 2),
        # so the midpoint's own demand is asked wherever it can matter
        last = w <= FINE_STEP_M
        below = required_max_m + np.where(last, 0.5 * w, 0.0)
        qm = _demand_where_needed(
            np.full(len(mid), np.nan), cm, pm, required_m, below, required_max_m
        )
        half = 0.5 * w - COVER_TOL_M
        rm = _reach(required_m, pm, cm, qm, required_max_m, 0.5 * w)
        bad = ~inside | (cm < qm - 1e-9) | (last & (rm < 0.5 * w))
        if np.any(bad):
            flagged.append(mid[bad])
            tol = max(tol, 0.5 * float(np.max(w[bad])))
        left = ~bad & ~last & (ra + rm < half)
        right = ~bad & ~last & (rm + rb < half)
        sa, sb = _joined(sa[left], mid[right]), _joined(mid[left], sb[right])
        ca, cb = _joined(ca[left], cm[right]), _joined(cm[left], cb[right])
        ra, rb = _joined(ra[left], rm[right]), _joined(rm[left], rb[right])
    return (np.concatenate(flagged) if flagged else np.zeros(0)), tol


def fit_spline(
    points: np.ndarray,
    territory_geometry,
    margin_m: float,
    clearance_m: np.ndarray | None = None,
    *,
    degree: int = 5,
    max_refits: int = 8,
) -> PathSpline:
    """A C² (quintic: C⁴) smoothing spline through a route that keeps a margin to the boundary.

    Args:
        points: the route, start to goal, Shape (K, 2), m.
        territory_geometry: shapely (Multi)Polygon where the mass centre may be.
        margin_m: distance (m) the spline keeps from the territory boundary. Where the route
            itself is closer (its ends may be), the requirement there is 90 % of the route's own
            clearance instead.
        clearance_m: the route's clearance at each point (Shape (K,)); only its shape is checked,
            because the clearance of the resampled data points is measured exactly anyway (a
            chord between two vertices can pass closer to a corner than either vertex).
        degree: 3 (cubic) or 5 (quintic).

    Raises:
        SplineError: bad input, or no fit keeps the margin.
    """
    if degree not in (3, 5):
        raise SplineError(f"spline degree must be 3 or 5, got {degree!r}")
    if not (math.isfinite(margin_m) and margin_m >= 0.0):
        raise SplineError(f"margin_m must be a non-negative length, got {margin_m!r}")
    pts = _clean(points)
    geom = getattr(territory_geometry, "geometry", territory_geometry)
    shapely.prepare(geom)
    index = geometry_boundary_index(geom)
    total = float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
    step = min(FIT_STEP_M, total / (degree + 3))
    if clearance_m is not None and np.shape(clearance_m) != (len(np.asarray(points)),):
        raise SplineError(
            f"clearance_m must have shape ({len(np.asarray(points))},), got {np.shape(clearance_m)}"
        )
    raw, s_raw = resample_polyline(pts, step)
    k = min(degree, len(raw) - 1)
    # the demand is set by the route itself; where the medial axis is sampled coarsely for a
    # narrow passage it zigzags across it, and a pre-smoothed copy of the route (ends pinned)
    # is the data the fit may start from instead
    clear_raw = exact_boundary_distance(index, raw)
    # the pre-smoothed copies are made only when the fit to the route itself fails
    attempts = (raw if sigma is None else _pre_smoothed(raw, sigma) for sigma in (None, 1.0, 3.0))
    closest = math.inf
    for data in attempts:
        clear = clear_raw if data is raw else exact_boundary_distance(index, data)
        if not _all_inside(geom, data, clear):
            continue
        spline, where = _fit_within(
            data, s_raw, clear_raw, clear, geom, index, margin_m, k, max_refits, step
        )
        if spline is not None:
            return spline
        closest = min(closest, where)
    # last resort: interpolate the densely resampled route (inside by construction). Where the
    # route's chords pass a corner closer than its vertices (a slot entered at an angle), the
    # demand read at 0.1 m samples exceeds what the route itself keeps between them; 0.02 m
    # samples see the dip (and an interpolant through them stays within mm of the route)
    for fine_step in (min(step, 0.1), min(step, 0.02)):
        fine, fine_s = resample_polyline(pts, fine_step)
        clear_fine = exact_boundary_distance(index, fine)
        for data in (fine, _pre_smoothed(fine, 2.0)):
            clear = clear_fine if data is fine else exact_boundary_distance(index, data)
            if not _all_inside(geom, data, clear):
                continue
            spline, where = _fit_within(
                data, fine_s, clear_fine, clear, geom, index, margin_m, min(3, k), 1, fine_step, 0.0
            )
            if spline is not None:
                return spline
            closest = min(closest, where)
    raise SplineError(
        f"no smooth path along the route keeps {margin_m:.3f} m from the territory boundary "
        f"(closest at s = {closest:.2f} m); lower the margin or choose another candidate"
    )


def _all_inside(geom, p: np.ndarray, clear: np.ndarray) -> bool:
    """Whether every point of a polyline's vertices ``p`` (Shape (N, 2), their distance to the
    boundary ``clear`` Shape (N,)) is in ``geom``. Neighbours whose clearance balls overlap are
    on the same side (the union of the balls is connected and meets no boundary), so GEOS tests
    only the first point of each run of overlapping ones (one point along a route inside)."""
    links = clear[:-1] + clear[1:] > _norm(p[1:] - p[:-1])
    heads = np.flatnonzero(np.concatenate(([True], ~links)))
    return bool(np.all(shapely.intersects_xy(geom, p[heads, 0], p[heads, 1])))


def _pre_smoothed(data: np.ndarray, sigma_samples: float) -> np.ndarray:
    """The route smoothed along its samples, first and last point kept. Shape like ``data``."""
    out = np.column_stack(
        [gaussian_filter1d(data[:, i], sigma_samples, mode="nearest") for i in range(2)]
    )
    out[0], out[-1] = data[0], data[-1]
    return out


def _fit_within(
    data: np.ndarray,
    s_data: np.ndarray,
    clear_route: np.ndarray,
    clear: np.ndarray,
    geom,
    index,
    margin_m: float,
    k: int,
    max_refits: int,
    step: float,
    smoothing: float | None = None,
) -> tuple[PathSpline | None, float]:
    """Refit loop: smoothing from the allowance, raised weights and less smoothing where the
    dense samples come closer to the boundary than required.

    Args:
        clear_route: the route's own clearance at each data index (sets the demand).
        clear: the data points' clearance (sets how far the fit may move from them).

    Returns:
        the spline (or None) and the arc length of the first violation of the last try.
    """
    required_data = np.minimum(margin_m, 0.9 * clear_route)
    frac_data = s_data / s_data[-1]
    required = _Demand(data, required_data)
    allowance = np.maximum(clear - required_data, 0.0)
    # the spline may use the allowance to round corners, but should not wander across wide
    # corridors away from the max-clearance axis: a cap on the per-point scale
    weights = 1.0 / np.clip(allowance / 3.0, 1e-4, MAX_SIGMA_M)
    weights[[0, -1]] *= 1e4  # the spline starts and ends at the poses
    weights = _raised(weights, _tight_corners(data, allowance))
    smoothing = float(len(data)) if smoothing is None else smoothing
    where = math.inf
    for _ in range(max_refits):
        try:
            if smoothing > 0.0:
                tck = penalised_fit(data, frac_data, weights, k, smoothing)
            else:  # interpolation: FITPACK's knots at the data, one solve
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # a warning is judged by the checks below
                    tck, _ = splprep([data[:, 0], data[:, 1]], u=frac_data, w=weights, k=k, s=0.0)
            # the power form first: it evaluates the pre-check's samples at a third of de Boor's
            # cost, which outweighs the table a rejected fit pays (rare since _tight_corners)
            spline, power, table = _make_path_spline(tck)
            if not spline.length_m <= 2.0 * s_data[-1]:
                raise SplineError("fit oscillates")
            check = (geom, index, required, margin_m)
            seen, samples = _seen_violations(
                tck, data, frac_data, clear, 2.0 * s_data[-1], check, power
            )
        except (ValueError, SplineError):
            smoothing *= 0.25
            continue
        if seen is not None:  # rejected by the pre-check's samples alone
            bad_frac = seen
            where = float(seen[0] * s_data[-1])
        else:
            # the pre-check's samples, placed by arc length, are the dense check's first level
            at = np.clip(_hermite(table[0], table[1], table[2])(samples.at), 0.0, spline.length_m)
            seed = replace(samples, at=at)
            bad_s, _ = _violations(spline, geom, required, index, margin_m, power, seed)
            if len(bad_s) == 0:
                return spline, math.inf
            where = float(bad_s[0])
            bad_frac = bad_s / spline.length_m
        # raise the weights of the data points near the violations and smooth less
        window = REFIT_WINDOW_POINTS * step / s_data[-1]
        weights = _raised(
            weights, np.abs(frac_data[:, None] - bad_frac[None, :]).min(axis=1) < window
        )
        smoothing *= 0.5
    return None, where


class _Demand:
    """The clearance (m) demanded at points near the data (Shape (K, 2), each demanding
    ``required_data``, Shape (K,)): at a point, the smallest of its five nearest data points'
    demands, by position, not by arc-length fraction, which shifts as the fit cuts corners. Its
    KD-tree is built when first asked (a wide corridor's fit may never)."""

    def __init__(self, data: np.ndarray, required_data: np.ndarray) -> None:
        self._data, self._required = data, required_data
        self._tree: cKDTree | None = None

    def _kd(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self._data)
        return self._tree

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """The demand at points ``p`` (Shape (N, 2)), m, Shape (N,)."""
        if len(p) == 0:
            return np.zeros(0)
        _, idx = self._kd().query(p, k=min(5, len(self._data)))
        return self._required[np.asarray(idx).reshape(len(p), -1)].min(axis=1)

    def upper(self, p: np.ndarray, radius_m: np.ndarray) -> np.ndarray:
        """An upper bound (m, Shape (N,)) of the demand over the disc of radius ``radius_m``
        (m, Shape (N,)) about each point ``p`` (Shape (N, 2)). With d_k the distance to the
        k-th nearest data point (k = 5, 1-Lipschitz), a point x of the disc has its k nearest
        within d_k(x) <= d_k(p) + r of x, so among the data points C within d_k(p) + 2 r of p;
        the smallest demand of any k of C is at most the k-th largest demand in C: the bound,
        p's own demand as r -> 0."""
        tree, k = self._kd(), min(5, len(self._data))
        d, _ = tree.query(p, k=k)
        dk = np.asarray(d).reshape(len(p), -1)[:, -1]
        # (the pad keeps p's own k nearest in whatever the rounding: every list has k or more)
        near = tree.query_ball_point(p, (dk + 2.0 * radius_m) * (1.0 + 1e-9), return_sorted=False)
        sizes = np.fromiter(map(len, near), int, len(near))
        flat = np.fromiter(itertools.chain.from_iterable(near), int, int(sizes.sum()))
        group = np.repeat(np.arange(len(p)), sizes)
        value = self._required[flat]
        order = np.lexsort((-value, group))  # by point, each one's demands descending
        return value[order][np.cumsum(sizes) - sizes + k - 1]


def _tight_corners(data: np.ndarray, allowance: np.ndarray) -> np.ndarray:
    """The data points (Shape (N, 2), uniformly spaced along the route) within
    :data:`REFIT_WINDOW_POINTS` of a tight corner (``CORNER_TURN_DEG``, ``CORNER_ALLOWANCE_M``;
    ``allowance`` Shape (N,), m). Shape (N,) bool."""
    near = np.zeros(len(data), bool)
    small = np.flatnonzero(allowance[2:-2] < CORNER_ALLOWANCE_M) + 2  # the turn asked there only
    if len(small) == 0:
        return near
    mid = _rows(data, small)
    a, b = mid - _rows(data, small - 2), _rows(data, small + 2) - mid
    dot = a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]
    cos = dot / np.maximum(_norm(a) * _norm(b), 1e-300)
    at = small[cos < math.cos(math.radians(CORNER_TURN_DEG))]
    if len(at) == 0:
        return near
    near[at] = True
    # (the full convolution's centred part: mode "same" returns max(N, window) values)
    window = np.convolve(near, np.ones(2 * REFIT_WINDOW_POINTS + 1))
    return window[REFIT_WINDOW_POINTS : REFIT_WINDOW_POINTS + len(near)] > 0.5


def _raised(weights: np.ndarray, where: np.ndarray) -> np.ndarray:
    """``weights`` (Shape (N,)) times :data:`REFIT_WEIGHT_GAIN` ``where`` (Shape (N,) bool)."""
    return np.where(where, weights * REFIT_WEIGHT_GAIN, weights)


def _seen_violations(
    tck: tuple,
    data: np.ndarray,
    u_data: np.ndarray,
    clear: np.ndarray,
    max_length_m: float,
    check: tuple,
    curve: BSpline | PPoly | None = None,
) -> tuple[np.ndarray | None, _Samples]:
    """Parameters u of a fit's points that already violate the margin, among r(u) at the data
    parameters and between them (``_seed_parameters``; Shape (M,), M >= 1), or None when none
    does; and these points as :class:`_Samples` (at: u; meaningful when none violates: all
    inside then), the dense check's first level.

    ``check`` is (geometry, boundary index, demand function, largest demand) as in
    :func:`_violations`; ``clear`` the data points' clearance (Shape like ``u_data``); ``curve``
    r(u) when the caller has built it (``_curve(tck)`` or its power form, ``_tables``).

    A rejection needs no arc-length table (``curve`` None: r(u) built here; the fit passes the
    table's power form, built first since it is 3x cheaper to evaluate): a point of the curve
    closer to the boundary than required, or outside, is a violation of the whole curve whatever
    its other points do; None proves nothing (the dense check decides). A fit whose
    polygon through these points (a lower bound of its length) is over ``max_length_m``
    oscillates: ``SplineError``, as the length test after the table would say.
    """
    geom, index, required_m, required_max_m = check
    u, near = _seed_parameters(data, u_data, clear, required_max_m)
    p = (_curve(tck) if curve is None else curve)(u)
    if not _norm(p[1:] - p[:-1]).sum() <= max_length_m:
        # an ill-conditioned fit (tiny smoothing, huge weights) can oscillate wildly
        raise SplineError("fit oscillates")
    # a point within a data point's clearance c of it, at distance g, is inside (the data points
    # are) with clearance >= c - g (the better of its interval's two ends): measured only where
    # that bound is below the demand
    after = np.minimum(near + 1, len(u_data) - 1)
    bound = np.maximum(
        clear[near] - _norm(p - _rows(data, near)), clear[after] - _norm(p - _rows(data, after))
    )
    # (bound <= 0 proves nothing, not even inside: looked at when the demand is 0 too)
    look = np.flatnonzero((bound < required_max_m) | (bound <= 0.0))
    q = _rows(p, look)
    dist = exact_boundary_distance(index, q)
    inside, req = _guarded(geom, q, dist, bound[look] > 0.0, required_m, required_max_m)
    bad = ~inside | (dist < req - 1e-9)
    exact = np.zeros(len(u), bool)
    exact[look] = True
    bound[look] = dist
    demand = np.full(len(u), np.nan)
    demand[look] = np.where(np.isfinite(req), req, np.nan)
    return (u[look[bad]] if np.any(bad) else None), _Samples(u, p, bound, exact, demand)


def _seed_parameters(
    data: np.ndarray, u_data: np.ndarray, clear: np.ndarray, required_max_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The pre-check's sample parameters: every data parameter ``u_data`` (Shape (K,)) and,
    in each interval, equally spaced ones as :data:`SEED_COVER` asks from the data points'
    (Shape (K, 2)) clearance ``clear`` (Shape (K,), m) over ``required_max_m`` (m; where the
    demand is the route's own 90 %, 10 % of the clearance). Returns the parameters, ascending,
    Shape (M,), and the data interval of each (the last one's: K − 1), Shape (M,) int."""
    slack = np.maximum(clear - required_max_m, 0.1 * clear)
    h = _norm(data[1:] - data[:-1])
    want = np.ceil(h / np.maximum(2.0 * SEED_COVER * np.minimum(slack[:-1], slack[1:]), 1e-300))
    per = np.clip(want, SEED_MIN_PER, SEED_MAX_PER).astype(np.int64)
    # sample k of interval i (the first of which is sample k0) at u_i + (k - k0) du_i / per_i
    step = (u_data[1:] - u_data[:-1]) / per
    first = np.cumsum(per) - per
    m = int(first[-1] + per[-1])
    u = np.empty(m + 1)
    u[:-1] = np.repeat(u_data[:-1] - first * step, per) + np.arange(m) * np.repeat(step, per)
    u[first], u[-1] = u_data[:-1], u_data[-1]  # the data parameters exactly
    near = np.empty(m + 1, np.int64)
    near[:-1], near[-1] = np.repeat(np.arange(len(per)), per), len(per)
    return u, near


def _rows(a: np.ndarray, i: np.ndarray) -> np.ndarray:
    """Rows ``i`` (int, Shape (M,)) of ``a`` (Shape (N, 2)): ``a[i]``, by ``np.take`` at a
    fifth of the cost of numpy's fancy indexing of a 2-D array (~15 µs per 1000 rows)."""
    return np.take(a, i, axis=0)


def _norm(v: np.ndarray) -> np.ndarray:
    """Lengths of the rows of ``v`` (Shape (N, 2)), Shape (N,): sqrt(x² + y²), a third of
    ``np.hypot``'s cost (whose care against overflow lengths in metres never need)."""
    x, y = v[:, 0], v[:, 1]
    return np.sqrt(x * x + y * y)


def make_path_spline(tck: tuple) -> PathSpline:
    """The arc-length parameterised path of a FITPACK parametric spline ``tck`` (no margin check).

    Raises:
        SplineError: the spline is not finite or has a cusp.
    """
    return _make_path_spline(tck)[0]
