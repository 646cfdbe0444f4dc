"""ROS map_server maps (YAML + PGM/PNG), classified exactly as nav2_map_server does.

nav2_map_server (``map_io.cpp``) rules reproduced here:

- YAML keys ``image``, ``resolution``, ``origin`` ([x, y, yaw]), ``negate``, ``occupied_thresh``,
  ``free_thresh`` are required; ``mode`` is optional (``trinary`` default, ``scale``, ``raw``).
- A pixel's shade is the mean of its colour channels scaled to [0, 1] (grey images: the grey
  value / maxval); in trinary mode an alpha channel is averaged in as opacity.
- occ = shade if ``negate`` else 1 − shade.
- trinary: occ > occupied_thresh → occupied; occ < free_thresh → free; otherwise unknown.
- scale: a non-opaque pixel → unknown; then as trinary, with the in-between band an occupancy
  probability (we treat that band as not free).
- raw: value = round(shade·255); 0..100 is an occupancy percentage (classified against the
  thresholds as percentages / 100), anything else is unknown.
- ``origin`` is the pose of the lower-left pixel; image row 0 is the top row.

Unknown cells are not free unless ``unknown_is_free=True``. When ``free_thresh`` is so high
that the conventional unknown grey (205, as map_saver writes it) would load as free, a
``UserWarning`` says so.
"""

from __future__ import annotations

import math
import re
import reprlib
import struct
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from planner.maps.errors import MapError, MapFormatError, MapSizeError
from planner.maps.grid import OccupancyGrid, check_grid_size, map_from_grid
from planner.maps.model import Map, MapLimits
from planner.maps.png_check import missing_png_rows

#: The grey map_saver writes for unknown cells.
UNKNOWN_PIXEL = 205
_MODES = ("trinary", "scale", "raw")
_EXPONENT_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _short(value: Any) -> str:
    # reprlib stops at a few items and levels: a YAML alias bomb ("billion laughs") expands to
    # ~1e12 elements under a plain repr() and would hang the error message itself.
    return reprlib.repr(value)[:40]


def _check_pnm_variant(data: bytes) -> None:
    """Only greyscale PGM (P5 binary, P2 plain) is a ROS map image among the PNM variants."""
    magic = data[:2]
    if magic not in (b"P5", b"P2"):
        variant = magic.decode("latin-1", "replace") if magic[:1] == b"P" else "not a PNM"
        raise MapFormatError(
            f"unsupported PGM variant ({variant!r}); save the map as a P5 (binary) or P2 (plain) "
            "greyscale PGM, or as PNG"
        )


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# PNM header tokens: magic, width, height with whitespace and '#' comments between them.
_PNM_HEADER = re.compile(rb"P[1-7](?:\s+|#[^\n]*\n)+(\d+)(?:\s+|#[^\n]*\n)+(\d+)")


def declared_image_shape(data: bytes) -> tuple[int, int] | None:
    """(height, width) a PNG or PNM header declares, read without decoding; None for others.

    Pillow's own guard refuses images above twice its pixel limit already at ``Image.open``
    with its own wording; reading the header first lets ``MapSizeError`` name the declared
    size and our limit.
    """
    if data[:8] == _PNG_SIGNATURE and data[12:16] == b"IHDR" and len(data) >= 24:
        width, height = struct.unpack(">II", data[16:24])
        return int(height), int(width)
    match = _PNM_HEADER.match(data[:4096])
    if match:
        return int(match.group(2)), int(match.group(1))
    return None


