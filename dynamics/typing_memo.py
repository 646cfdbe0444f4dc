"""Type each builtin operation once per process: a memo of numba's function typing.

numba types every call, operator and subscript of a kernel by asking each template registered
for the function whether it accepts the argument types, each time it meets one: ``x * y`` on two
floats asks the integer, float, complex, NumPy-ufunc, datetime, ... templates of ``operator.mul``
in turn, every time type inference revisits the statement, in every kernel. A fresh install's
first plan asks ~10 000 times for ~600 distinct (function, argument types); that search was about
a fifth of its compile CPU (``bench/first_run.py``). The answer depends only on the function type
(its templates), the typing context and the argument types, so it is kept here and given again.

Only answers of builtin templates (``@infer_global``/``@infer``: pure functions of the types) are
kept; an ``@overload``/``@intrinsic`` answer is not, since numba compiles its implementation with
the calling kernel's options at typing (its implementation key is that compiled function, not
the typed function itself), and neither are failures (numba reports them as it does). The
signatures, and with them every kernel's typed IR and code, are the ones numba finds itself.

The memo hooks numba's ``BaseFunction.get_call_type`` (``supports_memo`` checks, by the names
that function uses, what it relies on; without it nothing is installed and numba types as it
does). numba orders the templates by the current target; the key leaves the target out, since
every omniplan kernel compiles for the CPU. The lock pins the numba this was checked against
(``tests/dynamics/test_typing_memo.py`` compares its answers and the kernels' code with numba's
own).
"""

from __future__ import annotations

from numba.core.types.functions import BaseFunction

_get_call_type = BaseFunction.get_call_type
#: (function type, typing context, argument types) -> the signature numba's templates gave.
_memo: dict[tuple, object] = {}


def _memo_get_call_type(self: BaseFunction, context, args, kws):
    if kws:
        return _get_call_type(self, context, args, kws)
    key = (self, context, tuple(args))
    try:
        sig = _memo.get(key)
    except TypeError:  # a type that cannot be hashed: no memo for it
        return _get_call_type(self, context, args, kws)
    if sig is not None:
        # numba's search also records the answer's implementation key, which lowering reads
        # back by ``sig.args``; an overload answered for other argument types with the same
        # ``sig.args`` may have overwritten it since, so it is written again (kept answers'
        # key is always the function itself).
        self._impl_keys[sig.args] = self.typing_key
        return sig
    sig = _get_call_type(self, context, args, kws)
    # A builtin template's implementation key is the function itself (``get_impl_key``).
    if sig is not None and self._impl_keys.get(sig.args) is self.typing_key:
        _memo[key] = sig
    return sig


def supports_memo() -> bool:
    """Whether this numba has what the memo relies on: ``BaseFunction.get_call_type`` (the
    function type's typing) recording each answer's implementation key in ``_impl_keys``."""
    names = _get_call_type.__code__.co_names
    return {"_impl_keys", "get_impl_key"} <= set(names) and "typing_key" in (
        BaseFunction.__init__.__code__.co_names
    )


def install() -> bool:
    """Memoise numba's builtin typing for the rest of the process (idempotent); False when this
    numba lacks what the memo relies on (then nothing changes)."""
    if not supports_memo():
        return False
    BaseFunction.get_call_type = _memo_get_call_type
    return True


def uninstall() -> None:
    """Type as numba does again, and forget the kept answers."""
    BaseFunction.get_call_type = _get_call_type
    _memo.clear()
