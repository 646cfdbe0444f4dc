"""Planning pipeline: maps → E-zone territory → skeleton graph → candidates → splines → speed
profile → closed-loop verification. Pure functions over frozen dataclasses; depends on ``dynamics``.
"""

__all__ = ["PlanOptions", "PlanResult", "plan"]


def __getattr__(name: str):
    # Lazy, so that importing one planner module does not load the whole pipeline. The function
    # ``plan`` shares its name with the module ``planner.plan``; that module is made callable (it
    # calls the function), so ``planner.plan(...)`` works whichever of the two the name holds.
    if name in __all__:
        import importlib

        module = importlib.import_module("planner.plan")
        return module if name == "plan" else getattr(module, name)
    raise AttributeError(f"module 'planner' has no attribute {name!r}")
