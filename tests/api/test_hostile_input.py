"""No 5xx from input (issue 16): each case found by the hostile run, then hypothesis families
over the HTTP API — huge integers, lone surrogates, NaN/Infinity in every numeric and metadata
field, start == goal for every k, deep YAML — and the lax answers that are now refused."""

from __future__ import annotations

import io
import json
import zlib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from tests.api.conftest import make_client, square_map
from tests.api.test_hardening import assert_clean_problem, png, ros_upload, ros_yaml

JSON = {"content-type": "application/json"}
HYPO = settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    with make_client(tmp_path_factory.mktemp("hostile")) as c:
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        assert c.get(f"/v1/maps/{hall}/territory").status_code == 200  # prepared once
        yield c, hall


def _png(width: int, height: int) -> bytes:
    buf = io.BytesIO()
    Image.new("L", (width, height), 254).save(buf, "PNG")
    return buf.getvalue()


def _map_text(replace_at: str, literal: str) -> str:
    """The square map as JSON text with the value at ``replace_at`` written as ``literal``."""
    m = square_map()
    m["properties"]["localisation"] = {"grid_resolution_m": 0.5, "required_precision_m": 0.25}
    m["properties"]["sensor"] = {"range_sigma_m": 0.05}
    m["properties"]["metadata"] = {"site": "s", "n": 1.5, "deep": {"list": [1, 2]}}
    m["features"].append(
        {
            "type": "Feature",
            "properties": {"role": "marker", "id": "M1"},
            "geometry": {"type": "Point", "coordinates": [5, 5]},
        }
    )
    placeholder = "__HOSTILE__"
    target, *path, last = replace_at.split("/")
    node = m if target == "" else m[target]
    for part in path:
        node = node[int(part)] if part.isdigit() else node[part]
    node[int(last) if last.isdigit() else last] = placeholder
    return json.dumps(m).replace(f'"{placeholder}"', literal)


MAP_NUMBERS = [
    "features/0/geometry/coordinates/0/1/0",
    "features/1/geometry/coordinates/0/2/1",
    "features/2/geometry/coordinates/0",
    "properties/localisation/grid_resolution_m",
    "properties/localisation/required_precision_m",
    "properties/sensor/range_sigma_m",
    "properties/metadata/n",
    "properties/metadata/deep/list/1",
]
MAP_STRINGS = ["properties/name", "properties/metadata/site", "features/2/properties/id"]
PLAN_NUMBERS = ["start/x", "start/y", "start/yaw", "goal/x", "goal/y", "goal/yaw"]
OPTION_NUMBERS = [
    "k", "f_safe_n", "mu", "burden_wheel", "model_mass_scale", "slip_tolerance_s",
    "spline_margin_m", "ds_m", "heading_ds_m", "sample_dt_s", "sample_ds_m", "time_budget_s",
]  # fmt: skip
NON_FINITE = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", "-1e999"])
# Beyond float64 (> 308 digits): no field may take them, free-form metadata included (a 30-digit
# integer is a fine metadata value, and a coordinate it is not).
HOSTILE_NUMBERS = st.one_of(
    NON_FINITE,
    st.integers(min_value=320, max_value=6000).map(lambda n: "9" * n),
    st.integers(min_value=4300, max_value=6000).map(lambda n: "-" + "1" * n),
)
# A plan field is a bounded number: 20 digits is already hostile there.
HOSTILE_PLAN_NUMBERS = st.one_of(
    HOSTILE_NUMBERS, st.integers(min_value=20, max_value=400).map(lambda n: "9" * n)
)
LONE_SURROGATES = st.sampled_from(["\\ud800", "\\udfff", "a\\ud83d", "\\udc00b"])


def _plan_text(where: str, literal: str) -> str:
    body = {"start": {"x": 3, "y": 3, "yaw": 0}, "goal": {"x": 17, "y": 17, "yaw": 0}}
    body["options"] = {}
    group, name = where.split("/") if "/" in where else ("options", where)
    body[group][name] = "__HOSTILE__"
    return json.dumps(body).replace('"__HOSTILE__"', literal)


# ---- the cases of the report -----------------------------------------------------------------


@pytest.mark.parametrize("k", [1, 2, 5])
def test_start_equal_to_goal_is_a_422_naming_the_goal(api, k: int) -> None:
    c, hall = api
    pose = {"x": 5.0, "y": 5.0, "yaw": 0.0}
    r = c.post(f"/v1/maps/{hall}/plans", json={"start": pose, "goal": pose, "options": {"k": k}})
    body = assert_clean_problem(r, 422)
    assert body["reason"] == "start_equals_goal" and body["detail"].startswith("goal")


