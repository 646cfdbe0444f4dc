"""Planning pipeline: maps → E-zone territory → skeleton graph → candidates → splines → speed
profile → closed-loop verification. Pure functions over frozen dataclasses; depends on ``dynamics``.

Stages, one sub-package each, in pipeline order: ``maps`` (loading), ``space`` (E-zone territory,
clearance), ``graph`` (skeleton, weights, candidate routes), ``path`` (splines, yaw law), ``speed``
(time-optimal profile), ``verify`` (closed-loop verification, qualification). ``pipeline`` runs
them for one query; ``types`` holds the vocabulary they share; ``batch`` runs many queries.
"""

from planner.pipeline import PlanOptions, PlanResult, plan

__all__ = ["PlanOptions", "PlanResult", "plan"]
