"""Time-optimal speed profile along a path under the vehicle's limits (TOPP-RA's method).

With u = s̈ and x = ṡ², eq. (1) is linear in the path acceleration: per arc length s the wheel
forces are ``w = a(s) u + b(s) x + c(s)`` where (all via ``dynamics.model.inverse_dynamics_rows``)

- a = ID(S', q3'; q̇3 = 0, gravity off)      (the part proportional to s̈),
- b = ID(S'', q3''; q̇3 = q3', gravity off)  (the part proportional to ṡ², centripetal and q̇3²),
- c = ID(0; q̇3 = 0, gravity on)             (the static load).

``dynamics.limits.force_limits`` gives ``F w <= g``, so every limit becomes a row of
``(F a) u + (F b) x <= g − F c``; the wheel rim-speed limit bounds x from above. The solver in
``planner.speed.reachability`` computes backward controllable sets and then a greedy forward pass.

The trajectory is *defined* by the discretisation (u constant per segment, x linear in s), and the
result is checked on dense samples inside every segment against the limits (toppra's spline
output can violate limits between grid points, toppra#150; ours is admissible at every instant of
the resampled trajectory). The LP starts from the grid-only rows (each segment's two ends); a
sample's own row joins its segment's LP only when the check flags it (cutting planes), and a
row flagged again is tightened, until every sample passes. Between samples a slack may dip
below them: a sample keeps a share of the second difference around it, a quarter where the
slack is smooth (its dip is at most an eighth), a half next to a kink (where a yaw blend meets
the middle law, ``Heading.seams``, or at a knot of a spline below degree 5,
``PathSpline.kinks``: q3'' or S'' is only continuous there, and a V whose tip lies midway
between samples dips by half the second difference beside it), all of it in a segment's end
interval.

Per-grid-point tightening factors τ ∈ (0, 1] shrink the admissible region around the static load:
``(F a) u + (F b) x <= τ (g − F c)`` and ``x <= τ x_max``. A uniform τ is exactly a uniform
slow-down by √τ (time × 1/√τ); a local τ slows the path only where it is applied. τ may also
leave the bounds on x alone (``tighten_speed=False``): force margins without slowing cruises.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np
from numba import njit

from dynamics.jit import INLINED, INNER, KERNEL
from dynamics.limits import ForceLimits, force_limits, wheel_rim_speed_coefficients
from dynamics.model import inverse_dynamics_rows
from dynamics.reference import Reference
from dynamics.vehicle import Vehicle
from planner.kernels import larger, smaller
from planner.path.heading import ArcLengthPath, Heading
from planner.path.path_cache import CachedPath
from planner.path.splines import PathSpline
from planner.speed import reachability
from planner.speed.caps import CAP_LABELS, SpeedZones, grid_caps, segment_caps

#: Fractions of each segment at which the profile is checked between grid points.
DENSE_FRACTIONS = tuple(k / 8 for k in range(1, 8))
_MAX_REFINE = 40
#: Slack (N) every dense sample must keep, covering the variation between neighbouring samples.
DENSE_MARGIN_N = 0.02
#: Relative slack of the squared rim speed on dense samples.
DENSE_SPEED_MARGIN = 1e-4
#: Largest spacing of the dense check samples (m).
DENSE_SPACING_M = 0.02
#: Share of the largest second difference of a force slack around a dense sample that the
#: sample keeps beyond DENSE_MARGIN_N: where the slack is smooth, next to a kink of it inside a
#: segment, and next to one in a segment's first or last interval (``reachability.dense_check``
#: says why).
BEND_SHARE_SMOOTH, BEND_SHARE_KINK, BEND_SHARE_KINK_AT_END = 0.25, 0.5, 1.0
#: Slack (N) kept on every force limit so that float rounding never lands outside it.
SOLVER_MARGIN_N = 2.0 * DENSE_MARGIN_N


class ProfileInfeasibleError(ValueError):
    """No admissible motion exists: even a crawl violates a limit (e.g. F_safe above the load).

    Attributes:
        s_m: arc length where the first infeasibility was found (m).
        reason: a sentence saying which limit and where.
    """

    def __init__(self, reason: str, s_m: float) -> None:
        super().__init__(reason)
        self.reason = reason
        self.s_m = s_m


@dataclass(frozen=True)
class Coefficients:
    """The linear form of the wheel forces at arc lengths s.

    Attributes:
        s: arc length (m), Shape (N,).
        a, b, c: wheel forces per unit s̈ (N·s²/m), per unit ṡ² (N·s²/m²), and static (N),
            Shape (N, 6) each, columns (F_f,A, F_f,B, F_f,C, F_z,A, F_z,B, F_z,C).
        rim: wheel rim speed per unit ṡ, Shape (N, 3).
        q3, dq3, ddq3: yaw (rad) and its first two derivatives in s, Shape (N,) each.
    """

    s: np.ndarray
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    rim: np.ndarray
    q3: np.ndarray
    dq3: np.ndarray
    ddq3: np.ndarray


def force_coefficients(
    path: ArcLengthPath, heading: Heading, vehicle: Vehicle, s: np.ndarray
) -> Coefficients:
    """Eq. (1) split into its s̈, ṡ² and static parts along the path (see the module docstring)."""
    s = np.asarray(s, float).reshape(-1)
    d1 = path.derivative(s, 1)
    d2 = path.derivative(s, 2)
    q, dq, ddq = heading.evaluate(path, s)
    a, b = _motion_parts(vehicle, q, dq, ddq, d1, d2)
    c = inverse_dynamics_rows(vehicle, q, 0.0, np.zeros((s.size, 3)), gravity=True)
    rim = wheel_rim_speed_coefficients(vehicle, q, d1, dq)
    return Coefficients(
        s=s,
        a=a,
        b=b,
        c=c,
        rim=rim,
        q3=q,
        dq3=dq,
        ddq3=ddq,
    )


@njit(**KERNEL)
def _limit_rows_kernel(w, F, out):
    for i in range(w.shape[0]):
        for r in range(F.shape[0]):
            acc = 0.0
            for j in range(F.shape[1]):
                acc += w[i, j] * F[r, j]
            out[i, r] = acc


def limit_rows(w: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``w @ F.T`` for wheel-force rows w (Shape (N, 6)) and limits F (Shape (m, 6)): (N, m).

    Compiled, because at these sizes a multithreaded BLAS spends more time waking its threads
    (and fighting the simulation's) than multiplying.
    """
    w = np.ascontiguousarray(w, dtype=float)
    out = np.empty((w.shape[0], F.shape[0]))
    _limit_rows_kernel(w, np.ascontiguousarray(F, dtype=float), out)
    return out


