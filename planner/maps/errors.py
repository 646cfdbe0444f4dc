"""The exceptions raised for maps a user handed us that we cannot use.

Every one is a ``ValueError`` subclass whose message says what is wrong and what to change, so the
CLI can print it as one line and the HTTP layer can turn it into a 4xx problem document.
"""

from __future__ import annotations


class MapError(ValueError):
    """A map (file, dict or geometry) that cannot be used as given."""


class MapFormatError(MapError):
    """The input is not in a supported format, or is truncated / malformed."""


class MapGeometryError(MapError):
    """A polygon is empty, self-intersecting, non-finite, or outside the boundary."""


class MapMarkerError(MapError):
    """A marker is non-finite, outside the boundary or inside an obstacle."""


class MapSizeError(MapError):
    """The map exceeds a configured size limit (grid cells or polygon vertices)."""
