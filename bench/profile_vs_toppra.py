"""Speed profile vs toppra on the same paths, grids and limits (toppra only if installed).

For each of ``--paths`` generated smooth paths (quintic smoothing splines through random waypoints,
tangent heading with a random offset, the seed vehicle's limits) the same linear form
``w = a u + b x + c, F w <= g`` and rim-speed bound are handed to toppra (``SecondOrder``-style
``LinearConstraint`` with the interpolation discretisation, seidel solver) and to
``planner.speed.profile.time_optimal_profile``. Printed: traversal-time ratio ours / toppra (goal
<= 1.005) and wall-time ratio ours / toppra (goal <= 0.5), both with and without our
between-grid-point (dense) check, and how many of toppra's profiles violate a limit between
grid points.

    python bench/profile_vs_toppra.py [--paths 24] [--ds 0.1]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import shapely

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dynamics import Vehicle  # noqa: E402
from dynamics.limits import force_limits  # noqa: E402
from planner.path.heading import make_heading  # noqa: E402
from planner.path.path_cache import CachedPath  # noqa: E402
from planner.path.splines import fit_spline  # noqa: E402
from planner.speed.profile import (  # noqa: E402
    force_coefficients,
    grid,
    profile_setup,
    time_optimal_profile,
)


def generated_paths(n: int, seed: int = 7) -> list:
    """Smooth random paths 10–40 m long inside a large box."""
    rng = np.random.default_rng(seed)
    box = shapely.box(-200.0, -200.0, 200.0, 200.0)
    out = []
    while len(out) < n:
        k = int(rng.integers(3, 7))
        steps = rng.uniform(3.0, 8.0, k)
        turns = np.cumsum(rng.uniform(-1.2, 1.2, k))
        pts = np.vstack(
            [
                [0.0, 0.0],
                np.cumsum(np.column_stack([steps * np.cos(turns), steps * np.sin(turns)]), axis=0),
            ]
        )
        out.append(CachedPath(fit_spline(pts, box, 0.0)))
    return out


def _toppra_duration(path, heading, vehicle, s, toppra) -> tuple[float, float, np.ndarray]:
    """(traversal time s, wall time s, sdot at the grid) of toppra on our linear form."""
    from toppra.constraint import (
        DiscretizationType,
        LinearConstraint,
        canlinear_colloc_to_interpolate,
    )
    from toppra.interpolator import AbstractGeometricPath

    lim = force_limits(vehicle)

    class Forces(LinearConstraint):
        def __init__(self):
            super().__init__()
            self.discretization_type = DiscretizationType.Interpolation
            self.identical = True

        def compute_constraint_params(self, _path, gridpoints, *args, **kwargs):
            coef = force_coefficients(path, heading, vehicle, gridpoints)
            # Our own bound on x at τ = 1 (rim speed and speed caps, with the solver's margin).
            setup = profile_setup(path, heading, vehicle, gridpoints, dense=False)
            xmax = setup.bounds(np.ones(gridpoints.size))[1]
            xb = np.column_stack([np.zeros(gridpoints.size), xmax])
            # Constraints apply their own discretisation in toppra (as its SecondOrderConstraint).
            # The helper returns (..., xbound, ubound) for arguments (..., xbound, ubound) while
            # compute_constraint_params must return (..., ubound, xbound): pass them swapped.
            return canlinear_colloc_to_interpolate(
                coef.a, coef.b, coef.c, lim.matrix, lim.bound, None, xb, gridpoints, identical=True
            )

    class Geo(AbstractGeometricPath):
        @property
        def dof(self):
            return 3

        @property
        def path_interval(self):
            return np.array([0.0, path.length_m])

        def __call__(self, ss, order=0):
            ss = np.atleast_1d(np.asarray(ss, float))
            q, dq, ddq = heading.evaluate(path, ss)
            if order == 0:
                return np.column_stack([path.position(ss), q])
            if order == 1:
                return np.column_stack([path.derivative(ss, 1), dq])
            return np.column_stack([path.derivative(ss, 2), ddq])

    t0 = time.perf_counter()
    algo = toppra.algorithm.TOPPRA([Forces()], Geo(), gridpoints=s, solver_wrapper="seidel")
    # toppra returns (sdd (N,), sd (N + 1,), v, K).
    sd = algo.compute_parameterization(0.0, 0.0, return_data=True)[1]
    wall = time.perf_counter() - t0
    if sd is None:
        return math.nan, wall, np.full(s.size, np.nan)
    sd = np.maximum(np.asarray(sd, float), 0.0)
    return float(np.sum(2.0 * np.diff(s) / (sd[:-1] + sd[1:]))), wall, sd


def _violates_between(path, heading, vehicle, s, sd) -> bool:
    """Whether a grid profile (x linear in s per segment) exceeds a force limit between points."""
    x = sd * sd
    u = np.diff(x) / (2.0 * np.diff(s))
    frac = np.linspace(0.0, 1.0, 17)[1:-1]
    seg = np.repeat(np.arange(s.size - 1), frac.size)
    s_d = s[seg] + np.tile(frac, s.size - 1) * np.diff(s)[seg]
    coef = force_coefficients(path, heading, vehicle, s_d)
    w = coef.a * u[seg, None] + coef.b * (x[seg] + 2 * u[seg] * (s_d - s[seg]))[:, None] + coef.c
    margins = force_limits(vehicle).margins(w[:, :3], w[:, 3:])
    return bool(np.min(margins) < -1e-6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, default=24)
    ap.add_argument("--ds", type=float, default=0.1)
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per solver and path (best)")
    args = ap.parse_args()
    try:
        import toppra
        import toppra.algorithm  # noqa: F401
    except ImportError:
        print("toppra is not installed (optional 'crosscheck' extra): pip install toppra")
        return
    vehicle = Vehicle()
    rng = np.random.default_rng(3)
    paths = generated_paths(args.paths)
    # Warm up the compiled kernels so the first path does not pay for compilation.
    warm = make_heading(paths[0], 0.0, 0.0, "tangent", 0.0)
    time_optimal_profile(paths[0], warm, vehicle, ds_m=args.ds)
    rows = []
    for path in paths:
        heading = make_heading(path, 0.0, 0.0, "tangent", float(rng.uniform(0, 2 * math.pi / 3)))
        s = grid(path.length_m, args.ds)
        # Best of ``--repeat`` for every solver alike: a single shot of a few tens of ms is
        # at the mercy of this machine's noise (the median ratio moved by ±0.1 between runs).
        # Each of our runs starts from the same state: the memoised profile problems are
        # forgotten, so a repeat does not time a cache hit.
        wall_dense = wall_grid = wall_top = math.inf
        for _ in range(args.repeat):
            path.clear()
            force_coefficients(path, heading, vehicle, s)  # the grid's path values, for both
            t0 = time.perf_counter()
            ours = time_optimal_profile(path, heading, vehicle, s_grid=s)
            wall_dense = min(wall_dense, time.perf_counter() - t0)
            t0 = time.perf_counter()
            grid_only = time_optimal_profile(path, heading, vehicle, s_grid=s, dense=False)
            wall_grid = min(wall_grid, time.perf_counter() - t0)
            t_top, wall, sd_top = _toppra_duration(path, heading, vehicle, s, toppra)
            wall_top = min(wall_top, wall)
        rows.append(
            (
                path.length_m,
                ours.duration_s / t_top,
                grid_only.duration_s / t_top,
                wall_dense / wall_top,
                wall_grid / wall_top,
                _violates_between(path, heading, vehicle, s, sd_top),
            )
        )
    arr = np.array([r[:5] for r in rows], float)
    ok = np.isfinite(arr).all(axis=1)
    arr = arr[ok]
    print(
        f"paths: {len(rows)} (lengths {arr[:, 0].min():.1f}–{arr[:, 0].max():.1f} m), "
        f"grid {args.ds} m; {int((~ok).sum())} where toppra failed"
    )
    print(
        "traversal time ours/toppra, dense-checked: "
        f"median {statistics.median(arr[:, 1]):.4f}, max {arr[:, 1].max():.4f} (goal <= 1.005)"
    )
    print(
        "traversal time ours/toppra, grid only:     "
        f"median {statistics.median(arr[:, 2]):.4f}, max {arr[:, 2].max():.4f}"
    )
    print(
        "wall time ours/toppra, dense-checked:      "
        f"median {statistics.median(arr[:, 3]):.3f} (goal <= 0.5)"
    )
    print(f"wall time ours/toppra, grid only:          median {statistics.median(arr[:, 4]):.3f}")
    bad = sum(r[5] for r in rows)
    print(f"toppra profiles exceeding a limit between grid points: {bad}/{len(rows)} (toppra#150)")


if __name__ == "__main__":
    main()
