"""Domain calls that run in worker processes (local pool or Dask workers).

Every function here takes and returns plain, picklable data (dicts, bytes, floats, frozen
dataclasses) so it can cross a process boundary; domain exceptions a user caused are returned
(``{"error": {...}}``, or a ``planner.types.Outcome`` for a plan) rather than raised, because
custom exception attributes do not survive pickling reliably.

Each worker process keeps a small cache of prepared maps (territory + weighted skeleton) keyed by
the content hash of map + vehicle + localisation settings, so repeated queries on one map pay only
the per-query work.
"""

from __future__ import annotations

import pickle
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

_CACHE_SIZE = 16
_prepared_cache: OrderedDict[str, Any] = OrderedDict()


def _error(kind: str, detail: str, **extra: Any) -> dict[str, Any]:
    return {"error": {"kind": kind, "detail": detail, **extra}}


def parse_map(obj: dict[str, Any]) -> Any:
    """A ``planner.maps.Map`` from own JSON or GeoJSON (raises ``MapError``)."""
    from planner.maps import map_from_dict

    return map_from_dict(obj)


def vehicle_profile(obj: dict[str, Any] | None) -> Any:
    """The ``VehicleProfile`` of a resolved profile mapping; ``None`` for none (the seed)."""
    if obj is None:
        return None
    from dynamics.profile import profile_from_mapping

    return profile_from_mapping(obj)


def vehicle_ref(obj: dict[str, Any] | None) -> dict[str, str]:
    """``{"name", "content_hash"}`` of a resolved profile mapping (the seed's for ``None``)."""
    from dynamics.profile import seed_profile

    profile = vehicle_profile(obj) or seed_profile()
    return {"name": profile.name, "content_hash": profile.content_hash}


def plan_options(options: dict[str, Any], deadline_s: float | None = None) -> Any:
    """``planner.pipeline.PlanOptions.from_mapping`` (ValueError on an unknown name or a refused
    value, naming it).

    ``deadline_s`` caps the planner's own ``time_budget_s``, so it stops between stages rather
    than running on after the service has answered 504.
    """
    from planner.pipeline import PlanOptions

    opts = dict(options)
    if deadline_s is not None:
        given = opts.get("time_budget_s")
        is_number = isinstance(given, int | float) and not isinstance(given, bool)
        # A budget of the wrong type is left for PlanOptions to refuse with its own message.
        if given is None or (is_number and given > deadline_s):
            opts["time_budget_s"] = float(deadline_s)
    return PlanOptions.from_mapping(opts)


def territory_geojson(territory: Any) -> dict[str, Any]:
    """The useful territory and the E-zone as a GeoJSON FeatureCollection (metres, map frame)."""
    import shapely

    feats = []
    keepouts = getattr(territory, "keepouts", None)  # territories pickled before keep-outs
    layers = (("territory", territory.geometry), ("ezone", territory.ezone), ("keepout", keepouts))
    for role, geom in layers:
        if geom is None or shapely.is_empty(geom):
            continue
        feats.append(
            {
                "type": "Feature",
                "properties": {"role": role, "area_m2": float(shapely.area(geom))},
                "geometry": shapely.geometry.mapping(geom),
            }
        )
    return {
        "type": "FeatureCollection",
        "properties": {
            "area_m2": float(territory.area_m2),
            "n_components": int(territory.n_components),
            "narrowest_passage_m": float(territory.narrowest_passage_m),
            "swept_radius_m": float(territory.swept_radius_m),
        },
        "features": feats,
    }


def _remember(key: str, prepared: Any) -> None:
    _prepared_cache[key] = prepared
    _prepared_cache.move_to_end(key)
    while len(_prepared_cache) > _CACHE_SIZE:
        _prepared_cache.popitem(last=False)


