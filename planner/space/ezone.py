"""Localisation error σ(p), the E-zone and the useful territory (DESIGN §4.2, the seed's ref. [4]).

σ(p): the markers visible from p (within ``SensorModel.max_range_m``, line of sight inside the
boundary and not through an obstacle's interior; grazing a face is allowed) each give a range and a
bearing measurement. Their Fisher information about the position p is

    I(p) = Σ_i  u_i u_iᵀ / σ_r²  +  v_i v_iᵀ / (σ_b² d_i²)

with d_i the distance, u_i the unit vector to marker i and v_i ⟂ u_i. The error is
σ(p) = k·√λmax(I⁻¹) = k / √λmin(I); with fewer than ``min_markers`` visible markers, or a
singular I, σ = ∞. A map without any markers has σ = ``constant_error_m`` everywhere.

E-zone = {σ(p) > required precision} ∪ {p closer than R + σ(p) to an obstacle or the boundary},
R = the vehicle's circumradius (heading-free swept radius). Territory = boundary − E-zone.

Evaluation: where σ is constant (no markers) the clearance part is an exact erosion of the free
space by R + σ. Where σ varies it is sampled on the nodes of a grid (``grid_resolution_m``),
evaluated in compact groups of nodes (the markers in range and the edges their sight lines may
meet found once per group, so the cost per sight line does not grow with the map); a
cell is bad if σ at any of its corners in the free space exceeds the precision (or it has none);
good cells are put into ``clearance_levels`` σ classes (precision·j/n, j = 1..n) by their largest
corner σ, and each class keeps only the free space eroded by R + (the class's upper σ) — a
conservative treatment (σ is rounded up, never down, and a smaller σ field never yields a smaller
territory). Every erosion uses a radius enlarged for the polygonal approximation of arcs, so the
territory is never closer than R + σ to an obstacle (only farther). The classes are assembled per
tile of at most ``TILE_CELLS`` cells a side, each with the free space within the erosions' reach,
which gives the same territory as map-wide pieces at a cost ∝ area.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import shapely
from scipy.spatial import cKDTree

from dynamics import Vehicle
from planner.maps.errors import MapSizeError
from planner.maps.grid import mask_to_polygons, polygon_parts, polygonal
from planner.maps.model import LocalisationSettings, Map
from planner.space.sightlines import (
    CLEAR,
    EPS_M,
    UNSURE,
    edge_tree,
    edges_in_boxes,
    ring_edges,
    screen_kernel,
)

QUAD_SEGS = 8
#: Where σ varies the territory is assembled in tiles of at most this many σ cells a side
#: (128 m at the default 0.5 m): large enough that the per-tile overhead stays small.
TILE_CELLS = 256
#: Grid maps with cells up to this size (m) have their outline simplified by one cell by default.
FINE_GRID_M = 0.05
# Points per vectorised visibility batch; bounds memory on large grids (each point pairs with
# the markers in sensor range, tens on a dense marker layout).
_POINT_BATCH = 10_000
#: Points are evaluated in square groups of this many sensor ranges a side (``_groups``): the
#: markers near a group are then in range of ~1/3 of its points, and a group's sight lines
#: meet ~half the edges of their markers' whole range boxes.
_GROUP_RANGES = 1.5
#: ... and of at least this many points on average where they are sparse (per-group overhead).
_GROUP_POINTS = 500
#: Point × candidate distances computed at once (memory of the pair search).
_PAIR_CELLS = 1_000_000

__all__ = [
    "LocalisationSettings",
    "SigmaGrid",
    "Territory",
    "erode",
    "localisation_error",
    "territory",
]


def erode(geometry: shapely.Geometry, radius_m: float) -> shapely.Geometry:
    """Points of ``geometry`` at distance ≥ ``radius_m`` from its complement (conservative).

    The buffer's arcs are polygons inscribed in the true circle; the radius is enlarged by
    1/cos(π / (4·QUAD_SEGS)) so they circumscribe it and the result never reaches closer than
    ``radius_m`` to the complement.
    """
    if radius_m <= 0:
        return geometry
    grown = radius_m / math.cos(math.pi / (4 * QUAD_SEGS)) + 1e-9
    return shapely.buffer(geometry, -grown, quad_segs=QUAD_SEGS)


#: Obstacles are shrunk by this much (m) for line-of-sight tests, so a sight line that only grazes a
#: face (e.g. to a reflector mounted on it) is not blocked, while one through the interior is.
GRAZE_TOLERANCE_M = 1e-7


@dataclass(frozen=True, eq=False)
class _SightBlockers:
    boundary: shapely.Polygon
    tree: shapely.STRtree | None
    #: ``sightlines.ring_edges`` of the boundary and the shrunk obstacles: ends, boundary flags
    ends: np.ndarray
    flags: np.ndarray
    #: ``sightlines.edge_tree`` of ``ends``
    edges: shapely.STRtree
    markers: np.ndarray
    range_m: float

    @classmethod
    def of(cls, m: Map) -> _SightBlockers:
        boundary = shapely.Polygon(m.boundary)
        shapely.prepare(boundary)
        shrunk = np.zeros(0, dtype=object)
        if m.obstacles:
            shrunk = shapely.buffer(
                np.asarray(m.obstacles, dtype=object), -GRAZE_TOLERANCE_M, join_style="mitre"
            )
        ends, flags = ring_edges(boundary, shrunk)
        tree = shapely.STRtree(shrunk) if len(shrunk) else None
        return cls(boundary, tree, ends, flags, edge_tree(ends), m.marker_xy, m.sensor.max_range_m)

    @cached_property
    def near(self) -> tuple:
        """Per marker, the edges within its range box (CSR, ``sightlines.edges_in_boxes``), with
        ``ends`` and ``flags``: the last arguments of ``screen_kernel``."""
        r = self.range_m + EPS_M
        ptr, ids = edges_in_boxes(self.edges, np.column_stack([self.markers - r, self.markers + r]))
        return ptr, ids, self.ends, self.flags

    def inside(self, points: np.ndarray, in_free_space: bool = False) -> np.ndarray:
        """Points in the boundary and outside every shrunk obstacle (Shape (P, 2) -> (P,)).

        ``in_free_space``: the points are known to be in the map's free space (boundary minus
        the obstacles' union, edges included), so none is in an obstacle's interior, and the
        shrunk obstacles lie ``GRAZE_TOLERANCE_M`` inside theirs — far beyond rounding: only
        the boundary is tested (the obstacles' test was ∝ points × √edges on a large map).
        """
        # the boundary is a closed polygon: covering a point is intersecting it
        ok = shapely.intersects_xy(self.boundary, points[:, 0], points[:, 1])
        if self.tree is not None and not in_free_space:
            blockers = shapely.union_all(self.tree.geometries)
            shapely.prepare(blockers)
            ok &= ~shapely.intersects_xy(blockers, points[:, 0], points[:, 1])
        return ok

    def visible_exact(self, points: np.ndarray, markers: np.ndarray) -> np.ndarray:
        """GEOS: line of sight from points[k] to markers[k] (both Shape (P, 2)) inside the
        boundary and not through an obstacle's interior. Shape (P,) bool."""
        segs = shapely.linestrings(np.stack([points, markers], axis=1))
        ok = shapely.covers(self.boundary, segs)
        if self.tree is not None:
            blocked, _ = self.tree.query(segs, predicate="intersects")
            ok[blocked] = False
        return ok

    def visible(
        self, points: np.ndarray, marker_ids: np.ndarray, markers: np.ndarray, inside: np.ndarray
    ) -> np.ndarray:
        """``visible_exact`` of points[k] → markers[marker_ids[k]], with the compiled screen
        (planner.sightlines) first; ``inside``: :meth:`inside` of each point. Shape (P,) bool."""
        ptr, ids = self.near[:2]
        return self._decide(points, markers[marker_ids], marker_ids, ptr, ids, inside)

    def visible_in_group(
        self,
        points: np.ndarray,
        pairs: tuple[np.ndarray, np.ndarray],
        markers: np.ndarray,
        inside: np.ndarray,
    ) -> np.ndarray:
        """:meth:`visible`, the same verdicts, for the pairs (point ids, marker ids; Shape (P,)
        each) of a compact group of ``points`` (Shape (N, 2)) with the markers ``markers``
        (Shape (K, 2)); ``inside``: :meth:`inside` of each pair's point. Each line's edges are
        those meeting the box around the group and its marker — a superset of those meeting
        the line's box, the only ones whose verdict is not CLEAR — found once per marker for
        the group (fewer than the marker's whole range box holds). Shape (P,) bool."""
        ip, jm = pairs
        pad = 10 * EPS_M
        lo, hi = points.min(axis=0) - pad, points.max(axis=0) + pad
        boxes = np.column_stack([np.minimum(lo, markers - pad), np.maximum(hi, markers + pad)])
        ptr, ids = edges_in_boxes(self.edges, boxes)
        return self._decide(points[ip], markers[jm], jm, ptr, ids, inside)

    def _decide(
        self,
        points: np.ndarray,
        q: np.ndarray,
        lists: np.ndarray,
        ptr: np.ndarray,
        ids: np.ndarray,
        inside: np.ndarray,
    ) -> np.ndarray:
        """Screen points[k] → q[k] against the edges of list ``lists[k]`` (CSR ``ptr``,
        ``ids``), GEOS for the lines the screen is unsure of. Shape (P,) bool."""
        verdict = screen_kernel(points, q, lists, ptr, ids, self.ends, self.flags)
        ok = (verdict == CLEAR) & inside
        unsure = np.flatnonzero(verdict == UNSURE)
        if len(unsure):
            ok[unsure] = self.visible_exact(points[unsure], q[unsure])
        return ok


def _marker_noise(m: Map) -> tuple[np.ndarray, np.ndarray]:
    """Per-marker information weights 1/σ_r² and 1/σ_b² (0 where not measured). Shape (M,) each."""
    w_r, w_b = [], []
    for k in m.markers:
        sr = k.range_sigma_m if k.range_sigma_m is not None else m.sensor.range_sigma_m
        sb = k.bearing_sigma_rad if k.bearing_sigma_rad is not None else m.sensor.bearing_sigma_rad
        w_r.append(0.0 if sr is None else 1.0 / sr**2)
        w_b.append(0.0 if sb is None else 1.0 / sb**2)
    return np.array(w_r), np.array(w_b)


def _groups(points: np.ndarray, range_m: float) -> list[np.ndarray]:
    """Indices of ``points`` (Shape (N, 2)) in compact groups: by the square of side
    ``_GROUP_RANGES`` × ``range_m`` (larger where points are sparse) they fall in, split into
    runs of at most ``_POINT_BATCH``; ascending within a group. The markers in range of a group
    and the edges its sight lines may meet are then few and found once for the group, so the
    work per point stays the same however large the map (a strip of the whole map's width
    touched markers and edges in proportion to that width)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    area = float(np.prod(np.maximum(hi - lo, 1e-9)))
    side = max(_GROUP_RANGES * range_m, math.sqrt(area * _GROUP_POINTS / len(points)))
    cell = np.floor((points - lo) / side).astype(np.int64)
    key = cell[:, 1] * (int(cell[:, 0].max()) + 1) + cell[:, 0]
    order = np.argsort(key, kind="stable")
    cuts = np.flatnonzero(np.diff(key[order])) + 1
    out = []
    for group in np.split(order, cuts):
        out.extend(group[k : k + _POINT_BATCH] for k in range(0, len(group), _POINT_BATCH))
    return out


def _pairs_in_range(
    points: np.ndarray, markers: np.ndarray, marker_tree: cKDTree, range_m: float
) -> tuple[np.ndarray, ...]:
    """(point, candidate) index pairs with 0 < distance <= range_m, by point then marker, the
    candidates' marker ids (ascending: the pairs' markers are ``cand[jc]``), and each pair's
    offset to its marker and distance (m).

    Returns:
        ``(ip, jc, cand, dx, dy, d)``: Shape (P,) each but ``cand`` (C,).

    The candidates are the markers within range of the points' box (one k-d tree query for
    the group; cost ∝ pairs for a compact group, see ``_groups``). A squared distance with a
    wide margin (1e-9 relative, far beyond its rounding) screens the point × candidate table,
    and only the pairs it keeps (about a quarter) get the distance itself, which the range
    test and the information sums then share: they see the same numbers.
    """
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (lo + hi)
    reach = range_m + 0.5 * float(np.hypot(*(hi - lo)))
    cand = np.sort(
        np.asarray(
            marker_tree.query_ball_point(centre, reach * (1.0 + 1e-9) + 1e-9), dtype=np.int64
        )
    )
    if cand.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, cand, np.zeros(0), np.zeros(0), np.zeros(0)
    mx, my = markers[cand, 0], markers[cand, 1]
    near2 = (range_m * (1.0 + 1e-9)) ** 2
    out: list[list[np.ndarray]] = [[], [], [], [], []]
    step = max(1, _PAIR_CELLS // len(cand))
    for start in range(0, len(points), step):
        p = points[start : start + step]
        dx_all, dy_all = mx - p[:, 0, None], my - p[:, 1, None]
        ip, jc = np.nonzero(dx_all * dx_all + dy_all * dy_all <= near2)  # by point, then marker
        dx, dy = dx_all[ip, jc], dy_all[ip, jc]
        d = np.hypot(dx, dy)
        keep = (d <= range_m) & (d > 1e-9)
        for acc, part in zip(
            out, (ip[keep] + start, jc[keep], dx[keep], dy[keep], d[keep]), strict=True
        ):
            acc.append(part)
    ip, jc, dx, dy, d = (np.concatenate(acc) for acc in out)
    return ip, jc, cand, dx, dy, d


def fisher_information(
    m: Map, points: np.ndarray, in_free_space: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Fisher information of the visible markers' range and bearing readings about each point.

    Args:
        points: map-frame positions (m). Shape (N, 2).
        in_free_space: every point is known to be in ``m.free_space`` (the σ grid's nodes).

    Returns:
        (info, n_visible): info = (I_xx, I_xy, I_yy) in 1/m², Shape (N, 3); visible counts, (N,).
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    n = points.shape[0]
    info = np.zeros((n, 3))
    count = np.zeros(n, dtype=np.int64)
    if not m.markers or n == 0:
        return info, count
    mk = m.marker_xy
    w_r, w_b = _marker_noise(m)
    rng = m.sensor.max_range_m
    blockers = _SightBlockers.of(m)
    inside = blockers.inside(points, in_free_space)
    marker_tree = cKDTree(mk)
    for rows in _groups(points, rng):
        p = points[rows]
        ip, jc, cand, dx, dy, d = _pairs_in_range(p, mk, marker_tree, rng)
        if ip.size == 0:
            continue
        vis = blockers.visible_in_group(p, (ip, jc), mk[cand], inside[rows][ip])
        ip, im, dx, dy, d = ip[vis], cand[jc[vis]], dx[vis], dy[vis], d[vis]
        ux, uy = dx / d, dy / d
        wr, wb = w_r[im], w_b[im] / d**2
        # Range information along u, bearing information along v = (-uy, ux).
        ixx = wr * ux * ux + wb * uy * uy
        ixy = (wr - wb) * ux * uy
        iyy = wr * uy * uy + wb * ux * ux
        # each point is in one group: its sums are its pairs' in marker order
        info[rows, 0] = np.bincount(ip, ixx, minlength=len(p))
        info[rows, 1] = np.bincount(ip, ixy, minlength=len(p))
        info[rows, 2] = np.bincount(ip, iyy, minlength=len(p))
        count[rows] = np.bincount(ip, minlength=len(p))
    return info, count


def localisation_error(
    m: Map,
    points: np.ndarray,
    settings: LocalisationSettings | None = None,
    in_free_space: bool = False,
) -> np.ndarray:
    """σ(p) = k·√λmax of the position covariance at each point (m), ∞ where too few markers.

    Args:
        m: the map (markers, sensor, obstacles blocking the line of sight).
        points: map-frame positions (m). Shape (N, 2).
        settings: k and the constant error used when the map has no markers; default the map's.
        in_free_space: every point is known to be in ``m.free_space`` (``fisher_information``).

    Returns:
        σ in metres. Shape (N,).
    """
    settings = settings or m.localisation or LocalisationSettings()
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if not np.isfinite(points).all():
        raise ValueError("points must be finite map-frame coordinates in metres")
    if not m.markers:
        return np.full(points.shape[0], settings.constant_error_m)
    info, count = fisher_information(m, points, in_free_space)
    a, b, c = info[:, 0], info[:, 1], info[:, 2]
    lam_min = 0.5 * (a + c) - np.sqrt(0.25 * (a - c) ** 2 + b**2)
    scale = np.maximum(a + c, 1e-300)
    usable = (count >= m.sensor.min_markers) & (lam_min > 1e-12 * scale)
    sigma = np.full(points.shape[0], np.inf)
    sigma[usable] = settings.confidence_k / np.sqrt(lam_min[usable])
    return sigma


@dataclass(frozen=True, eq=False)
class SigmaGrid:
    """σ sampled on grid nodes.

    Attributes:
        x_m: node x coordinates, ascending. Shape (nx,).
        y_m: node y coordinates, ascending. Shape (ny,).
        sigma_m: σ at the nodes (m); inf where too few markers are visible, NaN at nodes
            outside the free space (σ is not defined there). Shape (ny, nx).
    """

    x_m: np.ndarray
    y_m: np.ndarray
    sigma_m: np.ndarray


@dataclass(frozen=True, eq=False)
class Territory:
    """Where the vehicle's mass centre S may be, and why the rest may not.

    Attributes:
        geometry: the useful territory (Polygon or MultiPolygon, metres).
        ezone: the E-zone inside the boundary (boundary − geometry).
        ezone_localisation: the part where σ exceeds the required precision.
        obstacles: union of the map's obstacles.
        boundary: the map's boundary.
        swept_radius_m: R, the vehicle's heading-free swept radius (m).
        settings: the localisation settings used.
        sigma_grid: σ on the evaluation grid (``None`` for maps without markers).
        keepouts: union of the map's keep-out zones (site rules; empty when none), reported
            apart from the obstacles although they join the E-zone alike.

    Thread safety: the geometries are GEOS prepared geometries, which are not safe to query
    from two threads at once (their lazy indexes and the line predicates' scratch state are
    shared, libgeos/geos#825; shapely releases the GIL around them and the process crashes).
    Threads sharing a territory hold ``exclusive()`` while they query it; ``plan_prepared``
    does.
    """

    geometry: shapely.Polygon | shapely.MultiPolygon
    ezone: shapely.Polygon | shapely.MultiPolygon
    ezone_localisation: shapely.Polygon | shapely.MultiPolygon
    obstacles: shapely.Geometry
    boundary: shapely.Polygon
    swept_radius_m: float
    settings: LocalisationSettings
    sigma_grid: SigmaGrid | None = None
    keepouts: shapely.Geometry = field(default_factory=shapely.Polygon)
    _lock: threading.RLock = field(
        default_factory=threading.RLock, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        # Point queries (locate, contains) come one by one from the router: prepare once.
        for geom in (self.geometry, self.obstacles, self.ezone_localisation):
            shapely.prepare(geom)

    def exclusive(self) -> threading.RLock:
        """A re-entrant lock (a context manager): hold it while these geometries are queried."""
        return self._lock

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("_lock", None)
        return state

    def __setstate__(self, state: dict) -> None:
        # Territories pickled before the lock existed load the same way.
        self.__dict__.update(state)
        object.__setattr__(self, "_lock", threading.RLock())

    @property
    def area_m2(self) -> float:
        """Area of the territory (m²)."""
        return float(self.geometry.area)

    @cached_property
    def n_components(self) -> int:
        """Number of connected pieces of the territory."""
        return len(polygon_parts(self.geometry))

    @cached_property
    def narrowest_passage_m(self) -> float:
        """Width (m) of the territory's narrowest passage for S: the smallest erosion diameter
        that closes one — a piece splits, or a strip between two holes (e.g. an aisle between
        racks) vanishes; dead ends and whole small pieces vanishing do not count. Without any
        passage: the widest piece's inscribed diameter; 0 when the territory is empty. The
        free-space corridor there is this + 2·(R + σ) wide. A 12-step scan refined by bisection
        (±1 cm): a passage that closes and reopens between scan steps can be missed."""
        return _narrowest_passage(self.geometry)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """True where a point (Shape (N, 2), m) is in the territory (edges included). Shape (N,)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        return shapely.intersects_xy(self.geometry, points[:, 0], points[:, 1])

    def locate(self, x: float, y: float) -> str:
        """Why (x, y) is (not) usable: ``ok``, ``outside_map``, ``in_obstacle``,
        ``in_ezone_localisation`` (σ too large there) or ``in_ezone_clearance`` (closer than R + σ
        to an obstacle or the boundary)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError("locate needs finite x, y in metres")
        if shapely.intersects_xy(self.geometry, x, y):
            return "ok"
        if not shapely.intersects_xy(self.boundary, x, y):
            return "outside_map"
        if shapely.intersects_xy(self.obstacles, x, y) and not shapely.intersects_xy(
            self.obstacles.boundary, x, y
        ):
            return "in_obstacle"
        if shapely.intersects_xy(self.ezone_localisation, x, y):
            return "in_ezone_localisation"
        return "in_ezone_clearance"

    def nearest_valid(self, x: float, y: float) -> tuple[float, float]:
        """The territory point nearest to (x, y), a millimetre inside its edge (m).

        Raises:
            ValueError: the territory is empty.
        """
        if self.geometry.is_empty:
            raise ValueError("the territory is empty: no valid position exists on this map")
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError("nearest_valid needs finite x, y in metres")
        target = shapely.Point(x, y)
        if self.geometry.covers(target):
            return (float(x), float(y))
        inner = shapely.buffer(self.geometry, -1e-3, quad_segs=2)
        source = inner if not inner.is_empty else self.geometry
        nearest = shapely.shortest_line(source, target).coords[0]
        return (float(nearest[0]), float(nearest[1]))


def _passage_closed(
    eroded: shapely.Geometry, components: list[shapely.Polygon], holes0: np.ndarray
) -> bool:
    """True when eroding closed a passage: some surviving component split into pieces or changed
    its number of holes (a strip between two holes vanished, or a thin membrane opened a hole).
    Components that vanish entirely (slivers, small rooms) do not count."""
    pieces = polygon_parts(eroded)
    if not pieces:
        return False
    tree = shapely.STRtree(components)
    points = shapely.point_on_surface(np.asarray(pieces, dtype=object))
    idx_piece, owner = tree.query(points, predicate="within")
    n = len(components)
    count = np.bincount(owner, minlength=n)
    holes = np.bincount(owner, weights=[len(pieces[i].interiors) for i in idx_piece], minlength=n)
    alive = count > 0
    return bool((count[alive] >= 2).any() or (holes[alive] != holes0[alive]).any())


def _narrowest_passage(geometry: shapely.Geometry, tol_m: float = 0.01, scan: int = 12) -> float:
    """Smallest diameter w at which eroding by w/2 closes a passage (see ``_passage_closed``);
    with no passage at all, the widest component's inscribed diameter."""
    components = polygon_parts(geometry)
    if not components:
        return 0.0
    holes0 = np.array([len(c.interiors) for c in components], dtype=float)
    simple = shapely.simplify(geometry, tol_m / 4)
    widest = 2.0 * shapely.maximum_inscribed_circle(simple, tol_m / 4).length

    def closed(w: float) -> bool:
        return _passage_closed(shapely.buffer(simple, -w / 2, quad_segs=4), components, holes0)

    lo, hi = 0.0, None
    for k in range(1, scan + 1):
        w = widest * k / (scan + 1)
        if closed(w):
            hi = w
            break
        lo = w
    if hi is None:
        return widest
    while hi - lo > tol_m:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if closed(mid) else (mid, hi)
    return 0.5 * (lo + hi)


def _sigma_grid(m: Map, settings: LocalisationSettings) -> SigmaGrid:
    xmin, ymin, xmax, ymax = m.boundary.bounds
    res = settings.grid_resolution_m
    nx = int(math.ceil((xmax - xmin) / res)) + 1
    ny = int(math.ceil((ymax - ymin) / res)) + 1
    if nx * ny > m.limits.max_cells:
        raise MapSizeError(
            f"the σ grid at {res} m would have {nx} × {ny} nodes, over the limit of "
            f"{m.limits.max_cells}; raise localisation.grid_resolution_m"
        )
    x = xmin + res * np.arange(nx)
    y = ymin + res * np.arange(ny)
    xx, yy = np.meshgrid(x, y)
    # σ is defined where S could be: nodes in the free space (edges included); NaN elsewhere.
    sigma = np.full(xx.shape, np.nan)
    inside = _nodes_in(m.free_space, x, y)
    pts = np.column_stack([xx[inside], yy[inside]])
    sigma[inside] = localisation_error(m, pts, settings, in_free_space=True)
    return SigmaGrid(x, y, sigma)


def _nodes_in(geometry: shapely.Geometry, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``shapely.intersects_xy(geometry, xx, yy)`` on the grid of nodes ``x`` × ``y`` (m,
    Shape (nx,), (ny,)): the same verdicts, Shape (ny, nx), found per block of ``TILE_CELLS``
    nodes a side against only the rings that reach the block.

    GEOS's point-in-area index examines every edge that a node's row crosses, ∝ the map's
    width, so one map-wide test cost ∝ area^1.5 (x16 → x64 the example: 5x the time for 4x
    the nodes). A polygonal geometry is a set of closed rings, and a point's location is
    decided by the parity of its ray's crossings (and contact) with them: a ring whose box
    misses the block's box neither contains nor touches any of its nodes, and its crossings
    with their rays are even (GEOS's orientation tests are exact), so leaving it out changes
    no verdict. The rings kept are the original ones, coordinates untouched (a clipped
    geometry would move the edges it cuts, and a node on one could change sides).
    """
    parts = polygon_parts(geometry)
    ny, nx = len(y), len(x)
    if not parts:
        return np.zeros((ny, nx), dtype=bool)
    if ny <= TILE_CELLS and nx <= TILE_CELLS:
        # the parts are copies: preparing the caller's geometry (a shared Map's cached free
        # space), as intersects_xy on it would, writes into it, and GEOS prepared geometries
        # are not thread-safe (GEOS#825)
        local = polygonal(parts)
        shapely.prepare(local)
        return shapely.intersects_xy(local, *np.meshgrid(x, y))
    rings, part_of = shapely.get_rings(parts, return_index=True)
    bounds = shapely.bounds(rings)
    out = np.zeros((ny, nx), dtype=bool)
    for r0 in range(0, ny, TILE_CELLS):
        for c0 in range(0, nx, TILE_CELLS):
            xb, yb = x[c0 : c0 + TILE_CELLS], y[r0 : r0 + TILE_CELLS]
            meets = (
                (bounds[:, 0] <= xb[-1])
                & (bounds[:, 2] >= xb[0])
                & (bounds[:, 1] <= yb[-1])
                & (bounds[:, 3] >= yb[0])
            )
            kept = np.flatnonzero(meets)  # by part, each part's shell first (its box holds
            # its holes' boxes: a hole that meets the block comes with its shell)
            if kept.size == 0:
                continue
            cuts = np.flatnonzero(np.diff(part_of[kept])) + 1
            polygons = [
                shapely.polygons(rings[g[0]], holes=rings[g[1:]]) for g in np.split(kept, cuts)
            ]
            block = shapely.multipolygons(polygons) if len(polygons) > 1 else polygons[0]
            shapely.prepare(block)
            out[r0 : r0 + TILE_CELLS, c0 : c0 + TILE_CELLS] = shapely.intersects_xy(
                block, *np.meshgrid(xb, yb)
            )
    return out


def territory(
    m: Map,
    vehicle: Vehicle | None = None,
    settings: LocalisationSettings | None = None,
    simplify_tolerance_m: float | None = None,
) -> Territory:
    """The useful territory of map ``m`` for ``vehicle`` (default the seed vehicle).

    Args:
        settings: default the map's own ``localisation``, else ``LocalisationSettings()``.
        simplify_tolerance_m: before eroding, the free-space outline may be simplified
            (Douglas–Peucker, every point moves ≤ tol) and then eroded by tol more, which keeps
            the result conservative (never closer than R + σ to an obstacle) at the cost of up to
            tol of territory. Fine grids' staircase outlines make exact erosion slow (Nav2
            warehouse: ~1 s exact, ~0.1 s with tol = 1 cell). ``None`` (default): one cell for
            maps loaded from grids (``metadata["grid"]``) with cells ≤ ``FINE_GRID_M``, else 0
            (exact).
    """
    vehicle = vehicle or Vehicle()
    settings = settings or m.localisation or LocalisationSettings()
    # R + |ρ|: with a payload offset S is not the centroid (equal to R without one).
    radius = float(vehicle.swept_radius_m)
    free = m.drivable_space
    tol = _default_tolerance(m) if simplify_tolerance_m is None else float(simplify_tolerance_m)
    if not (math.isfinite(tol) and tol >= 0):
        raise ValueError("simplify_tolerance_m must be a finite number of metres >= 0")
    eroding = free
    if tol > 0:
        simplified = shapely.simplify(free, tol)
        if simplified.is_valid and not simplified.is_empty:
            eroding, radius_extra = simplified, tol
        else:
            radius_extra = 0.0
    else:
        radius_extra = 0.0
    # A copy: Territory prepares its obstacles in place under its own lock, and the Map's
    # cached union is shared by every territory made from it.
    obstacles = shapely.from_wkb(shapely.to_wkb(m.obstacle_union))
    keepouts = shapely.union_all(m.keepouts) if m.keepouts else shapely.Polygon()
    sigma_grid = None
    if not m.markers:
        if settings.constant_error_m > settings.required_precision_m:
            geometry = shapely.Polygon()
            ezone_loc = m.boundary
        else:
            geometry = erode(eroding, radius + radius_extra + settings.constant_error_m)
            ezone_loc = shapely.Polygon()
    else:
        sigma_grid = _sigma_grid(m, settings)
        geometry, ezone_loc = _varying_sigma_territory(
            m, eroding, radius + radius_extra, settings, sigma_grid
        )
    geometry = _as_polygonal(geometry)
    ezone = _as_polygonal(shapely.difference(m.boundary, geometry))
    return Territory(
        geometry=geometry,
        ezone=ezone,
        ezone_localisation=_as_polygonal(ezone_loc),
        obstacles=obstacles,
        boundary=m.boundary,
        swept_radius_m=radius,
        settings=settings,
        sigma_grid=sigma_grid,
        keepouts=keepouts,
    )


def _default_tolerance(m: Map) -> float:
    grid = m.metadata.get("grid")
    if isinstance(grid, dict) and isinstance(grid.get("resolution_m"), int | float):
        # Only fine grids have staircases costly to erode; on a coarse one (Moving AI at metres
        # per cell) a one-cell tolerance would close one-cell aisles, and exact erosion is cheap.
        res = float(grid["resolution_m"])
        return res if res <= FINE_GRID_M else 0.0
    return 0.0


def _varying_sigma_territory(
    m: Map,
    free: shapely.Geometry,
    radius: float,
    settings: LocalisationSettings,
    grid: SigmaGrid,
) -> tuple[shapely.Geometry, shapely.Geometry]:
    s = grid.sigma_m
    # A cell takes the worst σ of its corner nodes that lie in the free space (conservative
    # sampling); corners inside obstacles have no σ, and a cell with no free corner counts as bad.
    corners = np.stack([s[:-1, :-1], s[:-1, 1:], s[1:, :-1], s[1:, 1:]])
    defined = ~np.isnan(corners)
    cell = np.where(defined, corners, -np.inf).max(axis=0)
    cell[~defined.any(axis=0)] = np.inf
    good = cell <= settings.required_precision_m
    res = settings.grid_resolution_m
    origin = (float(grid.x_m[0]), float(grid.y_m[0]))
    # mask_to_polygons wants row 0 at the top; the σ grid has y ascending.
    bad_region = mask_to_polygons(np.flipud(~good), res, origin)
    ezone_loc = shapely.intersection(bad_region, m.boundary)
    if not good.any():
        return shapely.Polygon(), ezone_loc
    # Fixed levels (fractions of the precision, not data quantiles) keep the territory monotone:
    # a smaller σ can only lower a cell's level, never raise it.
    n = settings.clearance_levels
    levels = settings.required_precision_m * np.arange(1, n + 1) / n
    level_of = np.where(good, np.searchsorted(levels, cell, side="left"), -1)
    # The level pieces are assembled per tile: unions and intersections of map-wide pieces grew
    # faster than the area (x16 -> x64 the example: 7x the time). An erosion reaches no farther
    # than this (m), so a tile needs the free space only this far around it.
    reach = (radius + float(levels[-1])) / math.cos(math.pi / (4 * QUAD_SEGS)) + res
    h, w = level_of.shape
    tiles = _tiles_with_free_space(free, level_of, (0, h, 0, w), origin, res, reach)
    parts = [
        _tile_territory(local, level_of[r0:r1, c0:c1], (r0, c0), origin, res, radius, levels)
        for (r0, r1, c0, c1), local in tiles
    ]
    return _union_of_touching(parts), ezone_loc


_Cells = tuple[int, int, int, int]


def _cells_box(
    cells: _Cells, origin: tuple[float, float], res: float, grow_m: float = 0.0
) -> shapely.Polygon:
    """The box (m) of σ cells rows r0..r1-1, columns c0..c1-1 (row 0 at the bottom), grown by
    ``grow_m`` on every side."""
    r0, r1, c0, c1 = cells
    ox, oy = origin
    return shapely.box(
        ox + c0 * res - grow_m,
        oy + r0 * res - grow_m,
        ox + c1 * res + grow_m,
        oy + r1 * res + grow_m,
    )


def _tiles_with_free_space(
    free: shapely.Geometry,
    level_of: np.ndarray,
    cells: _Cells,
    origin: tuple[float, float],
    res: float,
    reach_m: float,
) -> list[tuple[_Cells, shapely.Geometry]]:
    """Tiles of at most ``TILE_CELLS`` a side holding good cells (``level_of`` >= 0, Shape
    (H, W), row 0 at the bottom), each with the free space within ``reach_m`` of it. Quadtree
    split, each level clipping its parent's piece, so the clipping costs ∝ vertices · depth."""
    r0, r1, c0, c1 = cells
    if not (level_of[r0:r1, c0:c1] >= 0).any():
        return []
    box = _cells_box(cells, origin, res, reach_m)
    # the root's box holds the whole free space (the σ grid covers the boundary): no clipping
    holds_all = shapely.contains(box, shapely.envelope(free))
    local = free if holds_all else shapely.intersection(free, box)
    if max(r1 - r0, c1 - c0) <= TILE_CELLS:
        return [(cells, local)]
    rm, cm = (r0 + r1) // 2, (c0 + c1) // 2
    out = []
    for sub in ((r0, rm, c0, cm), (r0, rm, cm, c1), (rm, r1, c0, cm), (rm, r1, cm, c1)):
        if sub[0] < sub[1] and sub[2] < sub[3]:
            out += _tiles_with_free_space(local, level_of, sub, origin, res, reach_m)
    return out


def _tile_territory(
    free: shapely.Geometry,
    level_of: np.ndarray,
    corner: tuple[int, int],
    origin: tuple[float, float],
    res: float,
    radius: float,
    levels: np.ndarray,
) -> shapely.Geometry:
    """The territory in one tile: each level's cells (``level_of`` == j, Shape (h, w), row 0 at
    the bottom, the tile's lower-left cell at row, column ``corner``) keep the free space eroded
    by R + that level's σ."""
    tile_origin = (origin[0] + corner[1] * res, origin[1] + corner[0] * res)
    pieces = []
    for j, sigma_j in enumerate(levels):
        mask = level_of == j
        if not mask.any():
            continue
        # mask_to_polygons wants row 0 at the top; the σ grid has y ascending.
        region = mask_to_polygons(np.flipud(mask), res, tile_origin)
        pieces.append(shapely.intersection(erode(free, radius + float(sigma_j)), region))
    return _union_of_touching(pieces)


def _union_of_touching(pieces: list[shapely.Geometry]) -> shapely.Geometry:
    """The union of polygonal ``pieces`` whose interiors are disjoint (they meet along edges:
    the level pieces of a tile, the tiles' territories). Contract: each piece is a valid
    polygonal geometry or a collection of them (nested collections are flattened; line and
    point parts, as an intersection gives, are dropped); an invalid one fails the area check
    below and ``union_all`` raises on it.

    One noding pass over all of them (a zero buffer of their collection) instead of
    ``union_all``'s cascade of pairwise overlays, each re-noding every vertex merged so far:
    that cascade is ∝ vertices · log(pieces), so the map-wide union of the tiles grew faster
    than the area (x16 → x64 the example: 9x the time for 4x the area), and it was the largest
    cost of a tile's own assembly.

    The zero buffer is not robust: its noder is not, and where it fails GEOS retries on a
    coarser grid (1e-5 m at 3e6 m coordinates), which can close a sliver gap between pieces or
    join parts that only nearly touch. So its result is kept only if it passes two checks an
    exact union of interior-disjoint pieces passes: every result vertex is an input vertex
    (their boundaries never cross, so an exact union adds none; a snapped one moves off them:
    x and y checked apart miss a snap onto another piece's vertex), and its area is
    the pieces' summed area to 1e-12 (a filled gap adds area; an invalid piece such as a bowtie,
    whose signed lobes cancel, changes it). Otherwise ``union_all`` (robust overlay) decides;
    on the bench's maps the checks pass and the result is ``union_all``'s, vertex for vertex.
    """
    parts = polygon_parts(np.asarray(pieces, dtype=object))
    if len(parts) < 2:
        return polygonal(parts)
    pieces_gc = shapely.GeometryCollection(parts)
    out = shapely.buffer(pieces_gc, 0.0)
    given, got = shapely.get_coordinates(pieces_gc), shapely.get_coordinates(out)
    total = float(shapely.area(parts).sum())
    exact = abs(out.area - total) <= 1e-12 * total and bool(
        np.isin(got[:, 0] + 1j * got[:, 1], given[:, 0] + 1j * given[:, 1]).all()
    )
    return out if exact else shapely.union_all(parts)


def _as_polygonal(geometry: shapely.Geometry) -> shapely.Polygon | shapely.MultiPolygon:
    return polygonal(polygon_parts(geometry))
