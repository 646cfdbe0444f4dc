"""Plan exports: pure functions over a stored plan dict (``PlanResult.to_dict()``).

- :mod:`api.exports.vda5050`: VDA 5050 order (2.0, 2.1, 3.0) with a NURBS trajectory per edge.
- :mod:`api.exports.nav_path`: nav_msgs/Path-shaped JSON with the speed profile beside it.
- :mod:`api.exports.geojson`: the path, start, goal and candidates as a GeoJSON FeatureCollection.
- :mod:`api.exports.plot`: a PNG of the path coloured by speed (matplotlib, imported lazily).

Every function raises :class:`ExportError` (a ``ValueError``) for a plan it cannot export.
"""

from api.exports.samples import ExportError, PathSamples, path_samples

__all__ = ["ExportError", "PathSamples", "path_samples"]