def test_start_equal_to_goal_in_a_batch_is_an_invalid_query_not_an_internal_error(api) -> None:
    import time

    c, hall = api
    pose = {"x": 5.0, "y": 5.0, "yaw": 0.0}
    batch = c.post(
        "/v1/batches",
        json={"maps": [hall], "queries": [{"start": pose, "goal": pose}], "options": {"k": 3}},
    ).json()
    ends = time.monotonic() + 60
    while c.get(f"/v1/batches/{batch['id']}").json()["status"] != "done":
        assert time.monotonic() < ends
        time.sleep(0.05)
    item = c.get(f"/v1/batches/{batch['id']}/results").json()["items"][0]
    assert item["result"]["status"] == "invalid_query"
    assert item["result"]["reason"] == "start_equals_goal"


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_metadata_is_refused_by_name(api, literal: str) -> None:
    c, _ = api
    r = c.post("/v1/maps", content=_map_text("properties/metadata/n", literal), headers=JSON)
    assert "metadata.n" in assert_clean_problem(r, 422)["detail"]


def test_coordinate_of_5000_digits_is_refused_by_name(api) -> None:
    c, _ = api
    text = _map_text("features/0/geometry/coordinates/0/1/0", "1" * 5000)
    body = assert_clean_problem(c.post("/v1/maps", content=text, headers=JSON), 422)
    assert "boundary" in body["detail"] and "infinite" in body["detail"]


def test_lone_surrogate_in_a_map_name_is_refused_by_name(api) -> None:
    c, _ = api
    r = c.post("/v1/maps", content=_map_text("properties/name", '"\\ud800"'), headers=JSON)
    body = assert_clean_problem(r, 422)
    assert body["detail"].startswith("name") and "surrogate" in body["detail"]


def test_ros_yaml_nested_100000_levels_is_refused(api) -> None:
    c, _ = api
    deep = "a: " + "[" * 100_000 + "]" * 100_000 + "\n"
    r = c.post("/v1/maps", files=ros_upload(deep, _png(8, 8), image_name="m.png"))
    assert "nested too deeply" in assert_clean_problem(r, 422)["detail"]


def test_unexpected_error_closes_the_connection(tmp_path: Path, monkeypatch) -> None:
    from api import worker

    def broken(_data):
        raise RuntimeError("boom")

    monkeypatch.setattr(worker, "ingest_json", broken)
    with make_client(tmp_path) as c:
        r = c.post("/v1/maps", json=square_map())
        assert_clean_problem(r, 500)
        assert r.headers["connection"] == "close"


# ---- hypothesis families ---------------------------------------------------------------------


@HYPO
@given(where=st.sampled_from(MAP_NUMBERS), literal=HOSTILE_NUMBERS)
def test_hostile_numbers_in_every_map_field_are_4xx(api, where: str, literal: str) -> None:
    c, _ = api
    r = c.post("/v1/maps", content=_map_text(where, literal), headers=JSON)
    assert_clean_problem(r, 400, 413, 422)


@HYPO
@given(where=st.sampled_from(MAP_STRINGS), surrogate=LONE_SURROGATES)
def test_lone_surrogates_in_map_strings_are_4xx(api, where: str, surrogate: str) -> None:
    c, _ = api
    r = c.post("/v1/maps", content=_map_text(where, f'"{surrogate}"'), headers=JSON)
    assert_clean_problem(r, 400, 422)


@HYPO
@given(where=st.sampled_from(PLAN_NUMBERS + OPTION_NUMBERS), literal=HOSTILE_PLAN_NUMBERS)
def test_hostile_numbers_in_every_plan_field_are_4xx(api, where: str, literal: str) -> None:
    c, hall = api
    r = c.post(f"/v1/maps/{hall}/plans", content=_plan_text(where, literal), headers=JSON)
    assert_clean_problem(r, 400, 422)


@HYPO
@given(
    where=st.sampled_from(["controller", "preset", "heading", "tightening", "robust"]),
    surrogate=LONE_SURROGATES,
)
def test_lone_surrogates_in_plan_options_are_4xx(api, where: str, surrogate: str) -> None:
    c, hall = api
    r = c.post(f"/v1/maps/{hall}/plans", content=_plan_text(where, f'"{surrogate}"'), headers=JSON)
    assert_clean_problem(r, 400, 422)


@HYPO
@given(
    k=st.integers(min_value=1, max_value=50),
    x=st.floats(min_value=2.0, max_value=8.0),
    y=st.floats(min_value=2.0, max_value=8.0),
    yaws=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
)
def test_start_equal_to_goal_is_4xx_for_every_k(api, k, x, y, yaws) -> None:
    c, hall = api
    start, goal = {"x": x, "y": y, "yaw": yaws[0]}, {"x": x, "y": y, "yaw": yaws[1]}
    r = c.post(f"/v1/maps/{hall}/plans", json={"start": start, "goal": goal, "options": {"k": k}})
    assert assert_clean_problem(r, 422)["reason"] == "start_equals_goal"


@settings(max_examples=10, deadline=None)
@given(
    depth=st.integers(min_value=2_000, max_value=150_000),
    style=st.sampled_from([("[", "]"), ("{a: ", "}")]),
)
def test_deep_yaml_is_4xx(api, depth: int, style: tuple[str, str]) -> None:
    c, _ = api
    deep = "junk: " + style[0] * depth + "1" + style[1] * depth + "\n" + ros_yaml(image="m.png")
    r = c.post("/v1/maps", files=ros_upload(deep, _png(8, 8), image_name="m.png"))
    assert_clean_problem(r, 400, 422)


# ---- strict map input ------------------------------------------------------------------------


