"""Nav2 costmap filter masks uploaded beside a ROS map (``POST /v1/maps`` multipart parts).

Parts: ``keepout_yaml`` + ``keepout_image`` (a keepout mask), ``speed_yaml`` + ``speed_image``
(a speed mask) and ``speed_filter`` (the speed mask's ``costmap_filter_info_server`` params
yaml; default Nav2's tutorial filter: type 1, base 100, multiplier −1). A percent speed mask
(type 1) is read against ``speed_max_mps`` (the robot's top speed, m/s; default the seed
vehicle's). Each error names the part it comes from. The files are written under fixed names
in the upload's private directory, as the ROS map itself is.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: The multipart file parts of the masks and the suffixes each accepts.
MASK_PARTS: dict[str, tuple[str, ...]] = {
    "keepout_yaml": (".yaml", ".yml"),
    "keepout_image": (".pgm", ".png"),
    "speed_yaml": (".yaml", ".yml"),
    "speed_image": (".pgm", ".png"),
    "speed_filter": (".yaml", ".yml"),
}


@dataclass(frozen=True)
class MaskUpload:
    """The mask parts of one upload.

    Attributes:
        parts: ``{part name: (suffix, bytes)}`` for the parts present.
        speed_max_mps: the robot's top speed for a percent speed mask (m/s), or ``None``.
    """

    parts: dict[str, tuple[str, bytes]]
    speed_max_mps: float | None = None


class MaskPartError(ValueError):
    """A bad mask part; the message starts with the part's name."""


def _seed_top_speed_mps() -> float:
    from dynamics.limits import top_speed_mps
    from dynamics.profile import seed_profile

    return top_speed_mps(seed_profile().vehicle)


def _write_mask(d: Path, masks: MaskUpload, kind: str) -> Path | None:
    import yaml

    yaml_part, image_part = masks.parts.get(f"{kind}_yaml"), masks.parts.get(f"{kind}_image")
    if yaml_part is None and image_part is None:
        return None
    if yaml_part is None or image_part is None:
        missing = f"{kind}_yaml" if yaml_part is None else f"{kind}_image"
        raise MaskPartError(f"{missing}: the {kind} mask needs both {kind}_yaml and {kind}_image")
    try:
        meta = yaml.safe_load(yaml_part[1])
    except yaml.YAMLError as exc:
        raise MaskPartError(f"{kind}_yaml: not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(meta, dict):
        raise MaskPartError(f"{kind}_yaml: must be a map_server mapping (image, resolution, …)")
    image = f"{kind}_mask{image_part[0]}"
    meta["image"] = image  # the uploaded image, never a client-chosen path
    (d / image).write_bytes(image_part[1])
    path = d / f"{kind}_mask.yaml"
    path.write_text(yaml.safe_dump(meta))
    return path


def _speed_info(masks: MaskUpload) -> Any:
    import yaml

    from planner.maps.nav2_masks import FilterInfo, filter_info_from

    part = masks.parts.get("speed_filter")
    if part is None:
        return FilterInfo(1, 100.0, -1.0)
    try:
        doc = yaml.safe_load(part[1])
    except yaml.YAMLError as exc:
        raise MaskPartError(f"speed_filter: not valid YAML: {str(exc).splitlines()[0]}") from None
    return filter_info_from(doc, "speed_filter")


def with_uploaded_masks(m: Any, masks: MaskUpload | None, d: Path) -> Any:
    """``m`` (a ``planner.maps.Map``) with the uploaded masks' keep-outs and speed zones.

    Raises ``MaskPartError`` or ``planner.maps.MapError`` (message prefixed by the part).
    """
    from planner.maps import MapError
    from planner.maps.nav2_masks import FilterInfo

    if masks is None or not masks.parts:
        return m
    if "speed_filter" in masks.parts and "speed_yaml" not in masks.parts:
        raise MaskPartError("speed_filter: needs a speed mask (speed_yaml + speed_image)")
    keep, speed = _write_mask(d, masks, "keepout"), _write_mask(d, masks, "speed")
    out = m
    if keep is not None:
        out = _apply(out, keep, FilterInfo(0), None, "keepout")
    if speed is not None:
        try:
            info = _speed_info(masks)
        except MapError as exc:
            raise MaskPartError(f"speed_filter: {exc}") from None
        top = masks.speed_max_mps if masks.speed_max_mps is not None else _seed_top_speed_mps()
        out = _apply(out, speed, info, top, "speed")
    return out


def _apply(m: Any, path: Path, info: Any, top_mps: float | None, kind: str) -> Any:
    from planner.maps import MapError
    from planner.maps.nav2_masks import with_filter_masks

    try:
        return with_filter_masks(m, [(path, info)], robot_max_speed_mps=top_mps)
    except MapError as exc:
        # The image's own faults name the image part; the rest are the yaml's.
        image = f"{kind}_mask." in str(exc) and f"{kind}_mask.yaml" not in str(exc)
        raise MaskPartError(f"{kind}_{'image' if image else 'yaml'}: {exc}") from None