def decode_image(
    data: bytes, name: str, limits: MapLimits | None = None, is_pgm: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """Decode a map image with Pillow: (colour shade in [0, 1] Shape (H, W), alpha opacity in
    [0, 1] Shape (H, W) or None). The size limit is checked from the header before decoding.

    Raises:
        MapFormatError: unsupported PNM variants, undecodable or truncated images.
    """
    from io import BytesIO

    from PIL import Image, UnidentifiedImageError

    limits = limits or MapLimits()
    is_pgm = is_pgm or data[:1] == b"P"
    if is_pgm:
        _check_pnm_variant(data)
    declared = declared_image_shape(data)
    if declared is not None and declared[0] * declared[1] > limits.max_cells:
        h, w = declared
        raise MapSizeError(
            f"map image {name!r} declares {w} × {h} pixels = {w * h} cells, which exceeds the "
            f"limit of {limits.max_cells} cells; downsample it or raise MapLimits.max_cells"
        )
    if not is_pgm:
        short = missing_png_rows(data)
        if short is not None:
            raise MapFormatError(
                f"map image {name!r} is truncated: it declares {short[1]} rows but its data "
                f"holds only {short[0]}; re-export the complete image"
            )
    try:
        with Image.open(BytesIO(data)) as img:
            check_grid_size((img.height, img.width), limits)
            img.load()
            if img.mode == "P":
                img = img.convert("RGBA" if "transparency" in img.info else "RGB")
            if img.mode.startswith("I;16") or (img.mode == "I" and is_pgm):
                # Pillow scales 16-bit PGM (any maxval > 255) and PNG to the full 16-bit range.
                return np.asarray(img, dtype=np.float64) / 65535.0, None
            if img.mode == "I":
                # 32-bit integer images carry no maxval: 16-bit range if any value needs it.
                grey = np.asarray(img, dtype=np.float64)
                scale = 65535.0 if grey.max(initial=0) > 255 else 255.0
                return np.clip(grey / scale, 0.0, 1.0), None
            if img.mode not in ("L", "LA", "RGB", "RGBA"):
                img = img.convert("RGBA" if "A" in img.mode else "RGB")
            arr = np.asarray(img, dtype=np.float64) / 255.0
    except MapError:
        # check_grid_size's MapSizeError is a ValueError too: keep its class and message.
        raise
    except Image.DecompressionBombError as exc:
        raise MapSizeError(f"map image {name!r} is too large: {exc}") from None
    except UnidentifiedImageError:
        raise MapFormatError(
            f"cannot decode map image {name!r}: it is not a PNG or PGM image (or its header is "
            "damaged)"
        ) from None
    except (OSError, SyntaxError, ValueError) as exc:
        # Pillow names the in-memory file ("<_io.BytesIO object at 0x…>"); the user knows it
        # by its name.
        why = re.sub(r"<_io\.BytesIO object at 0x[0-9a-fA-F]+>", "the image", str(exc))
        raise MapFormatError(f"cannot decode map image {name!r}: {why}") from None
    if arr.ndim == 2:
        return arr, None
    colour = arr[..., :1] if arr.shape[2] in (1, 2) else arr[..., :3]
    alpha = arr[..., -1] if arr.shape[2] in (2, 4) else None
    return colour.mean(axis=2), alpha


def _image_channels(path: Path, limits: MapLimits) -> tuple[np.ndarray, np.ndarray | None]:
    data = _read_bytes(path)
    return decode_image(data, path.name, limits, is_pgm=path.suffix.lower() == ".pgm")


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise MapFormatError(f"map image {str(path)!r} does not exist (check 'image:')") from None
    except OSError as exc:
        raise MapFormatError(f"cannot read map image {str(path)!r}: {exc.strerror}") from None


def _yaml11_number(value: Any) -> Any:
    """``1e308`` or ``5e-2``: numbers to YAML 1.2 and to nav2's yaml-cpp, strings to PyYAML's
    YAML 1.1 (which wants a dot in a float); read them as the numbers their authors meant."""
    if isinstance(value, str) and _EXPONENT_NUMBER.fullmatch(value.strip()):
        return float(value)
    return value


def _field(doc: dict[str, Any], key: str, kind: type, yaml_name: str) -> Any:
    if key not in doc:
        raise MapFormatError(
            f"{yaml_name}: missing required field {key!r} (nav2_map_server needs it)"
        )
    value = doc[key]
    if kind is float:
        value = _yaml11_number(value)
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise MapFormatError(
                f"{yaml_name}: {key!r} must be a finite number, got {_short(value)}"
            )
        return float(value)
    if kind is str:
        if not isinstance(value, str) or not value:
            raise MapFormatError(f"{yaml_name}: {key!r} must be a file name")
        return value
    raise TypeError(kind)


def read_ros_yaml(path: Path) -> dict[str, Any]:
    """The validated map_server YAML fields (image path resolved beside the YAML)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapFormatError(f"map file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapFormatError(f"cannot read {str(path)!r} as UTF-8 YAML: {exc}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise MapFormatError(f"{path.name}: malformed YAML: {str(exc).splitlines()[0]}") from None
    except RecursionError:
        raise MapFormatError(f"{path.name}: the YAML is nested too deeply") from None
    if not isinstance(doc, dict):
        raise MapFormatError(f"{path.name}: a ROS map YAML must be a mapping of fields")
    name = path.name
    out: dict[str, Any] = {
        "image": path.parent / _field(doc, "image", str, name),
        "resolution": _field(doc, "resolution", float, name),
        "occupied_thresh": _field(doc, "occupied_thresh", float, name),
        "free_thresh": _field(doc, "free_thresh", float, name),
    }
    if out["resolution"] <= 0:
        raise MapFormatError(f"{name}: resolution must be > 0 metres per pixel")
    origin = doc.get("origin")
    if origin is None:
        raise MapFormatError(f"{name}: missing required field 'origin' ([x, y, yaw])")
    if (
        not isinstance(origin, list)
        or len(origin) != 3
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in origin)
        or not all(math.isfinite(v) for v in origin)
    ):
        raise MapFormatError(f"{name}: origin must be [x, y, yaw] with three finite numbers")
    out["origin"] = [float(v) for v in origin]
    if "negate" not in doc:
        raise MapFormatError(f"{name}: missing required field 'negate' (0 or 1)")
    negate = doc["negate"]
    if negate not in (0, 1, True, False):
        raise MapFormatError(f"{name}: negate must be 0 or 1, got {_short(negate)}")
    out["negate"] = bool(negate)
    mode = doc.get("mode", "trinary")
    if mode not in _MODES:
        raise MapFormatError(f"{name}: mode must be one of {_MODES}, got {_short(mode)}")
    out["mode"] = mode
    if not 0.0 <= out["free_thresh"] <= out["occupied_thresh"] <= 1.0:
        raise MapFormatError(
            f"{name}: need 0 <= free_thresh <= occupied_thresh <= 1, got "
            f"{out['free_thresh']} and {out['occupied_thresh']}"
        )
    return out


def classify(
    shade: np.ndarray,
    alpha: np.ndarray | None,
    mode: str,
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
) -> tuple[np.ndarray, np.ndarray]:
    """nav2_map_server's pixel classes. Returns (free, occupied) bool arrays, Shape (H, W) each."""
    if mode == "trinary" and alpha is not None:
        # nav2 averages opacity in with the three colour channels in trinary mode.
        shade = (3.0 * shade + alpha) / 4.0
    occ = shade if negate else 1.0 - shade
    if mode == "raw":
        value = np.rint(shade * 255.0)
        valid = (value >= 0) & (value <= 100)
        occupied = valid & (value / 100.0 > occupied_thresh)
        free = valid & (value / 100.0 < free_thresh)
        return free, occupied
    occupied = occ > occupied_thresh
    free = occ < free_thresh
    if mode == "scale" and alpha is not None:
        opaque = alpha >= 1.0
        occupied &= opaque
        free &= opaque
    return free, occupied


def load_ros_grid(
    path: str | Path, limits: MapLimits | None = None, unknown_is_free: bool = False
) -> tuple[OccupancyGrid, float]:
    """The occupancy grid of a map_server YAML and the origin yaw (rad)."""
    path = Path(path)
    limits = limits or MapLimits()
    spec = read_ros_yaml(path)
    shade, alpha = _image_channels(spec["image"], limits)
    across_m = spec["resolution"] * max(shade.shape)
    if not across_m <= limits.max_extent_m:
        # Said here, in the YAML's terms: later the corners would only be "infinite".
        raise MapSizeError(
            f"{path.name}: resolution {spec['resolution']:g} m per pixel is out of range: "
            f"{max(shade.shape)} pixels at it make a map {across_m:.3g} m across, over the "
            f"limit of {limits.max_extent_m:g} m"
        )
    free, occupied = classify(
        shade, alpha, spec["mode"], spec["negate"], spec["occupied_thresh"], spec["free_thresh"]
    )
    probe = np.array([UNKNOWN_PIXEL / 255.0])
    probe_free, _ = classify(
        probe, None, spec["mode"], spec["negate"], spec["occupied_thresh"], spec["free_thresh"]
    )
    if probe_free[0] and spec["mode"] != "raw":
        n = int(np.count_nonzero(np.isclose(shade, UNKNOWN_PIXEL / 255.0)))
        warnings.warn(
            f"{path.name}: free_thresh {spec['free_thresh']} classifies the unknown grey "
            f"{UNKNOWN_PIXEL} as FREE ({n} such pixels); lower free_thresh below "
            f"{(255 - UNKNOWN_PIXEL) / 255:.4f} if unknown space must not be driven",
            UserWarning,
            stacklevel=2,
        )
    if unknown_is_free:
        free = ~occupied
    grid = OccupancyGrid(
        free=free,
        resolution_m=spec["resolution"],
        origin_xy_m=(spec["origin"][0], spec["origin"][1]),
        occupied=occupied,
    )
    return grid, spec["origin"][2]


def load_ros_map(
    path: str | Path, limits: MapLimits | None = None, unknown_is_free: bool = False
) -> Map:
    """A ``Map`` from a ROS map_server YAML (+ its PGM/PNG image)."""
    path = Path(path)
    grid, yaw = load_ros_grid(path, limits, unknown_is_free)
    meta = {
        "source": {"format": "ros_map_server", "file": path.name},
        "occupied_cells": int(grid.occupied.sum()),
    }
    return map_from_grid(grid, name=path.stem, yaw_rad=yaw, limits=limits, metadata=meta)
