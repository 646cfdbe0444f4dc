"""planner.path.optimise: the band stays in its corridor, the spline keeps the margin (checked here
afresh with shapely on dense samples), and bending never loses against the centre line."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.interpolate import splev
from scipy.spatial import cKDTree
from shapely.ops import substring

from dynamics import Vehicle
from planner.path.heading import make_heading
from planner.path.optimise import (
    RESERVE_EXTRA_M,
    _required,
    band_spline,
    corridor,
    keep_region,
    keeps_margin,
    optimise_route,
    relax_band,
)
from planner.path.path_cache import CachedPath
from planner.path.splines import fit_spline
from planner.speed.profile import ProfileInfeasibleError, time_optimal_profile

MARGIN = 0.1


def _route(xy: list[tuple[float, float]], geom, step: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """The polyline densified every ``step`` m and its exact clearance (shapely)."""
    line = shapely.LineString(xy)
    n = max(int(math.ceil(line.length / step)), 1) + 1
    pts = shapely.get_coordinates(
        shapely.line_interpolate_point(line, np.linspace(0, line.length, n))
    )
    clear = shapely.distance(shapely.boundary(geom), shapely.points(pts))
    return pts, np.asarray(clear, float)


def _length_score(path) -> float:
    return float(path.length_m)


def _profile_score(vehicle: Vehicle):
    def score(path) -> float:
        h = make_heading(path, 0.0, 0.0, "tangent", 0.0)
        try:
            return time_optimal_profile(
                CachedPath(path), h, vehicle, ds_m=0.3, dense=False
            ).duration_s
        except ProfileInfeasibleError:
            return math.inf

    return score


def _min_clearance(spline, geom) -> float:
    """Smallest distance of 1 cm samples to the territory edge, negative outside (shapely)."""
    p = spline.sample(0.01)
    d = np.asarray(shapely.distance(shapely.boundary(geom), shapely.points(p)), float)
    inside = shapely.contains_xy(geom, p[:, 0], p[:, 1])
    return float(np.min(np.where(inside, d, -d)))


def test_straight_corridor_keeps_the_centre_line_length():
    geom = shapely.box(0.0, 0.0, 20.0, 2.0)
    pts, clear = _route([(1.0, 1.0), (19.0, 1.0)], geom)
    found = optimise_route(pts, clear, keep_region(geom, MARGIN), _profile_score(Vehicle()))
    assert found is not None
    # no gain possible, nothing lost: the straight segment between the poses
    assert found.spline.length_m == pytest.approx(18.0, abs=1e-3)
    np.testing.assert_allclose(found.spline.sample(0.1)[:, 1], 1.0, atol=1e-3)
    assert _min_clearance(found.spline, geom) >= MARGIN - 1e-9


def _l_corridor() -> tuple[shapely.Polygon, list[tuple[float, float]]]:
    geom = shapely.union(shapely.box(0.0, 0.0, 12.0, 2.0), shapely.box(10.0, 0.0, 12.0, 12.0))
    return geom, [(1.0, 1.0), (11.0, 1.0), (11.0, 11.0)]


@pytest.mark.parametrize("weight", [0.0, 5.0])
def test_l_corridor_never_longer_than_the_skeleton_spline_and_inside(weight):
    geom, centre = _l_corridor()
    pts, clear = _route(centre, geom)
    skeleton = fit_spline(pts, geom, MARGIN, clear)
    score = _profile_score(Vehicle())
    found = optimise_route(pts, clear, keep_region(geom, MARGIN), score, clearance_weight=weight)
    assert found is not None
    assert _min_clearance(found.spline, geom) >= MARGIN - 1e-9
    if weight == 0.0:
        # the corner is cut: shorter, and faster on the same coarse profile
        assert found.spline.length_m <= skeleton.length_m + 1e-9
        assert found.score_s < score(skeleton) - 0.1
    else:
        # pulled back to the centre line: longer than the time-only band
        free = optimise_route(pts, clear, keep_region(geom, MARGIN), score)
        assert found.spline.length_m > free.spline.length_m


def test_band_stays_in_its_discs_and_large_clearance_weight_returns_to_the_centre_line():
    geom, centre = _l_corridor()
    pts, clear = _route(centre, geom)
    cor = corridor(pts, clear, MARGIN + 0.03)
    # every disc point is at least the reserve from the edge (the discs' clearance bound holds)
    assert np.all(
        np.asarray(shapely.distance(shapely.boundary(geom), shapely.points(cor.centres))) + 1e-9
        >= cor.clearance
    )
    for beta in (0.0, 2.0):
        band = relax_band(cor, beta)
        off = np.hypot(*(band - cor.centres).T)
        assert np.all(off <= cor.radii + 1e-9)
        np.testing.assert_allclose(band[[0, -1]], pts[[0, -1]])
    held = relax_band(cor, 0.0, clearance_weight=1e6)
    assert np.max(np.hypot(*(held - cor.centres).T)) < 0.02


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0.02, 1.98), min_size=3, max_size=6))
def test_keeps_margin_is_sound_and_nearly_exact(ys):
    """Against shapely's own distance at 1 cm samples: a pass means the margin holds; a
    clearance 3 mm above the margin passes (the erosion allows 0.5 % for GEOS's chords and
    1 mm for the spline between its check samples)."""
    geom = shapely.union(shapely.box(0.0, 0.0, 20.0, 2.0), shapely.box(8.0, 1.0, 9.0, 5.0))
    geom = shapely.difference(geom, shapely.box(12.0, 0.0, 12.5, 0.3))
    xs = np.linspace(1.0, 19.0, len(ys) + 2)
    path = band_spline(np.column_stack([xs, [1.0, *ys, 1.0]]), 1e-4)
    keep = keep_region(geom, MARGIN)
    clearance = _min_clearance(path, geom)
    verdict = keeps_margin(path, keep, lambda q: np.full(len(q), MARGIN))
    if verdict:
        assert clearance >= MARGIN - 1e-9
    if clearance >= MARGIN + 0.003:
        assert verdict


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.002, 0.05))
def test_band_spline_ends_at_the_poses_and_misses_each_point_by_about_the_tolerance(seed, tol):
    """The smoothing criterion: sum of squared misses (at each point's chord-length parameter)
    about N tol², the ends on the first and last points; a quintic with r' continuous."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 30.0, int(rng.integers(20, 200)))
    band = np.column_stack([x, 2.0 * np.sin(x / 4.0) + rng.normal(0.0, 3.0 * tol, x.size)])
    path = band_spline(band, tol)
    t, c, k = path.tck
    assert k == 5
    seg = np.hypot(*np.diff(band, axis=0).T)
    u = np.r_[0.0, np.cumsum(seg)] / seg.sum()
    at = np.column_stack([splev(u, (t, c[0], k)), splev(u, (t, c[1], k))])
    np.testing.assert_allclose(at[[0, -1]], band[[0, -1]], rtol=0, atol=1e-9)
    np.testing.assert_allclose(path.position([0.0, path.length_m]), band[[0, -1]], atol=1e-9)
    miss = np.sum((at - band) ** 2) / tol**2
    assert miss <= 1.06 * len(band)
    assert miss >= 0.94 * len(band) or np.max(np.abs(at - band)) < 2.0 * tol


def test_keeps_margin_near_the_poses_asks_only_what_is_required():
    geom = shapely.box(0.0, 0.0, 20.0, 2.0)
    keep = keep_region(geom, MARGIN)
    # starts 5 cm from the edge: passes when 90 % of that is required there, not the margin
    x = np.linspace(1.0, 19.0, 37)
    path = band_spline(np.column_stack([x, 1.0 - 0.95 * np.exp(-(((x - 1.0) / 1.5) ** 2))]), 1e-4)
    assert keeps_margin(path, keep, lambda q: np.where(q[:, 1] < 0.1, 0.045, MARGIN))
    assert not keeps_margin(path, keep, lambda q: np.full(len(q), MARGIN))


@st.composite
def territories(draw):
    """A random corridor: a polyline of 3 or 4 vertices buffered by a random half-width (its
    centre line is the medial axis); the route is that polyline less a half-width at each end."""
    n = draw(st.integers(3, 4))
    xs = np.cumsum([0.0] + [draw(st.floats(3.0, 8.0)) for _ in range(n - 1)])
    ys = [draw(st.floats(-5.0, 5.0)) for _ in range(n)]
    half = draw(st.floats(0.5, 2.0))
    line = shapely.LineString(np.column_stack([xs, ys]))
    geom = line.buffer(half, quad_segs=4, cap_style="flat", join_style="mitre")
    route = substring(line, half, line.length - half)
    return geom, [tuple(p) for p in shapely.get_coordinates(route)]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(territories())
def test_random_territories_band_inside_its_discs_and_spline_keeps_the_margin(case):
    geom, centre = case
    pts, clear = _route(centre, geom)
    found = optimise_route(
        pts, clear, keep_region(geom, MARGIN), _profile_score(Vehicle(side_m=0.6))
    )
    if found is None:
        return  # no band spline kept the margin: the plan keeps the skeleton route
    cor = corridor(pts, clear, MARGIN + RESERVE_EXTRA_M)
    assert np.all(np.hypot(*(found.points - cor.centres).T) <= cor.radii + 1e-9)
    assert _min_clearance(found.spline, geom) >= MARGIN - 1e-9
    assert found.score_s == min(found.scores_s)


def test_keeps_margin_with_a_lower_demand_in_the_middle():
    """Two runs of full-margin chords around a stretch that asks less (several shapely lines)."""
    geom = shapely.box(0.0, 0.0, 20.0, 2.0)
    keep = keep_region(geom, MARGIN)
    x = np.linspace(1.0, 19.0, 73)
    path = band_spline(np.column_stack([x, 1.0 - 0.93 * np.exp(-(((x - 10.0) / 1.5) ** 2))]), 1e-4)
    assert 0.06 < _min_clearance(path, geom) < MARGIN
    assert keeps_margin(path, keep, lambda q: np.where(np.abs(q[:, 0] - 10.0) < 1.0, 0.05, MARGIN))
    assert not keeps_margin(path, keep, lambda q: np.full(len(q), MARGIN))


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 120),
    m=st.integers(1, 400),
    n_low=st.integers(0, 6),
    spread=st.floats(0.005, 3.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_required_equals_the_least_need_of_the_three_nearest_centres(n, m, n_low, spread, seed):
    """``_required`` skips the tree lookup only where no low centre can be among the three
    nearest: it equals the full lookup bit for bit, on points near the route and far off it."""
    rng = np.random.default_rng(seed)
    centres = np.cumsum(rng.normal(size=(n, 2)) * 0.3 + [0.4, 0.0], axis=0)
    clearance = rng.uniform(0.05, 1.0, n)
    clearance[rng.choice(n, size=min(n_low, n), replace=False)] = rng.uniform(0.0, 0.1)
    need = np.minimum(MARGIN, 0.9 * clearance)
    tree = cKDTree(centres)
    where = np.sort(rng.integers(0, n, m))
    p = centres[where] + rng.normal(size=(m, 2)) * spread
    _, idx = tree.query(p, k=min(3, n))
    exact = need[np.asarray(idx).reshape(m, -1)].min(axis=1)
    assert np.array_equal(_required(centres, need, MARGIN, tree, p), exact)


@pytest.mark.parametrize("fastest_fails", [False, True])
def test_margin_checked_from_the_fastest_spline_down(monkeypatch, fastest_fails):
    """The spline returned is the fastest that keeps the margin: the checks go fastest first
    and stop at the first pass; a spline that failed its check scores inf."""
    import planner.path.optimise as optimise

    geom, centre = _l_corridor()
    pts, clear = _route(centre, geom)
    scored: list = []
    checked: list = []

    def score(path) -> float:  # the later (stiffer) spline is the faster
        scored.append(path)
        return 10.0 - len(scored)

    def check(path, keep, required) -> bool:
        checked.append(path)
        return not (fastest_fails and len(checked) == 1)

    monkeypatch.setattr(optimise, "keeps_margin", check)
    found = optimise_route(pts, clear, keep_region(geom, MARGIN), score, stiffnesses_m2=(2.0, 32.0))
    assert len(scored) == 2 and found.evaluations == 2
    assert checked[0] is scored[1]
    if fastest_fails:
        assert checked == [scored[1], scored[0]]
        assert found.spline is scored[0] and found.stiffness_m2 == 2.0
        assert found.scores_s == (9.0, math.inf)
    else:
        assert checked == [scored[1]]
        assert found.spline is scored[1] and found.stiffness_m2 == 32.0
        assert found.scores_s == (9.0, 8.0)


def _fista_reference(cor, beta: float, w: float, iterations: int) -> np.ndarray:
    """The band by the textbook FISTA of the module docstring's energy, in numpy: gradient of
    Σ|Δp|²/h + β Σ|Δ²p|²/h³ + w Σ|p − c|² h, step 1/L, projection onto each disc."""
    h, c, r = cor.step_m, cor.centres, cor.radii
    lip = 8.0 / h + 32.0 * beta / h**3 + 2.0 * w * h

    def project(p):
        off = p - c
        d = np.hypot(*off.T)
        return c + off * np.where(d > r, r / np.maximum(d, 1e-300), 1.0)[:, None]

    x = project(c.copy())
    y, t = x.copy(), 1.0
    for _ in range(iterations):
        g = np.zeros_like(y)
        d1 = np.diff(y, axis=0) * (2.0 / h)
        g[:-1] -= d1
        g[1:] += d1
        d2 = np.diff(y, n=2, axis=0) * (2.0 * beta / h**3)
        g[:-2] += d2
        g[1:-1] -= 2.0 * d2
        g[2:] += d2
        g += 2.0 * w * h * (y - c)
        x_new = project(y - g / lip)
        t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        y = x_new + (t - 1.0) / t_new * (x_new - x)
        x, t = x_new, t_new
    return x


@pytest.mark.parametrize(("beta", "weight"), [(0.0, 0.0), (2.0, 0.0), (32.0, 3.0)])
def test_band_is_the_textbook_fista(beta, weight):
    geom, centre = _l_corridor()
    pts, clear = _route(centre, geom)
    cor = corridor(pts, clear, MARGIN + RESERVE_EXTRA_M)
    band = relax_band(cor, beta, weight, iterations=150)
    np.testing.assert_allclose(band, _fista_reference(cor, beta, weight, 150), rtol=0, atol=1e-9)
