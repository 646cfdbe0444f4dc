"""Planning pipeline: maps → E-zone territory → skeleton graph → candidates → splines → speed
profile → closed-loop verification. Pure functions over frozen dataclasses; depends on ``dynamics``.
"""