def _prepared(
    key: str, map_json: dict[str, Any], payload: bytes | None, vehicle: Any = None
) -> tuple[Any, bool]:
    """The prepared map for ``key``: from this process's cache, the stored payload, or computed.

    Returns (prepared, computed_here).
    """
    if key in _prepared_cache:
        _prepared_cache.move_to_end(key)
        return _prepared_cache[key], False
    if payload is not None:
        try:
            # The payload was pickled by this service and read back from its own database.
            prepared = pickle.loads(payload)  # noqa: S301
        except (pickle.UnpicklingError, EOFError, ImportError, AttributeError, TypeError):
            # Pickled by an older release whose classes moved or changed (planner.plan became
            # planner.pipeline): prepare again, and the caller stores the new one over it.
            prepared = None
        if prepared is not None:
            _remember(key, prepared)
            return prepared, False
    from planner.maps import LocalisationSettings
    from planner.pipeline import footprint_vehicle, prepare_map

    m = parse_map(map_json)
    profile = vehicle_profile(vehicle)
    prepared = prepare_map(
        m, footprint_vehicle(profile and profile.vehicle), m.localisation or LocalisationSettings()
    )
    _remember(key, prepared)
    return prepared, True


def prepared_record(prepared: Any) -> dict[str, Any]:
    """What the store keeps for a prepared map: pickle + territory and graph GeoJSON."""
    from planner.graph.graph_io import graph_to_geojson

    graph = (
        graph_to_geojson(prepared.graph)
        if prepared.graph is not None
        else {"type": "FeatureCollection", "features": []}
    )
    return {
        "payload": pickle.dumps(prepared, protocol=pickle.HIGHEST_PROTOCOL),
        "territory_geojson": territory_geojson(prepared.territory),
        "graph_geojson": graph,
    }


