"""The numba options every compiled kernel of omniplan is built with (``njit(**KERNEL)``).

A fresh install compiles each kernel on its first call (then caches it on disk), and numba builds
more than the function's body: a C wrapper (for numba's first-class function type, which nothing
here uses) for every compiled function, and a CPython wrapper (argument unboxing, result boxing)
for every one that Python might call. For the ~70 functions of the example plan (most of them
small helpers) those wrappers were a fifth of a fresh install's compile time
(``bench/first_run.py``).

- ``KERNEL``: a function Python may call (also ``KERNEL`` with ``forceinline=True``: a helper
  that LLVM always inlines into its callers and that a kernel's ``py_func`` twin calls).
- ``INNER``: a function only compiled code calls, compiled on its own without a CPython wrapper.
  Calling it from Python crashes the interpreter, so no kernel whose ``py_func`` twin is run (the
  tests do) may call it directly; tests run the helper's own ``py_func``.
- ``INLINED``: an ``INNER`` that LLVM always inlines into its callers (``forceinline``).
"""

from __future__ import annotations

KERNEL = {"cache": True, "no_cfunc_wrapper": True}
INNER = {**KERNEL, "no_cpython_wrapper": True}
INLINED = {**INNER, "forceinline": True}