def test_truncated_png_is_refused_like_a_truncated_pgm(api) -> None:
    c, _ = api
    # A complete zlib stream of 10 rows under a header that declares 1000 × 1000.
    image = png(1000, 1000, zlib.compress((b"\0" + b"\xfe" * 1000) * 10))
    r = c.post("/v1/maps", files=ros_upload(ros_yaml(image="m.png"), image, image_name="m.png"))
    detail = assert_clean_problem(r, 422)["detail"]
    assert "truncated" in detail and "1000 rows" in detail and "only 10" in detail


def test_undecodable_image_message_names_the_file_not_a_python_object(api) -> None:
    c, _ = api
    r = c.post(
        "/v1/maps",
        files=ros_upload(ros_yaml(image="m.png"), b"\x89PNG\r\n\x1a\nxxxx", image_name="m.png"),
    )
    detail = assert_clean_problem(r, 422)["detail"]
    assert "'m.png'" in detail and "BytesIO" not in detail and "0x" not in detail


def test_ros_resolution_1e308_is_a_number_out_of_range(api) -> None:
    c, _ = api
    r = c.post(
        "/v1/maps",
        files=ros_upload(
            ros_yaml(resolution="1e308", image="m.png"), _png(8, 8), "m.yaml", "m.png"
        ),
    )
    detail = assert_clean_problem(r, 422)["detail"]
    assert "resolution 1e+308 m per pixel is out of range" in detail


def test_yaml_alias_bomb_in_an_unused_key_loads_without_expanding(api) -> None:
    import time

    c, _ = api
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 12)]
    text = ros_yaml(image="m.png", extra="\n".join(lines) + "\n")
    t0 = time.monotonic()
    r = c.post("/v1/maps", files=ros_upload(text, _png(40, 40), image_name="m.png"))
    assert r.status_code == 201, r.text  # 1e12 elements if walked: it was not
    assert time.monotonic() - t0 < 30


def test_self_intersecting_boundary_is_reported_as_such(api) -> None:
    c, _ = api
    bowtie = [[0, 0], [10, 10], [10, 0], [0, 10], [0, 0]]
    m = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "boundary"},
                "geometry": {"type": "Polygon", "coordinates": [bowtie]},
            }
        ],
    }
    detail = assert_clean_problem(c.post("/v1/maps", json=m), 422)["detail"]
    assert "Self-intersection" in detail and "zero area" not in detail


def test_multipart_limits_name_the_limit(api) -> None:
    from api.routes.maps import _MAX_UPLOAD_FILES as LIMIT  # a map, its image and masks

    c, _ = api
    files = [("file", (f"f{i}.json", b"{}")) for i in range(LIMIT + 2)]
    detail = assert_clean_problem(c.post("/v1/maps", files=files), 400)["detail"]
    assert "too many files" in detail and f"at most {LIMIT}" in detail


# ---- lax or misleading answers ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"f_safe_n": -1e6}, "f_safe_n"),
        ({"traction_limit": "no"}, "traction_limit"),
        ({"burden": 1}, "burden"),
        ({"time_budget_s": True}, "time_budget_s"),
        ({"spline_margin_m": 1e308}, "spline_margin_m"),
        ({"slip_tolerance_s": 1e308}, "slip_tolerance_s"),
    ],
)
def test_lax_options_are_refused_naming_the_field(api, options: dict, field: str) -> None:
    c, hall = api
    body = {"start": {"x": 3, "y": 3}, "goal": {"x": 17, "y": 17}, "options": options}
    detail = assert_clean_problem(c.post(f"/v1/maps/{hall}/plans", json=body), 422)["detail"]
    assert detail.startswith(field)


def test_controller_error_lists_every_accepted_controller(api) -> None:
    c, hall = api
    body = {"start": {"x": 3, "y": 3}, "goal": {"x": 17, "y": 17}, "options": {"controller": "x"}}
    detail = assert_clean_problem(c.post(f"/v1/maps/{hall}/plans", json=body), 422)["detail"]
    for name in ("pid", "rfpt5", "rfpt6", "feedforward"):
        assert name in detail


def test_a_tiny_time_budget_504_states_that_budget(api) -> None:
    c, hall = api
    body = {
        "start": {"x": 3, "y": 3},
        "goal": {"x": 17, "y": 17},
        "options": {"time_budget_s": 0.001},
    }
    detail = assert_clean_problem(c.post(f"/v1/maps/{hall}/plans", json=body), 504)["detail"]
    assert "0.001 s" in detail and "time_budget_s" in detail


def test_an_empty_batch_is_refused(api) -> None:
    c, hall = api
    r = c.post("/v1/batches", json={"maps": [hall], "queries": []})
    assert "queries" in assert_clean_problem(r, 422)["detail"]


def test_head_answers_where_get_does(api) -> None:
    c, hall = api
    for path in (f"/v1/maps/{hall}", "/v1/maps", "/livez", f"/v1/maps/{hall}/territory"):
        get, head = c.get(path), c.head(path)
        assert head.status_code == get.status_code == 200, path
        assert head.content == b"" and head.headers["content-type"] == get.headers["content-type"]