def prepare_task(
    key: str, map_json: dict[str, Any], vehicle: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Compute (or fetch) the prepared map for ``vehicle``'s footprint; its storable record."""
    from planner.maps import MapError

    try:
        prepared, _ = _prepared(key, map_json, None, vehicle)
    except MapError as exc:
        return _error("map", str(exc))
    return {"prepared": prepared_record(prepared)}


@dataclass(frozen=True)
class PlanReply:
    """What ``plan_task`` returns: how the query ended, the prepared map's storable record
    when this task computed it (else ``None``), and whether the plan is one of the map's stored
    plans (``planner.plan_cache``: what every later identical query gets)."""

    outcome: Any  # planner.types.Outcome
    prepared: dict[str, Any] | None = None
    stored: bool = False


def plan_task(
    key: str,
    map_json: dict[str, Any],
    payload: bytes | None,
    start: dict[str, float],
    goal: dict[str, float],
    options: dict[str, Any],
    deadline_s: float | None = None,
    deadline_at_s: float | None = None,
    vehicle: dict[str, Any] | None = None,
) -> PlanReply:
    """Plan one query → a ``PlanReply`` whose outcome is the plan or why there is none.

    Args:
        vehicle: a resolved vehicle profile mapping (``VehicleProfile.to_mapping``); ``None``
            plans for the seed vehicle. The prepared map must be its footprint's.
        deadline_s: compute budget (s) counted from when this task starts running (a batch
            item's budget: time spent waiting for a worker is not charged).
        deadline_at_s: absolute deadline, ``time.time()`` epoch seconds (a request's: the
            instant the service answers 504). Already past when the task starts, the timeout
            outcome comes back at once and nothing is computed; otherwise the planner's budget
            is the time that remains. Comparable across the processes of one host (and across
            hosts whose clocks are synchronised, e.g. Dask workers under NTP).
    """
    from planner.maps import MapError
    from planner.pipeline import is_stored, plan_outcome
    from planner.types import Outcome, Pose

    t0 = time.perf_counter()
    started = time.time()
    ends = (deadline_at_s, None if deadline_s is None else started + deadline_s)
    end_s = min((t for t in ends if t is not None), default=None)
    if end_s is not None and started >= end_s:
        # The request waited in the pool queue past its deadline; its client has its 504.
        return PlanReply(
            Outcome.of_timeout("the deadline had passed when a worker became free for it")
        )
    try:
        opts = plan_options(options, deadline_s)
        profile = vehicle_profile(vehicle)
        if profile is not None:
            opts = replace(opts, vehicle=profile)
        prepared, computed = _prepared(key, map_json, payload, vehicle)
    except MapError as exc:
        return PlanReply(Outcome("invalid_map", str(exc)))
    except ValueError as exc:
        return PlanReply(Outcome("invalid_options", str(exc)))
    if end_s is not None:
        remaining_s = end_s - time.time()
        if remaining_s <= 0:
            return PlanReply(Outcome.of_timeout("the deadline passed while the map was loaded"))
        budget_s = (
            remaining_s if opts.time_budget_s is None else min(opts.time_budget_s, remaining_s)
        )
        # The callback holds the planner to the absolute instant itself, not to a budget that
        # starts whenever plan_prepared happens to begin.
        opts = replace(opts, time_budget_s=budget_s, deadline=lambda: time.time() >= end_s)
    start_p = Pose(start["x"], start["y"], start.get("yaw", 0.0))
    goal_p = Pose(goal["x"], goal["y"], goal.get("yaw", 0.0))
    # A fleet repeats its station-to-station queries: the map's verified plans answer them
    # (only plans no budget cut short are stored; planner.plan_cache).
    outcome = plan_outcome(prepared, start_p, goal_p, opts, reuse=True)
    stored = outcome.planned and is_stored(prepared, start_p, goal_p, opts)
    if outcome.result is not None:
        result = {**outcome.result, "compute_time_s": time.perf_counter() - t0}
        outcome = replace(outcome, result=result)
    record = prepared_record(prepared) if computed and outcome.planned else None
    return PlanReply(outcome, record, stored)


def map_summary(m: Any) -> dict[str, Any]:
    """What a map listing shows: boundary bounds (m) and counts."""
    return {
        "bounds_m": [float(v) for v in m.boundary.bounds],
        "n_obstacles": len(m.obstacles),
        "n_markers": len(m.markers),
    }


def _map_record(m: Any, source_format: str) -> dict[str, Any]:
    from planner.maps import map_content_hash, map_to_json

    return {
        "map": {
            "name": m.name,
            "content_hash": map_content_hash(m),
            "source_format": source_format,
            "map_json": map_to_json(m),
            "summary": map_summary(m),
        }
    }


def ingest_json(data: bytes) -> dict[str, Any]:
    """Parse an own-JSON or GeoJSON map body → storable record, or a map error."""
    from planner.maps import MapError, map_from_json_bytes

    try:
        m = map_from_json_bytes(data)
        fmt = "geojson" if b'"FeatureCollection"' in data[:4096] else "json"
        return _map_record(m, fmt)
    except MapError as exc:
        return _error("map", str(exc))


def safe_stem(filename: str | None, default: str = "upload") -> str:
    """A client's file name reduced to a harmless stem: no directories, only [A-Za-z0-9_.-],
    no leading dot, at most 100 characters."""
    import re
    from pathlib import PurePosixPath

    stem = PurePosixPath((filename or "").replace("\\", "/")).stem
    stem = re.sub(r"[^A-Za-z0-9_.\-]+", "_", stem).lstrip(".")[:100]
    return stem or default


def ingest_upload(
    files: dict[str, bytes],
    cell_size_m: float | None,
    name: str | None,
    unknown_is_free: bool,
    stems: dict[str, str] | None = None,
    masks: Any = None,
) -> dict[str, Any]:
    """Parse uploaded map files (``{suffix: bytes}``) → storable record, or a map error.

    ``masks`` (an ``api.mask_upload.MaskUpload``) adds Nav2 filter masks beside a ROS map.

    One of: ``.json``/``.geojson``; ``.map`` (Moving AI, needs ``cell_size_m``); ``.yaml`` with
    ``.pgm`` or ``.png`` (ROS map_server). Files are written to a private temporary directory
    under ``stems`` (``{suffix: safe_stem(...)}``, so the map keeps its file's name) and a ROS
    YAML's ``image`` entry is rewritten to the uploaded image: no client-chosen path ever
    reaches the file system.
    """
    import tempfile

    from api.mask_upload import MaskPartError, with_uploaded_masks
    from planner.maps import MapError, load_map

    stems = {k: safe_stem(v) for k, v in (stems or {}).items()}
    try:
        with tempfile.TemporaryDirectory(prefix="omniplan-upload-") as tmp:
            d = Path(tmp)
            path, fmt = _write_upload(files, d, stems, cell_size_m)
            m = load_map(path, cell_size_m=cell_size_m, unknown_is_free=unknown_is_free)
            if masks is not None and masks.parts:
                if fmt != "ros":
                    return _error("map", "filter mask parts go with a ROS map (yaml + image)")
                m = with_uploaded_masks(m, masks, d)
            if name:
                m = replace(m, name=name)
            return _map_record(m, fmt)
    except (_UploadRefusedError, MapError, MaskPartError) as exc:
        return _error("map", str(exc))
    except RecursionError:
        return _error("map", "the uploaded map is nested too deeply to be a map file")


class _UploadRefusedError(Exception):
    """The uploaded files do not make a map of any accepted format (the message says why)."""


def _write_upload(
    files: dict[str, bytes], d: Path, stems: dict[str, str], cell_size_m: float | None
) -> tuple[Path, str]:
    """Write the uploaded map's files into the directory ``d`` under their safe ``stems`` →
    (the file to load, its format: ``ros``, ``movingai``, ``json`` or ``geojson``).

    Raises:
        _UploadRefusedError: no accepted combination of files, or an unusable ROS YAML.
    """

    def fname(suffix: str) -> str:
        return stems.get(suffix, "upload") + suffix

    if ".yaml" in files or ".yml" in files:
        return _write_ros_upload(files, d, fname), "ros"
    if ".map" in files:
        if cell_size_m is None:
            raise _UploadRefusedError("a Moving AI .map upload needs cell_size_m (metres)")
        path = d / fname(".map")
        path.write_bytes(files[".map"])
        return path, "movingai"
    suffix = ".geojson" if ".geojson" in files else ".json"
    if suffix not in files:
        raise _UploadRefusedError(
            "upload a .json/.geojson map, a Moving AI .map with cell_size_m, "
            "or a ROS .yaml with its .pgm/.png image"
        )
    path = d / fname(suffix)
    path.write_bytes(files[suffix])
    return path, suffix[1:]


def _write_ros_upload(files: dict[str, bytes], d: Path, fname: Callable[[str], str]) -> Path:
    """Write a ROS map_server upload (YAML + one image) with the YAML's ``image`` rewritten to
    the uploaded image's safe name; the YAML's path."""
    import yaml

    images = [s for s in (".pgm", ".png") if s in files]
    if len(images) != 1:
        raise _UploadRefusedError("a ROS map upload needs the YAML and one .pgm or .png")
    try:
        meta = yaml.safe_load(files.get(".yaml", files.get(".yml", b"")))
    except yaml.YAMLError as exc:
        raise _UploadRefusedError(f"the ROS YAML is not valid YAML: {exc}") from None
    except RecursionError:
        raise _UploadRefusedError("the ROS YAML is nested too deeply to be a map file") from None
    if not isinstance(meta, dict):
        raise _UploadRefusedError("the ROS YAML must be a mapping with image, resolution…")
    meta["image"] = fname(images[0])
    (d / fname(images[0])).write_bytes(files[images[0]])
    path = d / fname(".yaml")
    path.write_text(yaml.safe_dump(meta))
    return path


# ---- graph qualification -----------------------------------------------------------------


def qualification_items_task(
    token: str, map_json: dict[str, Any], payload: bytes | None, vehicle: Any = None
) -> dict[str, Any]:
    """The edges and turns of a prepared map's skeleton to qualify (``planner.verify.qualify``)."""
    from planner.maps import MapError
    from planner.verify.qualify import qualification_items

    try:
        prepared, _ = _prepared(token, map_json, payload, vehicle)
    except MapError as exc:
        return _error("map", str(exc))
    if prepared.graph is None:
        return {"items": []}
    return {"items": qualification_items(prepared.graph)}


def qualify_task(
    token: str,
    map_json: dict[str, Any],
    payload: bytes | None,
    item: dict[str, Any],
    options: dict[str, Any],
    vehicle: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Simulate one skeleton edge or junction turn for ``vehicle`` (a resolved profile mapping;
    ``None`` the seed's) on its footprint's prepared map; ``{"result": {...}}`` or an error."""
    from planner.maps import MapError
    from planner.verify.qualify import qualify_item

    try:
        opts = plan_options(options)
        profile = vehicle_profile(vehicle)
        if profile is not None:
            opts = replace(opts, vehicle=profile)
        prepared, _ = _prepared(token, map_json, payload, vehicle)
    except MapError as exc:
        return _error("map", str(exc))
    except ValueError as exc:
        return _error("options", str(exc))
    # The prepared map is shared by this process's threads (PreparedMap.exclusive).
    with prepared.exclusive():
        result = qualify_item(
            prepared.graph,
            prepared.territory.geometry,
            opts.resolve_vehicle(prepared.vehicle),
            item,
            opts.verify_settings(),
        )
    return {"result": result}


def apply_qualification_task(
    token: str,
    map_json: dict[str, Any],
    payload: bytes | None,
    results: list[dict[str, Any]],
    vehicle: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The prepared map with qualified graph weights: new payload and graph GeoJSON."""
    from planner.graph.graph_io import graph_to_geojson
    from planner.verify.qualify import apply_qualification

    prepared, _ = _prepared(token, map_json, payload, vehicle)
    qualified = replace(prepared, graph=apply_qualification(prepared.graph, results))
    return {
        "payload": pickle.dumps(qualified, protocol=pickle.HIGHEST_PROTOCOL),
        "graph_geojson": graph_to_geojson(qualified.graph),
    }


def route_graph_task(
    token: str,
    map_json: dict[str, Any],
    payload: bytes | None,
    fmt: str,
    vehicle: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The prepared map's skeleton as a LIF layout or a Nav2 route graph (``{"graph": doc}``)
    for ``vehicle`` (a resolved profile mapping on its footprint's map; ``None`` the seed)."""
    from datetime import UTC, datetime

    from api.exports import ExportError
    from api.exports.route_graph import export_route_graph
    from planner.maps import MapError

    try:
        prepared, _ = _prepared(token, map_json, payload, vehicle)
        with prepared.exclusive():
            doc = export_route_graph(
                prepared,
                fmt,
                metadata=map_json.get("metadata") or {},
                timestamp=datetime.now(UTC),
                vehicle=vehicle_profile(vehicle),
            )
    except MapError as exc:
        return _error("map", str(exc))
    except ExportError as exc:
        return _error("export", str(exc))
    return {"graph": doc}


def warm_up() -> float:
    """Plan one small query so this process has imported the planner and loaded (or compiled)
    its numba kernels before the first real request; returns the seconds it took."""
    import shapely

    from planner.maps import Map
    from planner.pipeline import PlanOptions, plan_prepared, prepare_map
    from planner.types import Pose

    t0 = time.perf_counter()
    hall = Map(boundary=shapely.box(0.0, 0.0, 12.0, 8.0), name="warm-up")
    prepared = prepare_map(hall)
    plan_prepared(prepared, Pose(2.5, 4.0, 0.0), Pose(9.5, 4.0, 0.0), PlanOptions(k=1))
    return time.perf_counter() - t0