@dataclass(frozen=True)
class Profile:
    """A speed profile along a path: u constant per segment, x = ṡ² linear in s within it.

    Attributes:
        s: grid arc lengths (m), Shape (N + 1,).
        x: ṡ² at the grid points (m²/s²), Shape (N + 1,).
        sdot: ṡ = path speed of the mass centre (m/s), Shape (N + 1,).
        u: s̈ per segment (m/s²), Shape (N,).
        t: time at the grid points (s), Shape (N + 1,).
        duration_s: traversal time (s).
        tightening: the factors τ used per grid point, Shape (N + 1,).
        dense_min_margin_n: smallest slack (N) of any force limit over the dense check samples.
        refinements: how many times a row had to be tightened for between-grid violations.
        path, heading, vehicle: what the profile was computed for.
        zones: the site speed zones it was computed under (``None`` = none).
        bound_by: ``binding``'s runs, or a function computing them on first use (the
            grid-only profiles of the yaw search and of the path bending are ranked by their
            time alone; their runs were a tenth of the speed stage).
        shaping_s: width (s) of the moving average the motion is shaped by (``shaped``); 0 for
            the profile's own motion. The grid arrays (s, x, sdot, u, t) are always the
            unshaped profile's; ``duration_s``, ``states_at`` and ``to_reference`` are the
            shaped motion's, the one that is verified and driven.
        limit_of: computes the speed limit curve's x (``limit_sdot``), Shape (N + 1,).
    """

    s: np.ndarray
    x: np.ndarray
    sdot: np.ndarray
    u: np.ndarray
    t: np.ndarray
    duration_s: float
    tightening: np.ndarray
    dense_min_margin_n: float
    refinements: int
    path: ArcLengthPath
    heading: Heading
    vehicle: Vehicle
    zones: SpeedZones | None = None
    bound_by: tuple[tuple[float, float, str], ...] | Callable[[], tuple] = field(
        default=(), repr=False, compare=False
    )
    shaping_s: float = 0.0
    limit_of: Callable[[], np.ndarray] | None = field(default=None, repr=False, compare=False)

    @property
    def limit_sdot(self) -> np.ndarray:
        """The speed limit curve: the largest ṡ any u admits at each grid point (m/s), Shape
        (N + 1,), untightened. Computed on first use (a plot draws it; nothing else reads it)."""
        return np.sqrt(self.limit_of())

    @property
    def binding(self) -> tuple[tuple[float, float, str], ...]:
        """Which limit bounds each part: ``(s_from m, s_to m, label)`` runs, labels a force
        row's name (e.g. ``traction+:B``), ``wheel_speed``, ``max_accel``, ``max_decel``, one of
        ``planner.speed.caps.CAP_LABELS``, or ``free``."""
        runs = self.bound_by
        if callable(runs):
            runs = runs()
            # Kept once computed (the runs are a pure function of the profile).
            object.__setattr__(self, "bound_by", runs)
        return runs

    @property
    def length_m(self) -> float:
        """Path length (m)."""
        return float(self.s[-1])

    def shaped(self, shaping_s: float) -> Profile:
        """This profile's motion averaged over the last ``shaping_s`` seconds at every instant.

        s_shaped(t) = (1/T) ∫ s(τ) dτ over [t − T, t] (s = 0 before the start, the length after
        the end), so ṡ and s̈ are the same averages of the profile's: where the profile's path
        acceleration steps (a switch between limits), the shaped one ramps over T (jerk at most
        the step / T). Why: the adaptive controller answers a step of its reference
        acceleration by overshooting it for a few cycles (RFPT's fixed-point step; 1.2 m/s²
        beyond a −2.4 → −4.4 m/s² step measured on a narrow-aisle route), which is what tipped
        the vehicle or made its wheels slip at switches where a limit binds. The shaped motion
        arrives T later. It need not keep every limit (an average of admissible states
        need not be one), so it is what the closed-loop verification runs and what is driven;
        the unshaped profile's time stays the lower bound.
        """
        if not (math.isfinite(shaping_s) and shaping_s >= 0.0):
            raise ValueError(f"shaping_s must be finite and >= 0, got {shaping_s!r}")
        end = float(self.t[-1])
        return replace(self, shaping_s=float(shaping_s), duration_s=end + float(shaping_s))

    def states_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact (s m, ṡ m/s, s̈ m/s²) at times t (s), Shape (K,) each; clipped to [0, duration]
        (of the shaped motion when ``shaping_s`` > 0)."""
        t = np.clip(np.asarray(t, float).reshape(-1), 0.0, self.duration_s)
        if self.shaping_s <= 0.0:
            return self._own_states(t)
        # ∫ (s_i + v_i τ + u τ²/2) dτ per segment, Horner's form; the averages over each
        # window in one compiled pass (the references of a verification evaluate it at every
        # control cycle: a tenth of the verification's CPU in numpy).
        dt = np.diff(self.t)
        s0, v0 = self.s[:-1], self.sdot[:-1]
        cum = np.concatenate([[0.0], np.cumsum(dt * (s0 + dt * (0.5 * v0 + dt * self.u / 6.0)))])
        out = np.empty((3, t.size))
        _shaped_states_kernel(
            self.t, self.s, self.sdot, self.u, cum, self.length_m, self.shaping_s, t, out
        )
        return out[0], out[1], out[2]

    def _own_states(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """The unshaped motion at times t (s), clipped to [0, its end]: (s, ṡ, s̈), Shape (K,)
        each."""
        end = float(self.t[-1])
        tc = np.clip(t, 0.0, end)
        i = np.clip(np.searchsorted(self.t, tc, side="right") - 1, 0, self.u.size - 1)
        tau = tc - self.t[i]
        u = self.u[i]
        sdot = np.maximum(self.sdot[i] + u * tau, 0.0)
        s = np.minimum(self.s[i] + self.sdot[i] * tau + 0.5 * u * tau * tau, self.s[i + 1])
        return np.clip(s, 0.0, self.length_m), sdot, u

    def speed_at(self, s: np.ndarray) -> np.ndarray:
        """ṡ (m/s) at arc lengths s, from x linear in s within each segment. Shape (K,)."""
        return np.sqrt(np.maximum(np.interp(np.asarray(s, float), self.s, self.x), 0.0))

    def to_reference(
        self,
        dt_s: float = 1e-3,
        hold_s: float = 0.0,
        table_ds_m: float | None = None,
        from_row: int = 0,
        until_row: int | None = None,
    ) -> Reference:
        """The nominal motion sampled at the control period, resting ``hold_s`` at the goal.

        Args:
            table_ds_m: when given, the path's geometry and yaw law are evaluated once on a
                uniform arc-length table of this spacing (m) and interpolated linearly (error
                ~ table_ds_m² κ / 8 in position); much faster for repeated references of one path.
            from_row, until_row: only the rows (control cycles) from ``from_row`` up to
                ``until_row`` (``None`` = the last), each the same as in the whole reference,
                for a run started or ended there.

        Returns:
            ``dynamics.reference.Reference`` with pose (x, y, q3), velocity and acceleration of the
            mass centre and yaw.
        """
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be a finite positive number, got {dt_s!r}")
        if not (math.isfinite(hold_s) and hold_s >= 0.0):
            raise ValueError(f"hold_s must be finite and >= 0, got {hold_s!r}")
        n = int(math.ceil((self.duration_s + hold_s) / dt_s)) + 1
        end = n if until_row is None else min(int(until_row) + 1, n)
        if not 0 <= from_row <= end - 2:
            raise ValueError(f"from_row must lie in [0, {end - 2}], got {from_row!r}")
        t = np.arange(int(from_row), end) * dt_s
        s, sdot, sddot = self.states_at(t)
        moving = t <= self.duration_s
        sdot = np.where(moving, sdot, 0.0)
        sddot = np.where(moving & (t < self.duration_s), sddot, 0.0)
        if table_ds_m is None:
            return _reference_from_states(self.path, self.heading, dt_s, s, sdot, sddot)
        table = grid(self.length_m, table_ds_m)
        path = self.path if isinstance(self.path, CachedPath) else CachedPath(self.path)
        # One table per (path, yaw law, spacing): every trial profile of a path shares it.
        geo = path.memo(
            ("geometry-table", table.size),
            (self.heading,),
            lambda: _geometry_table(path, self.heading, table),
        )
        # The table is uniform: the cell of each s is arithmetic, and the nine columns are
        # interpolated and assembled in one compiled pass (``_assemble_reference`` per sample).
        pose, vel, acc = (np.empty((s.size, 3)) for _ in range(3))
        _table_reference_kernel(
            s, sdot, sddot, self.length_m / (table.size - 1), geo, pose, vel, acc
        )
        return Reference(dt_s=dt_s, pose=pose, velocity=vel, accel=acc)

    def forces_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nominal (drive (K, 3), vertical (K, 3)) in N at arc lengths s along this profile."""
        s = np.clip(np.asarray(s, float).reshape(-1), 0.0, self.length_m)
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, self.u.size - 1)
        x = np.maximum(self.x[i] + 2.0 * self.u[i] * (s - self.s[i]), 0.0)
        coef = force_coefficients(self.path, self.heading, self.vehicle, s)
        w = coef.a * self.u[i, None] + coef.b * x[:, None] + coef.c
        return w[:, :3], w[:, 3:]


