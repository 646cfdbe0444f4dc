"""The numba options every compiled kernel of omniplan is built with (``njit(**KERNEL)``), and the
kernels' pure-Python twins (``python_twin``).

A fresh install compiles each kernel on its first call (then caches it on disk), and numba builds
more than the function's body: a C wrapper (for numba's first-class function type, which nothing
here uses) for every compiled function, and a CPython wrapper (argument unboxing, result boxing)
for every one that Python might call. For the ~70 functions of the example plan (most of them
small helpers) those wrappers were a fifth of a fresh install's compile time
(``bench/first_run.py``). A wrapper is code in the helper's library, which numba links into every
caller's and LLVM optimises again there: the simulation lane's helpers, tuples in and out, had
wrappers bigger than their bodies.

- ``KERNEL``: a function Python calls.
- ``INNER``: a function only compiled code calls, compiled on its own without a CPython wrapper.
  Calling it from Python crashes the interpreter; Python (the tests) runs ``python_twin`` instead.
- ``INLINED``: an ``INNER`` that LLVM always inlines into its callers (``forceinline``).
"""

from __future__ import annotations

import functools
import types
from collections.abc import Callable, Iterator

from numba.core.dispatcher import Dispatcher

from dynamics.typing_memo import install as install_typing_memo

# Every kernel module imports this one before its kernels are defined, so the typing memo is in
# place before anything compiles (dynamics.typing_memo: the same signatures, found once).
install_typing_memo()

KERNEL = {"cache": True, "no_cfunc_wrapper": True}
INNER = {**KERNEL, "no_cpython_wrapper": True}
INLINED = {**INNER, "forceinline": True}


def _names(code: types.CodeType) -> Iterator[str]:
    """The global names ``code`` and the code objects nested in it may read."""
    yield from code.co_names
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            yield from _names(const)


@functools.cache
def python_twin(kernel: Callable) -> Callable:
    """``kernel``'s Python function with every compiled function it calls through its module's
    globals replaced by that function's own twin, recursively: it runs entirely in the
    interpreter (no compiled code, nothing compiled), the independent semantics tests compare a
    kernel with. A plain function (no ``py_func``) is twinned the same way.
    """
    func = getattr(kernel, "py_func", kernel)
    scope = dict(func.__globals__)
    for name in set(_names(func.__code__)):
        value = scope.get(name)
        if isinstance(value, Dispatcher):
            scope[name] = python_twin(value)
    return types.FunctionType(
        func.__code__, scope, func.__name__, func.__defaults__, func.__closure__
    )
