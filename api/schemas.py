"""Strict request and response models of the HTTP boundary (pydantic; nowhere else).

Requests forbid unknown fields and non-finite numbers; metres and radians in the map frame.
Responses that carry domain JSON (PlanResult, GeoJSON) declare their required members and allow
more, because the domain layer may add fields (DESIGN §5: "add fields freely").
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import types
import typing
from datetime import datetime
from typing import Annotated, Any, Literal, get_args, get_origin

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    create_model,
    model_validator,
)
from pydantic import Strict as StrictMode

from planner.constraints import (
    EXACT_INT,
    field_types,
    json_fields,
    short_repr,
    unknown_fields_error,
)
from planner.pipeline import PlanOptions
from planner.types import Status

Coordinate = Annotated[float, Field(allow_inf_nan=False, ge=-1e7, le=1e7)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class PoseIn(Strict):
    """A pose of the vehicle's mass centre: x, y in metres (map frame), yaw in radians."""

    x: Coordinate
    y: Coordinate
    yaw: Annotated[float, Field(allow_inf_nan=False, ge=-1e3, le=1e3)] = 0.0


def _exact_in_float64(value: Any) -> Any:
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > EXACT_INT:
        raise ValueError(
            f"must be a number of sensible size (|n| <= 2**53), got {short_repr(value)}"
        )
    return value


def _strict(tp: Any) -> Any:
    """``tp`` with pydantic's strict mode on its scalars: lax mode would turn ``"1"`` into 1.0 and
    ``1`` into True, which the core (``planner.constraints``) refuses. Not a model-wide
    ``strict=True``: that would also refuse a JSON array for a tuple and a mapping for a
    dataclass."""
    origin = get_origin(tp)
    if tp in (bool, int, float, str):
        return _strict_scalar(tp, ())
    if origin is Annotated:
        base, *meta = get_args(tp)
        if base in (bool, int, float, str):
            return _strict_scalar(base, tuple(meta))
        return Annotated[(_strict(base), *meta)]
    if origin is typing.Union or origin is types.UnionType:
        return typing.Union[tuple(_strict(a) for a in get_args(tp))]  # noqa: UP007 - built
    if origin is tuple:
        return tuple[tuple(_strict(a) if a is not Ellipsis else a for a in get_args(tp))]
    return tp


def _strict_scalar(tp: type, meta: tuple[Any, ...]) -> Any:
    # The size check comes last: before the bounds it would hide them from the JSON schema.
    if tp is float:  # pydantic would take 10**20 as 1e20; the core refuses it (EXACT_INT)
        return Annotated[(float, StrictMode(), *meta, BeforeValidator(_exact_in_float64))]
    return Annotated[(tp, StrictMode(), *meta)]


def attribute_docs(cls: type) -> dict[str, str]:
    """Each field's entry of the ``Attributes:`` section of ``cls``'s docstring (the house style:
    units in the field docs), one line each."""
    lines = inspect.cleandoc(cls.__doc__ or "").splitlines()
    docs: dict[str, str] = {}
    name = None
    inside = False
    for line in lines:
        if line.strip() == "Attributes:":
            inside = True
            continue
        entry = re.match(r"^ {4}(\w+): (.*)$", line)
        if inside and entry:
            name = entry.group(1)
            docs[name] = entry.group(2)
        elif inside and name and line.startswith(" " * 8):
            docs[name] += " " + line.strip()
        elif inside and line.strip():
            break  # the section ended
    return docs


def options_model(cls: type) -> type[BaseModel]:
    """The request model of a core options dataclass, generated from its fields: each field's
    annotation (its type, range and choices, ``planner.constraints``), default and docstring
    entry; the fields only Python may set are left out. An unknown name is refused with the
    core's message listing the accepted ones."""
    hints, docs, names = field_types(cls), attribute_docs(cls), json_fields(cls)
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}

    def known_names_only(data: Any) -> Any:
        error = isinstance(data, dict) and unknown_fields_error(data, names, "plan option")
        if error:
            raise error
        return data

    fields: dict[str, Any] = {
        name: (_strict(hints[name]), Field(defaults[name], description=docs[name]))
        for name in names
    }
    return create_model(
        cls.__name__,
        __config__=ConfigDict(extra="forbid", allow_inf_nan=False),
        __doc__=inspect.cleandoc(cls.__doc__ or "").split("\n\n")[0],
        __validators__={"known_names_only": model_validator(mode="before")(known_names_only)},
        **fields,
    )


#: ``planner.pipeline.PlanOptions`` as a request model (OpenAPI: every option's type, range and
#: description).
PlanOptionsIn = options_model(PlanOptions)


def set_options(options: BaseModel) -> dict[str, Any]:
    """The options a client gave, as the mapping ``PlanOptions.from_mapping`` takes (defaults
    stay the core's)."""
    return options.model_dump(mode="json", exclude_unset=True)