@njit(**INLINED)
def _count_not_above(pt, t):
    """``np.searchsorted(pt, t, side="right")`` for an ascending ``pt``: how many entries are
    <= t (all of them for a NaN t). A bisection of its own: numba's ``searchsorted`` compiles a
    generic search with complex-aware comparisons, ~0.4 s of a fresh install's first plan."""
    lo = 0
    hi = pt.size
    while lo < hi:
        mid = (lo + hi) >> 1
        if t < pt[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@njit(**INNER)
def _own_state(pt, ps, psdot, pu, cum, length, t):
    """The unshaped motion at time t (s): (s m, ṡ m/s, ∫ s dτ from 0 m s); at rest at s = 0
    before 0, at the goal after the end (``Profile`` arrays pt, ps, psdot, pu; ``cum``: the
    integral at the grid times)."""
    end = pt[-1]
    tc = smaller(larger(t, 0.0), end)
    i = smaller(larger(_count_not_above(pt, tc) - 1, 0), pu.size - 1)
    tau = tc - pt[i]
    u = pu[i]
    sdot = larger(psdot[i] + u * tau, 0.0)
    s = smaller(ps[i] + psdot[i] * tau + 0.5 * u * tau * tau, ps[i + 1])
    s = smaller(larger(s, 0.0), length)
    integral = cum[i] + tau * (ps[i] + tau * (0.5 * psdot[i] + tau * (u / 6.0)))
    integral += larger(t - end, 0.0) * length
    if t <= 0.0:
        integral = 0.0
    if t <= 0.0 or t > end:
        sdot = 0.0
    return s, sdot, integral


@njit(**KERNEL)
def _shaped_states_kernel(pt, ps, psdot, pu, cum, length, width, t, out):
    """``Profile.states_at`` of a shaped profile (moving average of ``width`` s) at times t
    (already clipped to its duration), Shape (K,): writes (s, ṡ, s̈) into out, Shape (3, K)."""
    for k in range(t.size):
        s1, v1, i1 = _own_state(pt, ps, psdot, pu, cum, length, t[k])
        s0, v0, i0 = _own_state(pt, ps, psdot, pu, cum, length, t[k] - width)
        out[0, k] = smaller(larger((i1 - i0) / width, 0.0), length)
        out[1, k] = larger((s1 - s0) / width, 0.0)
        out[2, k] = (v1 - v0) / width


def _geometry_table(path, heading, s) -> np.ndarray:
    """Columns x, y, x', y', x'', y'', q3, q3', q3'' at arc lengths s. Shape (N, 9).

    Evaluated once, not kept among the path's memoised grids (``_EvaluatedOnce``): a 5 mm
    table of a 1.4 km route is 280 000 points, whose differentials (27 MB) the path kept for
    its life, hashing each array to look it up.
    """
    once = _EvaluatedOnce(path, s) if isinstance(path, CachedPath) else path
    q, dq, ddq = heading.evaluate(once, s)
    return np.column_stack(
        [once.position(s), once.derivative(s, 1), once.derivative(s, 2), q, dq, ddq]
    )


@njit(**KERNEL)
def _table_reference_kernel(s, sdot, sddot, step, geo, pose, vel, acc):
    """Reference rows at arc lengths s (K,) from a uniform geometry table (``_geometry_table``
    columns, spacing ``step`` m): linear interpolation, then the products of
    ``_assemble_reference``. Writes pose, vel, acc, Shape (K, 3) each."""
    last = geo.shape[0] - 2
    cols = np.empty(9)
    for k in range(s.shape[0]):
        pos = s[k] / step
        i = smaller(larger(int(pos), 0), last)
        w = smaller(larger(pos - i, 0.0), 1.0)
        for j in range(9):
            lo = geo[i, j]
            cols[j] = lo + w * (geo[i + 1, j] - lo)
        v = sdot[k]
        a = sddot[k]
        v2 = v * v
        pose[k, 0] = cols[0]
        pose[k, 1] = cols[1]
        pose[k, 2] = cols[6]
        vel[k, 0] = cols[2] * v
        vel[k, 1] = cols[3] * v
        vel[k, 2] = cols[7] * v
        acc[k, 0] = cols[4] * v2 + cols[2] * a
        acc[k, 1] = cols[5] * v2 + cols[3] * a
        acc[k, 2] = cols[8] * v * v + cols[7] * a


def _assemble_reference(dt_s, geo, sdot, sddot) -> Reference:
    pos, d1, d2 = geo[:, 0:2], geo[:, 2:4], geo[:, 4:6]
    q, dq, ddq = geo[:, 6], geo[:, 7], geo[:, 8]
    pose = np.column_stack([pos, q])
    vel = np.column_stack([d1 * sdot[:, None], dq * sdot])
    acc = np.column_stack(
        [d2 * (sdot * sdot)[:, None] + d1 * sddot[:, None], ddq * sdot * sdot + dq * sddot]
    )
    return Reference(dt_s=dt_s, pose=pose, velocity=vel, accel=acc)


def _reference_from_states(path, heading, dt_s, s, sdot, sddot) -> Reference:
    return _assemble_reference(dt_s, _geometry_table(path, heading, s), sdot, sddot)


def grid(length_m: float, ds_m: float, min_segments: int = 16) -> np.ndarray:
    """Uniform arc-length grid with spacing at most ``ds_m`` (m). Shape (N + 1,)."""
    if not (math.isfinite(length_m) and length_m > 0.0):
        raise ValueError(f"path length must be a finite positive number, got {length_m!r}")
    if not (math.isfinite(ds_m) and ds_m > 0.0):
        raise ValueError(f"grid spacing ds_m must be a finite positive number, got {ds_m!r}")
    n = max(int(math.ceil(length_m / ds_m)), min_segments)
    return np.linspace(0.0, length_m, n + 1)


#: Where a ranking grid (``ranking_grid``) may be coarse: |curvature| below this (1/m) at
#: every point of the uniform grid, beyond ``RANKING_PAD_M`` of the yaw blends and of any point
#: above it; there it is ``RANKING_COARSENING`` times the fine spacing.
RANKING_FLAT_CURVATURE = 1e-3
RANKING_PAD_M = 3.0
RANKING_COARSENING = 8


def ranking_grid(path: ArcLengthPath, ds_m: float, blend_m: float) -> np.ndarray:
    """An arc-length grid (m, Shape (K,)) to rank paths and yaw laws by their grid-only time:
    the points of the uniform ``grid(L, ds_m)`` where the path bends or its yaw blends
    (``blend_m``, m, at each end) and within ``RANKING_PAD_M`` of either (room to brake and
    accelerate), every ``RANKING_COARSENING``-th of them on the straight stretches between.

    The bends are found at every point of the uniform grid (one vectorised curvature call), so
    a bend shorter than the coarse spacing keeps the points the uniform grid gives it. On a
    straight stretch the limits are the same at every point (up to the curvature's effect:
    below 0.1 % of a traction limit and of the rim-speed bound at these speeds), so the profile
    there is a cruise the coarse points hold as well as the fine ones; a long route is mostly
    such stretches (its yaw search on the uniform grid was a third of a 1.4 km plan's CPU). It
    ranks; the lower bounds and the verified profiles keep their uniform grids.
    """
    fine = grid(path.length_m, ds_m)
    n = fine.size
    busy = (
        (np.abs(path.curvature(fine)) > RANKING_FLAT_CURVATURE)
        | (fine < blend_m)
        | (fine > path.length_m - blend_m)
    )
    # Every fine point within the pad of a busy one.
    lo = np.searchsorted(fine, fine[busy] - RANKING_PAD_M, side="left")
    hi = np.searchsorted(fine, fine[busy] + RANKING_PAD_M, side="right")
    near = np.zeros(n + 1, np.int64)
    np.add.at(near, lo, 1)
    np.add.at(near, hi, -1)
    take = np.cumsum(near[:-1]) > 0
    take[::RANKING_COARSENING] = True
    take[-1] = True
    return fine[take]


def _checked_grid(s_grid: np.ndarray, length_m: float) -> np.ndarray:
    """``s_grid`` (m) as a float array, Shape (N + 1,); ``ValueError`` naming it unless it
    increases strictly from 0 to ``length_m`` (m)."""
    s = np.asarray(s_grid, float).reshape(-1)
    if s.size < 2 or s[0] != 0.0 or not np.all(np.diff(s) > 0.0) or not np.isclose(s[-1], length_m):
        raise ValueError(
            f"s_grid must increase strictly from 0 to the path length ({length_m:.3f} m)"
        )
    return s


def time_optimal_profile(
    path: ArcLengthPath,
    heading: Heading,
    vehicle: Vehicle,
    ds_m: float = 0.05,
    tightening: np.ndarray | float | None = None,
    limits: ForceLimits | None = None,
    s_grid: np.ndarray | None = None,
    dense: bool = True,
    zones: SpeedZones | None = None,
    tighten_speed: bool = True,
) -> Profile:
    """The fastest rest-to-rest speed profile along ``path`` with yaw ``heading``.

    Args:
        path: arc-length-parameterised path of the mass centre (``PathSpline`` interface).
        heading: yaw law q3(s).
        vehicle: whose limits apply (``vehicle.f_safe``, ``vehicle.mu``, motor, rim speed).
        ds_m: grid spacing (m), when ``s_grid`` is not given.
        tightening: factors τ ∈ (0, 1] per grid point, Shape (N + 1,), or one scalar.
        limits: force limits to use instead of ``force_limits(vehicle)``.
        s_grid: explicit grid (m), strictly increasing from 0 to the path length, Shape (N + 1,).
        dense: check (and enforce) the limits between grid points. ``False`` gives the grid-only
            solution, admissible at the grid points only: good enough to rank alternatives.
        zones: site speed zones (``planner.speed.caps``); the vehicle's operating limits
            (``vehicle.operating``: speed, path acceleration and deceleration, yaw rate) always
            apply, the speed caps at every instant, dense or not.
        tighten_speed: whether τ also scales the bounds on x (wheel rim speed, speed caps);
            ``False`` tightens the force limits (and the path acceleration caps) only, where
            the margins a closed-loop run needs are.

    Raises:
        ProfileInfeasibleError: when no motion satisfies the limits (the vehicle cannot even crawl).
    """
    path = path if isinstance(path, CachedPath) else CachedPath(path)
    s = grid(path.length_m, ds_m) if s_grid is None else _checked_grid(s_grid, path.length_m)
    n = s.size
    tau = np.ones(n) if tightening is None else np.broadcast_to(np.asarray(tightening, float), (n,))
    tau = np.array(tau, dtype=float)
    if not np.all(np.isfinite(tau) & (tau > 0.0) & (tau <= 1.0)):
        raise ValueError("tightening factors must lie in (0, 1]")
    setup = profile_setup(path, heading, vehicle, s, limits, dense, zones)
    return _solve(setup, tau, tau if tighten_speed else np.ones(n))


def profile_setup(
    path: ArcLengthPath,
    heading: Heading,
    vehicle: Vehicle,
    s: np.ndarray,
    limits: ForceLimits | None = None,
    dense: bool = True,
    zones: SpeedZones | None = None,
    memo: bool = True,
) -> _Setup:
    """The τ-independent part of the profile problem on grid s (m, Shape (N + 1,)), as
    ``time_optimal_profile`` solves it (arguments as there; ``_Setup.bounds`` gives its
    right-hand sides under τ).

    Computed once per (path, grid, yaw law, limits) and kept with the path (``memo``): local
    tightening re-solves the same problem with new τ many times. ``memo=False`` sets it up
    without keeping it, for a one-off read that must not keep the problem alive with the path.
    """
    path = path if isinstance(path, CachedPath) else CachedPath(path)
    s = np.asarray(s, float).reshape(-1)
    if not memo:
        return _setup(path, heading, vehicle, s, limits, dense, zones)
    return path.memo(
        ("profile-setup", s.size, hash(s.tobytes()), dense),
        (heading, vehicle, limits, zones),
        lambda: _setup(path, heading, vehicle, s, limits, dense, zones),
    )


@dataclass(frozen=True)
class _Setup:
    """The τ-independent part of a profile problem (see ``time_optimal_profile``).

    Grid arrays have N + 1 rows, segment arrays N, dense-sample arrays M = N q (q samples per
    segment); m limit rows.

    Attributes:
        path, heading, vehicle: the problem.
        s, delta: grid (N + 1,) and segment lengths (N,), m.
        lim: the force limits.
        A, B: limit rows on the grid, (N + 1, m); slack: bound − F c on the grid, (N + 1, m), N.
        xmax_raw: rim-speed bound on x per grid point before τ and margins, (N + 1,).
        dense: whether dense samples are used; the rest is ``None`` without them.
        frac: sample fractions per segment (q,); seg: segment of each sample (M,);
        s_dense: (M,); bend: the share of the second difference each sample keeps
            (``bend_shares``), (M,); parts: eq. (1)'s parts at the P distinct sample arc
            lengths (segment k's sample q is point k (q − 1) + q),
            ``reachability.limit_row``'s form, (P, 6) each;
        rows: the limits in ``reachability.limit_row``'s form; off: 2 (s_k − s_i) per sample;
        peak2: squared rim coefficient bound per sample, (N, q). A sample's rows are made
            from these when they join the LP (a few per segment), not kept for all M m.
        zones: the speed zones; seg_cap: the least speed cap on x per segment (inf: none) and
            cap_kind: which (index into ``CAP_LABELS``, -1 none), (N,) each; rim_x: the
            rim-speed bound alone per grid point, (N + 1,); untightened: ``bounds`` at τ = 1
            (made for the speed limit curve, then every untightened profile's; never
            written: writable arrays are the kernels' one specialisation).
        mvc: the speed limit curve (x) without tightening, (N + 1,), once ``limit_curve`` has
            computed it.
    """

    path: CachedPath
    heading: Heading
    vehicle: Vehicle
    s: np.ndarray
    delta: np.ndarray
    lim: ForceLimits
    A: np.ndarray
    B: np.ndarray
    slack: np.ndarray
    xmax_raw: np.ndarray
    dense: bool
    frac: np.ndarray | None = None
    seg: np.ndarray | None = None
    s_dense: np.ndarray | None = None
    bend: np.ndarray | None = None
    parts: tuple | None = None
    rows: tuple | None = None
    off: np.ndarray | None = None
    peak2: np.ndarray | None = None
    zones: SpeedZones | None = None
    cap_kind: np.ndarray | None = None
    seg_cap: np.ndarray | None = None
    rim_x: np.ndarray | None = None
    untightened: tuple[np.ndarray, np.ndarray] | None = None
    mvc: np.ndarray | None = field(default=None, repr=False, compare=False)

    def limit_curve(self) -> np.ndarray:
        """The speed limit curve (x, m²/s²) without tightening, Shape (N + 1,): the largest x
        with some admissible u at each grid point. Computed on first use and kept: only a plot
        draws it (``Profile.limit_sdot``), and its kernel was half a second of a fresh
        install's first plan, computed for every problem."""
        if self.mvc is None:
            mvc = np.empty(self.s.size)
            untightened = self.untightened
            if untightened is None:
                untightened = self.bounds(np.ones(self.s.size))
            reachability.maximum_velocity_curve(self.A, self.B, *untightened, mvc)
            object.__setattr__(self, "mvc", mvc)
        return self.mvc

    def bounds(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The grid problem's right-hand sides under tightening factors tau (Shape (N + 1,)):
        the force rows' ``A u + B x <= G`` (G: N, Shape (N + 1, m)) and the bound on x
        (m²/s², Shape (N + 1,)), each with the solver's margin below the exact limit."""
        if self.untightened is not None and np.all(tau == 1.0):
            return self.untightened
        return _tightened_bounds(self.slack, self.xmax_raw, tau)


def _tightened_bounds(
    slack: np.ndarray, xmax_raw: np.ndarray, tau: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``_Setup.bounds`` from its fields (the setup itself needs them at τ = 1)."""
    G = np.maximum(tau[:, None] * slack - SOLVER_MARGIN_N, 0.0)
    return G, tau * xmax_raw * (1.0 - 2.0 * DENSE_SPEED_MARGIN)


def _sparse_rows(lim: ForceLimits) -> tuple[np.ndarray, ...]:
    """The limits as ``reachability.limit_row`` takes them: the nonzero entries of each row of
    F (m, 6) as columns and values (m, K) in ascending column order, their counts (m,), and the
    bound (m,)."""
    F = np.asarray(lim.matrix, float)
    nonzero = F != 0.0
    nnz = nonzero.sum(axis=1)
    # A stable sort of "is zero" puts each row's nonzero columns first, in ascending order.
    cols = np.argsort(~nonzero, axis=1, kind="stable")[:, : max(int(nnz.max()), 1)]
    coefs = np.take_along_axis(F, cols, axis=1)
    return cols.astype(np.int64), coefs, nnz.astype(np.int64), np.asarray(lim.bound, float)


class _EvaluatedOnce:
    """A path's differentials at one array of arc lengths, evaluated once and kept only as long
    as this object (``CachedPath`` would keep the dense samples' for the path's life; nothing
    needs them after the setup). Other arc lengths go to the path.

    Attributes:
        length_m: the path's length (m).
    """

    def __init__(self, path: CachedPath, at: np.ndarray) -> None:
        self.length_m = path.length_m
        self._path = path
        self._at = at
        inner = path.path
        self._found = inner.differentials(at) if isinstance(inner, PathSpline) else None

    def _mine(self, s: np.ndarray) -> dict[str, np.ndarray] | None:
        s = np.asarray(s)
        same = (
            self._found is not None
            and s.shape == self._at.shape
            and s.strides == self._at.strides
            and s.__array_interface__["data"][0] == self._at.__array_interface__["data"][0]
        )
        return self._found if same else None

    def derivative(self, s: np.ndarray, order: int = 1) -> np.ndarray:
        """d^order position / ds^order, Shape (N, 2)."""
        found = self._mine(s)
        return self._path.derivative(s, order) if found is None else found[f"d{order}"]

    def curvature(self, s: np.ndarray) -> np.ndarray:
        """Signed curvature (1/m), Shape (N,)."""
        found = self._mine(s)
        return self._path.curvature(s) if found is None else found["k"]

    def curvature_derivative(self, s: np.ndarray) -> np.ndarray:
        """d curvature / ds (1/m²), Shape (N,)."""
        found = self._mine(s)
        return self._path.curvature_derivative(s) if found is None else found["dk"]

    def position(self, s: np.ndarray) -> np.ndarray:
        """Shape (N, 2), m."""
        inner = self._path.path
        return inner.position(s) if self._mine(s) is not None else self._path.position(s)


def _static_parts(vehicle: Vehicle, q: np.ndarray, n_laws: int, probe: slice) -> np.ndarray:
    """Eq. (1)'s static part (drive then vertical columns), Shape (H P, 6), read-only, at the
    yaws q (H P,) of H laws (law h's at rows h P onwards).

    Standing still, the wheel loads depend on the yaw only through a rotation of the whole
    problem, so they are the same at every yaw: evaluated at each law's probe yaws (one kernel
    call for all laws) and, when they agree there, that law's first one is shared by all its
    points; otherwise evaluated at every point of the law. Each law keeps its own first load
    rather than one for all: at another yaw the vertical loads differ in the last bits, and a
    law's numbers must be those it gets alone.
    """
    by_law = q.reshape(n_laws, -1)
    picked = by_law[:, probe]
    rows = inverse_dynamics_rows(
        vehicle, picked.reshape(-1), 0.0, np.zeros((picked.size, 3)), gravity=True
    ).reshape(n_laws, -1, 6)
    fc, zc = rows[:, :, :3], rows[:, :, 3:]
    scale = 1.0 + np.max(np.abs(zc), axis=(1, 2))
    agree = (np.ptp(fc, axis=1).max(axis=1) <= 1e-9 * scale) & (
        np.ptp(zc, axis=1).max(axis=1) <= 1e-9 * scale
    )
    static = np.empty((n_laws, by_law.shape[1], 6))
    static[:] = rows[:, :1]
    for h in np.flatnonzero(~agree):
        n = by_law.shape[1]
        static[h] = inverse_dynamics_rows(vehicle, by_law[h], 0.0, np.zeros((n, 3)), gravity=True)
    static = static.reshape(-1, 6)
    static.flags.writeable = False
    return static


def _motion_parts(
    vehicle: Vehicle,
    q: np.ndarray,
    dq: np.ndarray,
    ddq: np.ndarray,
    d1: np.ndarray,
    d2: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1)'s s̈ and ṡ² parts (drive then vertical forces, N per unit s̈ and ṡ², Shape (N, 6)
    each) from the yaw q (rad), its first and second derivatives in s (Shape (N,) each) and the
    path's d1, d2 (Shape (N, 2)): the forces of the motion (d1, q') and of (d2, q'') at yaw rate
    q', without gravity."""
    a = inverse_dynamics_rows(vehicle, q, 0.0, np.column_stack([d1, dq]), gravity=False)
    b = inverse_dynamics_rows(vehicle, q, dq, np.column_stack([d2, ddq]), gravity=False)
    return a, b


def _parts_at(
    path: CachedPath | _EvaluatedOnce,
    headings: list[Heading],
    vehicle: Vehicle,
    at: np.ndarray,
    probe: slice,
) -> tuple[np.ndarray, ...]:
    """Eq. (1)'s s̈, ṡ² and static parts (``force_coefficients``'s a, b, c, drive then
    vertical columns), Shape (H P, 6) each, and the rim-speed coefficients, Shape (H P, 3), of
    each yaw law at arc lengths ``at`` (P,), law h's at rows h P onwards; ``probe``: the
    points of a law that check ``_static_parts``. Three blocks of six columns, not six of
    three: the kernels reading them index one array per part (fewer statements to compile).

    The path's differentials are evaluated once for all laws (on a ``CachedPath``, its memo
    keeps the grid's, which every law the heading search compares on this grid shares)."""
    n_laws = len(headings)
    laws = [h.evaluate(path, at) for h in headings]
    # Fresh C arrays (concatenate, tile), so the kernels see one signature whatever the laws.
    q, dq, ddq = (np.concatenate([law[j] for law in laws]) for j in range(3))
    d1 = np.tile(path.derivative(at, 1), (n_laws, 1))
    d2 = np.tile(path.derivative(at, 2), (n_laws, 1))
    a, b = _motion_parts(vehicle, q, dq, ddq, d1, d2)
    c = _static_parts(vehicle, q, n_laws, probe)
    # numpy, the same numbers as a compiled form of it: that one cost a fresh install 0.2 s of
    # compiling against 5 ms more of an example plan here.
    rim = wheel_rim_speed_coefficients(vehicle, q, d1, dq)
    return a, b, c, rim


def _rim_peaks(rim: np.ndarray, n_seg: int, n_f: int) -> np.ndarray:
    """Per dense sample, the largest squared rim coefficient of the three wheels plus that
    wheel's bulge allowance, Shape (N, n_f), from the rim coefficients at the distinct points
    (segment k's sample q is point ``k (n_f − 1) + q``), Shape (P, 3).

    Each wheel's squared rim coefficient (smooth, unlike its modulus) may bulge between samples
    by an eighth of its second difference (quadratic model; a quarter is taken off the bound,
    for safety). The larger of two numbers is taken as ``planner.kernels.larger`` takes it (a
    NaN second passed over), so that these are the numbers the compiled form gave.
    """
    at = np.arange(n_seg)[:, None] * (n_f - 1) + np.arange(n_f)[None, :]
    picked = rim[at]
    rim2 = picked * picked
    d = (rim2[:, 2:] - rim2[:, 1:-1]) - (rim2[:, 1:-1] - rim2[:, :-2])
    bulge = np.fmax.reduce(np.abs(d), axis=1, initial=0.0) / 4.0
    top = rim2[:, :, 0] + bulge[:, None, 0]
    for w in (1, 2):
        wheel = rim2[:, :, w] + bulge[:, None, w]
        top = np.where(wheel > top, wheel, top)
    return top


def _dense_samples(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample fractions per segment (q,) and the samples (N q,): at most DENSE_SPACING_M apart,
    both ends included (exactly the grid points), each evaluated with the segment's own u (so
    the ends see the u on either side of a grid point)."""
    delta = np.diff(s)
    per_seg = max(len(DENSE_FRACTIONS), int(math.ceil(float(np.max(delta)) / DENSE_SPACING_M)))
    frac = np.linspace(0.0, 1.0, per_seg + 2)
    s_dense = s[:-1, None] + frac[None, :] * delta[:, None]
    s_dense[:, 0] = s[:-1]
    s_dense[:, -1] = s[1:]
    return frac, s_dense.reshape(-1)


def _setup(
    path: CachedPath,
    heading: Heading,
    vehicle: Vehicle,
    s: np.ndarray,
    limits: ForceLimits | None,
    dense: bool,
    zones: SpeedZones | None = None,
) -> _Setup:
    lim = force_limits(vehicle) if limits is None else limits
    rows = (_dense_grid_rows if dense else _grid_rows)(path, heading, vehicle, s, _sparse_rows(lim))
    return _finish_setup(path, heading, vehicle, s, lim, rows, dense, zones)


def _finish_setup(
    path: CachedPath,
    heading: Heading,
    vehicle: Vehicle,
    s: np.ndarray,
    lim: ForceLimits,
    rows: _GridRows,
    dense: bool,
    zones: SpeedZones | None,
) -> _Setup:
    """The ``_Setup`` of a problem from its limit rows: the standstill check, the bounds on x
    and the speed limit curve (arguments as ``_setup``'s)."""
    low, s_low, r_low = rows.lowest
    if low < 0.0:
        raise ProfileInfeasibleError(
            f"the vehicle violates '{lim.names[r_low]}' standing still at s = {s_low:.2f} m "
            f"(by {-low:.1f} N): no speed is safe; "
            "lower f_safe or the payload offset",
            s_low,
        )
    rim_x, seg_cap, cap_kind = _speed_bounds(path, heading, vehicle, s, zones, rows.rim_grid)
    xmax_raw = np.minimum(rim_x, grid_caps(seg_cap))
    untightened = _tightened_bounds(rows.slack, xmax_raw, np.ones(s.size))
    return _Setup(
        path=path,
        heading=heading,
        vehicle=vehicle,
        s=s,
        delta=np.diff(s),
        lim=lim,
        A=rows.A,
        B=rows.B,
        slack=rows.slack,
        xmax_raw=xmax_raw,
        dense=dense,
        zones=zones,
        cap_kind=cap_kind,
        seg_cap=seg_cap,
        rim_x=rim_x,
        untightened=untightened,
        **rows.dense,
    )


@dataclass(frozen=True)
class _GridRows:
    """The force rows of a problem on its grid (N + 1 points, m rows) and what made them.

    Attributes:
        A, B, slack: ``_Setup``'s, Shape (N + 1, m) each.
        rim_grid: rim-speed coefficients at the grid points, Shape (N + 1, 3).
        lowest: the smallest static slack over every point evaluated (N), its arc length (m)
            and its row.
        dense: the dense problem's ``_Setup`` fields (none without dense samples).
    """

    A: np.ndarray
    B: np.ndarray
    slack: np.ndarray
    rim_grid: np.ndarray
    lowest: tuple[float, float, int]
    dense: dict


#: Points the static loads are checked at (``_static_parts``) per grid-only problem.
_STATIC_PROBES = 16


def _probe(n: int) -> slice:
    """About ``_STATIC_PROBES`` of n points, the first included, spread over all of them."""
    return slice(None, None, max(1, (n - 1) // _STATIC_PROBES))


def _grid_rows(
    path: CachedPath, heading: Heading, vehicle: Vehicle, s: np.ndarray, sparse: tuple
) -> _GridRows:
    """The rows at the grid points alone (``sparse``: ``_sparse_rows``)."""
    return _grid_rows_of_laws(path, [heading], vehicle, s, sparse)[0]


def _grid_rows_of_laws(
    path: CachedPath, headings: list[Heading], vehicle: Vehicle, s: np.ndarray, sparse: tuple
) -> list[_GridRows]:
    """``_grid_rows`` of each yaw law in ``headings``, made in one pass over the laws' points
    stacked (views of one (H (N + 1), m) block per row kind)."""
    n, m = s.size, sparse[0].shape[0]
    A, B, slack = (np.empty((len(headings) * n, m)) for _ in range(3))
    parts = _parts_at(path, headings, vehicle, s, _probe(n))
    reachability.limit_rows_at(parts[:-1], sparse, np.arange(A.shape[0]), A, B, slack)
    cuts = [slice(h * n, (h + 1) * n) for h in range(len(headings))]
    return [_GridRows(A[c], B[c], slack[c], parts[-1][c], _lowest(slack[c], s), {}) for c in cuts]


def _lowest(slack: np.ndarray, s: np.ndarray) -> tuple[float, float, int]:
    """``_GridRows.lowest`` of the static slack on grid s (Shapes (N + 1, m), (N + 1,))."""
    low_p, low_r = np.unravel_index(int(np.argmin(slack)), slack.shape)
    return float(slack[low_p, low_r]), float(s[low_p]), int(low_r)


def grid_only_durations(
    path: ArcLengthPath,
    headings: list[Heading],
    vehicle: Vehicle,
    s_grid: np.ndarray,
    zones: SpeedZones | None = None,
) -> list[float | ProfileInfeasibleError]:
    """The traversal time (s) of each yaw law's untightened grid-only profile on grid
    ``s_grid`` (m, Shape (N + 1,)), or the ``ProfileInfeasibleError`` it raises: the same
    numbers as ``time_optimal_profile(path, h, vehicle, s_grid=s_grid, dense=False,
    zones=zones).duration_s``.

    Eq. (1)'s parts and the limit rows of every law are made in one pass over the laws' points
    stacked (the yaw search compares eight laws per path; law by law, the fixed cost of each
    setup was most of a short path's search).
    """
    path = path if isinstance(path, CachedPath) else CachedPath(path)
    s = _checked_grid(s_grid, path.length_m)
    lim = force_limits(vehicle)
    laws_rows = _grid_rows_of_laws(path, headings, vehicle, s, _sparse_rows(lim))
    out: list[float | ProfileInfeasibleError] = []
    tau = np.ones(s.size)
    for heading, rows in zip(headings, laws_rows, strict=True):
        try:
            st = _finish_setup(path, heading, vehicle, s, lim, rows, False, zones)
            out.append(_solve(st, tau, tau).duration_s)
        except ProfileInfeasibleError as exc:
            out.append(exc)
    return out


def _dense_grid_rows(
    path: CachedPath, heading: Heading, vehicle: Vehicle, s: np.ndarray, sparse: tuple
) -> _GridRows:
    """The rows at the grid points, from eq. (1)'s parts evaluated once at every dense sample
    (``_dense_samples``), which the dense problem keeps (``sparse``: ``_sparse_rows``); the
    standstill check covers every sample.

    The rows are made at every distinct sample point, in the one compiled pass the grid-only
    problem uses (``reachability.limit_rows_at``), and the grid's taken from them: a kernel of
    its own for the grid's rows and the samples' static slack was 0.7 s of a fresh install's
    first plan, against 8 ms more here for a 1.4 km route's setup (the samples' rows, which no
    one keeps; 3.5 -> 11.4 ms).
    """
    n, m = s.size, sparse[0].shape[0]
    frac, s_dense = _dense_samples(s)
    q = frac.size
    # One evaluation per distinct arc length: the grid points are every (q − 1)-th.
    at = np.append(s_dense.reshape(n - 1, q)[:, :-1].reshape(-1), s[-1])
    parts = _parts_at(_EvaluatedOnce(path, at), [heading], vehicle, at, slice(None, None, q - 1))
    A_all, B_all, slack_all = (np.empty((at.size, m)) for _ in range(3))
    reachability.limit_rows_at(parts[:-1], sparse, np.arange(at.size), A_all, B_all, slack_all)
    grid = np.arange(n) * (q - 1)
    seg = np.repeat(np.arange(n - 1), q)
    dense = dict(
        frac=frac,
        seg=seg,
        s_dense=s_dense,
        bend=bend_shares(s_dense, q, heading.seams + _path_kinks(path)),
        parts=parts[:-1],
        rows=sparse,
        off=2.0 * (s_dense - s[seg]),
        peak2=_rim_peaks(parts[-1], n - 1, q),
    )
    rim_grid = parts[-1][grid]
    rows = (A_all[grid], B_all[grid], slack_all[grid])
    return _GridRows(*rows, rim_grid, _lowest(slack_all, at), dense)


def _path_kinks(path: CachedPath) -> tuple[float, ...]:
    """Arc lengths (m) where the path itself kinks the limits' slope (``PathSpline.kinks``:
    a spline below degree 5 at its knots); none on the analytic paths, smooth throughout."""
    return path.path.kinks if isinstance(path.path, PathSpline) else ()


def bend_shares(s_dense: np.ndarray, n_f: int, kinks: tuple[float, ...]) -> np.ndarray:
    """The share of the second difference each dense sample keeps (``dense_check``'s
    ``bend``), Shape (M,): BEND_SHARE_SMOOTH, but at both samples of an interval holding one of
    the ``kinks`` (arc lengths, m, where the limits' slope may jump: ``Heading.seams`` and the
    path's ``_path_kinks``), its ends included, BEND_SHARE_KINK, or BEND_SHARE_KINK_AT_END in
    a segment's first or last interval.

    Args:
        s_dense: the samples, n_f per segment, both ends included (``_dense_samples``),
            Shape (M,) = (N n_f,).
    """
    share = np.full(s_dense.size, BEND_SHARE_SMOOTH)
    by_seg = s_dense.reshape(-1, n_f)
    # The intervals in order (both ends ascend): those holding a kink are a run, found by two
    # searches per kink (a cubic path has a kink every 0.1 m or less).
    lo, hi = by_seg[:, :-1].reshape(-1), by_seg[:, 1:].reshape(-1)
    at = np.asarray(kinks, float)
    first = np.searchsorted(hi, at, side="left")
    count = np.maximum(np.searchsorted(lo, at, side="right") - first, 0)
    held = np.repeat(first - np.cumsum(count) + count, count) + np.arange(count.sum())
    k, j = np.divmod(held, n_f - 1)
    of_interval = np.full(n_f - 1, BEND_SHARE_KINK)
    of_interval[[0, -1]] = BEND_SHARE_KINK_AT_END
    for side in (0, 1):
        np.maximum.at(share, k * n_f + j + side, of_interval[j])
    return share


def _speed_bounds(
    path: CachedPath,
    heading: Heading,
    vehicle: Vehicle,
    s: np.ndarray,
    zones: SpeedZones | None,
    rim_grid: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bounds on x: the rim-speed one per grid point (N + 1,), and the least speed cap per
    segment (N,) with its kind (``planner.speed.caps.segment_caps``)."""
    peak = np.max(np.abs(rim_grid), axis=1) ** 2
    with np.errstate(divide="ignore"):
        rim_x = np.where(
            peak > 0.0, vehicle.wheel_speed_max_mps**2 / np.where(peak > 0, peak, 1), np.inf
        )
    seg_cap, cap_kind = segment_caps(path, heading, vehicle, s, zones)
    return rim_x, seg_cap, cap_kind


def _raise_if_failed(s: np.ndarray, failed: int) -> None:
    if failed >= 0:
        raise ProfileInfeasibleError(
            f"no admissible motion near s = {s[failed]:.2f} m: the limits leave no speed",
            float(s[failed]),
        )


@dataclass(frozen=True)
class _Rows:
    """The lazily grown LP of a dense problem (its arrays are updated in place by ``_refine``).

    Row r of segment k is row ``j = r mod (m + 1)`` of its sample ``q = r div (m + 1)``: force
    row j < m, or the sample's speed row (j = m). The LP keeps, per segment, only the rows that
    joined, in order.

    Attributes:
        tau_d: the tightening factor at each sample (linear in s within a segment), (M,).
        dxmax: the rim-speed bound on x at each sample, (M,) (m²/s²).
        SA, SB, SG: the LP: the first ``n_rows[k]`` rows of segment k, (N, R) each.
        n_rows: (N,) int; slot: 1 + the place of each row in the LP, 0 if not in, (N, R) int16.
        tightened: per LP row, how often it was tightened, (N, R) uint8.
        found: the last dense check's failing rows (``reachability.dense_check``),
            (3, M (m + 1)).
        bad, slack: its failing samples and smallest force slack per segment, (N,) each.
        checked_x, checked_u: the x (N + 1,) and u (N,) it checked (NaN before the first).
    """

    tau_d: np.ndarray
    dxmax: np.ndarray
    SA: np.ndarray
    SB: np.ndarray
    SG: np.ndarray
    n_rows: np.ndarray
    slot: np.ndarray
    tightened: np.ndarray
    found: np.ndarray
    bad: np.ndarray
    slack: np.ndarray
    checked_x: np.ndarray
    checked_u: np.ndarray


#: Factor on a sample's rim-speed bound as its row joins the LP (the solver's margin below
#: what the dense check accepts, as SOLVER_MARGIN_N is for the forces).
_SPEED_KEEP = 1.0 - 2.0 * DENSE_SPEED_MARGIN


def _accel_rows(vehicle: Vehicle, tau: np.ndarray) -> tuple[np.ndarray, ...] | None:
    """The operating limits on the path acceleration as segment rows over (u, x_i):
    ``u <= τ a_max`` and ``−u <= τ d_max`` (τ the least at the segment's ends, so a uniform τ
    stays a uniform slow-down), Shape (N, k) each, k <= 2; ``None`` when neither is set. u is
    constant per segment, so the rows hold at every instant."""
    op = vehicle.operating
    caps = [(sign, c) for sign, c in ((1.0, op.accel_cap_mps2), (-1.0, op.decel_cap_mps2))]
    caps = [(sign, c) for sign, c in caps if math.isfinite(c)]
    if not caps:
        return None
    t = np.minimum(tau[:-1], tau[1:])
    SA = np.column_stack([np.full(t.size, sign) for sign, _ in caps])
    SG = np.column_stack([t * c for _, c in caps])
    return SA, np.zeros_like(SA), SG


#: Room in each segment's LP for rows no sample owns (``_accel_rows``).
_EXTRA_ROWS = 2


def _initial_rows(st: _Setup, tau_d: np.ndarray, dxmax: np.ndarray) -> _Rows:
    """Only the segment ends' force rows (the grid-only problem's) start in the LP."""
    n_seg, q = st.peak2.shape
    width = q * (st.rows[0].shape[0] + 1)
    k = _EXTRA_ROWS
    # The LP's rows are stored by place (the (N, R) views index them [segment, place]) and
    # the rest zeroed lazily: only the pages of places and rows in use are ever touched.
    lp = _Rows(
        tau_d=tau_d,
        dxmax=dxmax,
        SA=np.empty((width + k, n_seg)).T,
        SB=np.empty((width + k, n_seg)).T,
        SG=np.empty((width + k, n_seg)).T,
        n_rows=np.zeros(n_seg, np.int64),
        slot=np.zeros((width, n_seg), np.int16).T,
        tightened=np.zeros((width + k, n_seg), np.uint8).T,
        found=np.empty((3, n_seg * width)),
        bad=np.zeros(n_seg, np.int64),
        slack=np.full(n_seg, math.inf),
        checked_x=np.full(n_seg + 1, math.nan),
        checked_u=np.full(n_seg, math.nan),
    )
    # The segment ends' rows are the grid points' (``_Setup.A``, ``B``, ``slack``).
    m = st.A.shape[1]
    tau_ends = tau_d.reshape(n_seg, q)[:, [0, -1]]
    _fold_ends(
        st,
        np.maximum(tau_ends[:, :1] * st.slack[:-1] - SOLVER_MARGIN_N, 0.0),
        np.maximum(tau_ends[:, 1:] * st.slack[1:] - SOLVER_MARGIN_N, 0.0),
        (lp.SA, lp.SB, lp.SG),
    )
    lp.slot[:, :m] = np.arange(1, m + 1)
    lp.slot[:, (q - 1) * (m + 1) : (q - 1) * (m + 1) + m] = np.arange(m + 1, 2 * m + 1)
    lp.n_rows[:] = 2 * m
    return lp


def _append_rows(lp: _Rows, extra: tuple[np.ndarray, ...] | None) -> _Rows:
    """Append the path-acceleration rows (``_accel_rows``) to every segment's LP. They belong
    to no sample (no slot), so the dense check and its tightening never touch them."""
    if extra is None:
        return lp
    k = extra[0].shape[1]
    for j in range(k):
        at = (np.arange(lp.n_rows.size), lp.n_rows + j)
        lp.SA[at], lp.SB[at], lp.SG[at] = extra[0][:, j], extra[1][:, j], extra[2][:, j]
    lp.n_rows[:] += k
    return lp


def _refine(
    st: _Setup, lp: _Rows, xmax: np.ndarray, solve: Callable | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, float]:
    """Solve, dense-check, and grow or tighten the LP until every dense sample passes.

    Cutting planes: a flagged sample's row joins its segment's LP at the solver's margin (it is
    that sample's exact constraint in (u_i, x_i)); a row flagged again while in the LP keeps the
    slack the check asks for (``reachability.apply_needs``). Rows are only added or lowered,
    so each solution's controllable sets bound the next ones (the hint), and only the segments
    whose rows changed, or whose successor's set did, are solved again; only the segments whose
    x or u changed, or that failed, are checked again.

    Args:
        xmax: the grid points' speed² bounds, Shape (N + 1,).
        solve: ``reachability.solve`` or a stand-in with its signature (``None``: it), e.g.
            ``planner.speed.window``'s, whose ends are not at rest.

    Returns:
        ``(x (N + 1,), u (N,), hi (N + 1,), re-solves, smallest force slack over the samples N)``.
    """
    s, delta, n_f = st.s, st.delta, st.frac.size
    solve = reachability.solve if solve is None else solve
    hint = reuse = None
    for attempt in range(_MAX_REFINE + 1):
        x, u, hi, failed = solve(lp.SA, lp.SB, lp.SG, xmax, delta, hint, lp.n_rows, reuse)
        _raise_if_failed(s, failed)
        todo = (x[:-1] != lp.checked_x[:-1]) | (u != lp.checked_u) | (lp.bad > 0)
        n_bad, min_slack, n_found = reachability.dense_check(
            st.parts, st.rows, st.off, lp.tau_d, st.bend, lp.dxmax, x, u, n_f,
            DENSE_MARGIN_N, DENSE_SPEED_MARGIN, todo, lp.bad, lp.slack, lp.found,
        )  # fmt: skip
        lp.checked_x[:] = x
        lp.checked_u[:] = u
        if n_bad == 0:
            return x, u, hi, attempt, float(min_slack)
        dirty = np.zeros(delta.size, np.bool_)
        reachability.apply_needs(
            lp.found, n_found, st.parts, st.rows, st.off, lp.tau_d, lp.dxmax, n_f,
            SOLVER_MARGIN_N, _SPEED_KEEP, lp.SA, lp.SB, lp.SG, lp.slot, lp.n_rows,
            lp.tightened, dirty,
        )  # fmt: skip
        hint = hi
        reuse = (hi, dirty)
    raise ProfileInfeasibleError(
        "the speed profile could not be made admissible between grid points; use a finer grid",
        0.0,
    )


def _solve_dense(
    st: _Setup,
    tau: np.ndarray,
    tau_speed: np.ndarray,
    xmax: np.ndarray,
    solve: Callable | None = None,
) -> tuple[np.ndarray, np.ndarray, int, float]:
    """(x, u, re-solves, smallest dense force slack) of a dense problem, admissible at every
    dense sample (see ``reachability.dense_check``); τ of the force rows and of the speed
    bounds, Shape (N + 1,) each; ``solve`` as ``_refine``'s."""
    s, delta, frac, seg = st.s, st.delta, st.frac, st.seg
    n_seg = delta.size
    # τ varies linearly within a segment, matching the grid constraints at both ends.
    w = (st.s_dense - s[seg]) / delta[seg]
    tau_d = tau[seg] + w * (tau[seg + 1] - tau[seg])
    speed_d = tau_speed[seg] + w * (tau_speed[seg + 1] - tau_speed[seg])
    # The rim-speed bound on x at the samples (bulge included); the check tests x against it
    # between the samples too, and the solver keeps a margin below it (_SPEED_KEEP).
    with np.errstate(divide="ignore"):
        xb = speed_d * st.vehicle.wheel_speed_max_mps**2 / np.maximum(st.peak2.reshape(-1), 1e-300)
    dxmax = np.minimum(xb, reachability.X_CAP) * (1.0 - 2.0 * DENSE_SPEED_MARGIN)
    xb = (dxmax * _SPEED_KEEP).reshape(n_seg, frac.size)
    # A speed bound between grid points as a box on the grid points keeps the forward pass
    # optimal (a sample's own row x_i + 2 u (s_k − s_i) <= xb_k couples x_i and x_{i+1} the
    # wrong way for it; it only joins where the box is not enough). x is linear within a
    # segment, so if the ends' bounds are shrunk by c = min(xb / chord of xb) over its samples,
    # any x below them stays below xb at every sample (c < 1 only where xb is convex). The
    # shrunk ends leave room where a neighbour's bound is the lower one: each point then rises
    # to what its two segments' lines allow (_raised_box).
    chord = xb[:, :1] + frac[None, :] * (xb[:, -1:] - xb[:, :1])
    c = np.minimum(1.0, (xb / chord).min(axis=1))
    lp = _append_rows(_initial_rows(st, tau_d, dxmax), _accel_rows(st.vehicle, tau))
    convex = c < 1.0
    box = _box(xmax, xb[:, 0] * c, xb[:, -1] * c)
    if np.any(convex):
        box = _raised_box(box, xmax, xb, frac, convex)
    x, u, _, rounds, min_slack = _refine(st, lp, box, solve)
    return x, u, rounds, min_slack


def _raised_box(
    box: np.ndarray, base: np.ndarray, xb: np.ndarray, frac: np.ndarray, convex: np.ndarray
) -> np.ndarray:
    """Grid bounds on x (N + 1,) that keep every segment's line below its samples' speed bounds
    xb (N, q) (as ``box`` does), each raised to the most its two segments leave it given its
    neighbours' bounds, at most ``base`` (N + 1,); ``convex`` (N,) flags the segments whose xb
    lies below its chord somewhere (elsewhere the ends' bounds are all a line needs).

    Scaling both ends of a convex segment's bounds by its chord's ratio ``c`` leaves room at
    one end or the other wherever the neighbour's bound is the lower one at the grid point
    they share. Even points rise first, then odd ones given them: a point's limits involve its
    two neighbours only, of the other parity, so each half step keeps every line below xb, and
    after both no point can rise alone. The bounds only rise (but for rounding), so every x the
    box allowed is still allowed, and any x below the new bounds is linear below xb in every
    segment.
    """
    lo, hi = frac[:-1], frac[1:]
    out = box.copy()
    fixed = _box(base, np.where(convex, np.inf, xb[:, 0]), np.where(convex, np.inf, xb[:, -1]))
    for parity in (0, 1):
        # The convex segments whose left end (k) or right end (k + 1) has this parity: the
        # lines through their samples' bounds give min_f (xb_f − f X_{k+1}) / (1 − f) and
        # min_f (xb_f − (1 − f) X_k) / f.
        k = np.flatnonzero(convex[parity::2]) * 2 + parity
        j = np.flatnonzero(convex[1 - parity :: 2]) * 2 + 1 - parity
        as_left = ((xb[k, :-1] - lo * out[k + 1, None]) / (1.0 - lo)).min(axis=1)
        as_right = ((xb[j, 1:] - (1.0 - hi) * out[j, None]) / hi).min(axis=1)
        top = fixed[parity::2].copy()
        top[k // 2] = np.minimum(top[k // 2], as_left)
        top[(j + 1) // 2] = np.minimum(top[(j + 1) // 2], as_right)
        out[parity::2] = top
    return out


def _timed(s: np.ndarray, delta: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ṡ (m/s) and the time t (s) at each grid point s (m) of x = ṡ² linear in s per segment
    of length delta (m): a segment takes 2 δ / (ṡ_i + ṡ_{i+1}). Shapes (N + 1,), (N,), (N + 1,)
    in, (N + 1,) each out.

    Raises:
        ProfileInfeasibleError: at the first segment with both ends at rest (no finite time).
    """
    sdot = np.sqrt(np.maximum(x, 0.0))
    seg_speed = sdot[:-1] + sdot[1:]
    if np.any(seg_speed <= 0.0):
        k = int(np.argmax(seg_speed <= 0.0))
        raise ProfileInfeasibleError(
            f"the vehicle cannot move past s = {s[k]:.2f} m within its limits", float(s[k])
        )
    return sdot, np.concatenate([[0.0], np.cumsum(2.0 * delta / seg_speed)])


def _box(base: np.ndarray, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Grid bounds on x (N + 1,) from ``base`` and per-segment bounds at its ends (N,) each."""
    xmax = base.copy()
    xmax[:-1] = np.minimum(xmax[:-1], left)
    xmax[1:] = np.minimum(xmax[1:], right)
    return xmax


def _fold_ends(
    st: _Setup, g_start: np.ndarray, g_end: np.ndarray, out: tuple[np.ndarray, ...]
) -> None:
    """Write segment i's rows over (u_i, x_i) from its two ends' limit rows into the first
    2 m columns of ``out`` = (SA, SB, SG), Shape (N, R >= 2 m) each.

    A point at s in segment i sees ``x = x_i + 2 u (s − s_i)``, so its row ``A u + B x <= G``
    reads ``(A + 2 (s − s_i) B) u + B x_i <= G`` (as ``reachability.apply_needs`` folds a
    sample's): offset 0 at the segment's start, 2 delta_i at its end. ``g_start``, ``g_end``:
    the right-hand sides at each segment's start and end, Shape (N, m) each.
    """
    SA, SB, SG = out
    m = st.A.shape[1]
    SA[:, :m] = st.A[:-1]
    SA[:, m : 2 * m] = st.A[1:] + (2.0 * st.delta)[:, None] * st.B[1:]
    SB[:, :m] = st.B[:-1]
    SB[:, m : 2 * m] = st.B[1:]
    SG[:, :m] = g_start
    SG[:, m : 2 * m] = g_end


def _grid_segment_rows(
    st: _Setup, G: np.ndarray, extra: tuple[np.ndarray, ...] | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The grid-only problem's segment rows over (u_i, x_i) (``_fold_ends`` of the right-hand
    sides G, Shape (N + 1, m)), then the ``extra`` rows (``_accel_rows``): SA, SB, SG, Shape
    (N, 2 m + k) each, written once into C-ordered arrays (the solver's layout; stacking,
    folding and copying them was a fifth of a long route's grid-only profile)."""
    m = st.A.shape[1]
    k = 0 if extra is None else extra[0].shape[1]
    SA, SB, SG = (np.empty((st.delta.size, 2 * m + k)) for _ in range(3))
    _fold_ends(st, G[:-1], G[1:], (SA, SB, SG))
    if extra is not None:
        for out, part in zip((SA, SB, SG), extra, strict=True):
            out[:, 2 * m :] = part
    return SA, SB, SG


def _solve(st: _Setup, tau: np.ndarray, tau_speed: np.ndarray) -> Profile:
    """The profile of a prepared problem under tightening factors τ of the force rows and
    ``tau_speed`` of the bounds on x, Shape (N + 1,) each."""
    s, delta, vehicle = st.s, st.delta, st.vehicle
    G, xmax = st.bounds(tau)
    if tau_speed is not tau:  # force-only tightening: the speed bounds keep their own factors
        xmax = st.bounds(tau_speed)[1]
    if st.dense:
        x, u, refinements, min_slack = _solve_dense(st, tau, tau_speed, xmax)
    else:
        SA, SB, SG = _grid_segment_rows(st, G, _accel_rows(vehicle, tau))
        x, u, _, failed = reachability.solve(SA, SB, SG, xmax, delta)
        _raise_if_failed(s, failed)
        refinements, min_slack = 0, math.nan
    sdot, t = _timed(s, delta, x)
    return Profile(
        s=s,
        x=x,
        sdot=sdot,
        u=u,
        t=t,
        duration_s=float(t[-1]),
        tightening=tau,
        dense_min_margin_n=float(min_slack),
        refinements=refinements,
        path=st.path,
        heading=st.heading,
        vehicle=vehicle,
        zones=st.zones,
        # A dense profile's runs are computed now: deferring them would keep its large setup
        # (rows at every dense sample) alive as long as the profile.
        bound_by=(
            binding_runs(st, x, u, tau, tau_speed)
            if st.dense
            else partial(binding_runs, st, x, u, tau, tau_speed)
        ),
        limit_of=_LimitCurveOf(st.path, st.heading, st.vehicle, st.s, st.lim, st.dense, st.zones),
    )


@dataclass(frozen=True, eq=False)
class _LimitCurveOf:
    """A profile's speed limit curve (x, ``_Setup.limit_curve``) computed when called, from
    its problem's setup (``profile_setup``: the kept one, or built again), so that the
    profile keeps no setup alive (see ``bound_by``)."""

    path: CachedPath
    heading: Heading
    vehicle: Vehicle
    s: np.ndarray
    limits: ForceLimits
    dense: bool
    zones: SpeedZones | None

    def __call__(self) -> np.ndarray:
        st = profile_setup(
            self.path, self.heading, self.vehicle, self.s, self.limits, self.dense, self.zones
        )
        return st.limit_curve()


def binding_runs(
    st: _Setup, x: np.ndarray, u: np.ndarray, tau: np.ndarray, tau_speed: np.ndarray
) -> tuple[tuple[float, float, str], ...]:
    """Which limit bounds each segment: the one with the least relative slack at its ends,
    merged into runs ``(s_from m, s_to m, label)`` (see ``Profile.binding``); τ of the force
    rows and of the speed bounds, Shape (N + 1,) each."""
    n_seg = u.size
    G = tau[:, None] * st.slack
    scale = np.abs(st.slack) + 1.0
    # Force rows at both ends of each segment, in (u, x) of that segment.
    left = (G[:-1] - st.A[:-1] * u[:, None] - st.B[:-1] * x[:-1, None]) / scale[:-1]
    right = (G[1:] - st.A[1:] * u[:, None] - st.B[1:] * x[1:, None]) / scale[1:]
    force = np.minimum(left, right)
    k_force = np.argmin(force, axis=1)
    # Labels as codes into one list (force rows, wheel_speed, the caps, free, max_accel,
    # max_decel), each code standing for the first entry of its name, so runs merge by name.
    m, n_caps = len(st.lim.names), len(CAP_LABELS)
    names = (*st.lim.names, "wheel_speed", *CAP_LABELS, "free", "max_accel", "max_decel")
    first = {name: k for k, name in reversed(list(enumerate(names)))}
    code_of = np.array([first[name] for name in names])
    free = m + 1 + n_caps
    candidates = [force[np.arange(n_seg), k_force]]
    codes = [k_force]
    top = np.maximum(x[:-1], x[1:])
    with np.errstate(divide="ignore", invalid="ignore"):
        rim = np.minimum(tau_speed * st.rim_x, reachability.X_CAP)
        candidates.append(1.0 - top / np.minimum(rim[:-1], rim[1:]))
        codes.append(np.full(n_seg, m))
        caps = np.minimum(tau_speed[:-1], tau_speed[1:]) * st.seg_cap
        candidates.append(np.where(st.cap_kind >= 0, 1.0 - top / caps, math.inf))
        codes.append(np.where(st.cap_kind >= 0, m + 1 + st.cap_kind, free))
        op = st.vehicle.operating
        t = np.minimum(tau[:-1], tau[1:])
        candidates.append(np.where(u > 0, 1.0 - u / (t * op.accel_cap_mps2), math.inf))
        codes.append(np.full(n_seg, free + 1))
        candidates.append(np.where(u < 0, 1.0 + u / (t * op.decel_cap_mps2), math.inf))
        codes.append(np.full(n_seg, free + 2))
    slack = np.nan_to_num(np.vstack(candidates), nan=math.inf)
    which = np.argmin(slack, axis=0)
    cols = np.arange(n_seg)
    code = np.where(np.isfinite(slack[which, cols]), np.vstack(codes)[which, cols], free)
    code = code_of[code]
    # Runs of one label: a new run starts where the label changes.
    starts = np.flatnonzero(np.concatenate([[True], code[1:] != code[:-1]]))
    ends = np.append(starts[1:], n_seg)
    return tuple(
        (float(st.s[a]), float(st.s[b]), str(names[code[a]]))
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True)
    )