class PlanRequest(Strict):
    """Body of ``POST /v1/maps/{id}/plans``.

    ``options`` are fields of ``planner.pipeline.PlanOptions`` by name (e.g. ``k``); an unknown name
    is refused with a 422 listing the accepted ones.
    """

    start: PoseIn
    goal: PoseIn
    options: PlanOptionsIn = Field(default_factory=PlanOptionsIn)  # type: ignore[valid-type]
    vehicle: str | dict[str, Any] | None = Field(
        default=None,
        description="A stored vehicle's id (POST /v1/vehicles) or an inline vehicle profile "
        "{name, vehicle, payload, limits}; the seed vehicle when absent",
    )


class VehicleOut(Open):
    """A stored vehicle profile: the resolved profile and its derived figures."""

    id: str
    name: str
    content_hash: str
    profile: dict[str, Any]
    figures: dict[str, Any]


class VehicleSummary(Open):
    id: str
    name: str
    content_hash: str
    created_at: datetime


class VehicleList(Strict):
    items: list[VehicleSummary]


class MapCreated(Open):
    id: str
    name: str
    content_hash: str


class MapSummary(Open):
    """A stored map without its geometry (what listings return)."""

    id: str
    name: str
    content_hash: str
    source_format: str
    created_at: datetime
    bounds_m: list[float] = Field(description="[min_x, min_y, max_x, max_y] of the boundary, m")
    n_obstacles: int
    n_markers: int


class MapInfo(MapSummary):
    """A stored map with its GeoJSON and graph-qualification state."""

    map: dict[str, Any] | None = Field(
        description="The map as a GeoJSON FeatureCollection (metres, rounded to 1 mm); null "
        "with ?geometry=false"
    )
    qualification: dict[str, Any] | None = Field(
        default=None,
        description="Summary of the last graph qualification; null while the weights are "
        "quasi-static",
    )


class MapList(Strict):
    items: list[MapSummary]
    total: int


class FeatureCollection(Open):
    type: Literal["FeatureCollection"]
    features: list[dict[str, Any]]


class PlanOut(Open):
    """A stored ``PlanResult`` (DESIGN §5) with its ``id`` and ``map_id``."""

    id: str
    map_id: str
    status: Status


class PlanSummary(Strict):
    """One stored plan in a listing (its path and candidates stay at ``/v1/plans/{id}``)."""

    id: str
    map_id: str
    status: str
    created_at: datetime
    duration_s: float | None = None
    length_m: float | None = None


class PlanList(Strict):
    items: list[PlanSummary]
    total: int
    offset: int
    limit: int
    next_offset: int | None = None


class QueryIn(Strict):
    start: PoseIn
    goal: PoseIn


class RandomQueries(Strict):
    """``n`` random start/goal pairs inside each map's territory, reproducible by ``seed``."""

    n: Annotated[int, Field(ge=1, le=10_000)]
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0


class ScenarioQueries(Strict):
    """A Moving AI ``.scen`` file's text; cells are ``cell_size_m`` metres."""

    text: Annotated[str, Field(min_length=1, max_length=5_000_000)]
    cell_size_m: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)]
    limit: Annotated[int | None, Field(ge=1, le=10_000)] = None


class BatchRequest(Strict):
    """Body of ``POST /v1/batches``: every map × the queries given by exactly one source.

    ``kind="qualify"`` instead simulates every skeleton edge and junction turn of each map in
    closed loop to find its safe speed (graph qualification, ``planner.verify.qualify``); it takes
    no queries, and later plans on the map use the qualified weights.
    """

    maps: Annotated[list[str], Field(min_length=1, max_length=100)]
    kind: Literal["plans", "qualify"] = "plans"
    queries: Annotated[list[QueryIn] | None, Field(min_length=1, max_length=10_000)] = None
    random: RandomQueries | None = None
    scenario: ScenarioQueries | None = None
    options: PlanOptionsIn = Field(default_factory=PlanOptionsIn)  # type: ignore[valid-type]
    vehicle: str | dict[str, Any] | None = Field(
        default=None, description="The batch's vehicle: a stored id or an inline profile"
    )


class BatchCountsOut(Strict):
    total: int
    pending: int
    done: int
    failed: int


class BatchOut(Strict):
    id: str
    kind: str
    status: Literal["queued", "running", "done", "cancelled", "failed"]
    progress: Annotated[float, Field(ge=0, le=1)]
    counts: BatchCountsOut
    created_at: datetime
    updated_at: datetime
    aggregates: dict[str, Any] | None = None
    error: str | None = None


class BatchItemOut(Open):
    seq: int
    map_id: str
    status: str
    query: dict[str, Any]
    result: dict[str, Any] | None


class BatchResultsPage(Strict):
    """A page of finished items. ``next_after`` is the cursor for ``?after=`` (stable while the
    batch still runs); ``next_offset`` suits a finished batch."""

    items: list[BatchItemOut]
    offset: int
    limit: int
    total: int
    next_offset: int | None
    next_after: int | None


class Health(Strict):
    status: Literal["ok", "unavailable"]
    checks: dict[str, str] = Field(default_factory=dict)
