"""dynamics.typing_memo: numba's own signatures, found once; a kernel compiles to the same code
with the memo as without it."""

from __future__ import annotations

import math
import operator
import os
import subprocess
import sys

import numpy as np
import pytest
from numba import types as nt
from numba.core.registry import cpu_target

from dynamics import typing_memo
from tests.conftest import REPO_ROOT


def _function_type(func):
    cpu_target.typing_context.refresh()  # numba loads its typing registries on first use
    return cpu_target.typing_context.resolve_value_type(func)


CASES = [
    (operator.mul, (nt.float64, nt.float64)),
    (operator.add, (nt.int64, nt.IntegerLiteral(1))),
    (operator.lt, (nt.float64, nt.int64)),
    (operator.getitem, (nt.float64[:, ::1], nt.UniTuple(nt.int64, 2))),
    (math.sqrt, (nt.float64,)),
]


def test_this_numba_is_memoised() -> None:
    # the lock pins numba; a numba without the hooked internals would type unmemoised (slower)
    assert typing_memo.supports_memo()
    assert typing_memo.install()


@pytest.mark.parametrize(("func", "args"), CASES, ids=lambda c: getattr(c, "__name__", ""))
def test_a_builtin_answer_is_numbas_own_and_kept(func, args) -> None:
    typing_memo.install()
    ctx = cpu_target.typing_context
    fnty = _function_type(func)
    sig = fnty.get_call_type(ctx, args, {})
    own = typing_memo._get_call_type(fnty, ctx, args, {})  # numba's search, not the memo
    assert sig == own and sig is not None
    assert typing_memo._memo[(fnty, ctx, args)] is sig
    assert fnty.get_call_type(ctx, args, {}) is sig  # given again, not searched


def test_an_overload_answer_is_not_kept() -> None:
    # np.empty is an @overload: numba compiles its implementation with the calling kernel's
    # options when it types it, so its answer must be asked for each time
    typing_memo.install()
    ctx = cpu_target.typing_context
    fnty = _function_type(np.empty)
    sig = fnty.get_call_type(ctx, (nt.int64,), {})
    assert sig is not None
    assert (fnty, ctx, (nt.int64,)) not in typing_memo._memo


_COMPILE = """
import os, sys
from dynamics import typing_memo
if sys.argv[1] == "off":
    typing_memo.uninstall()
from numba import types as nt
from planner.path.optimise import _band_kernel
from planner.space.sightlines import screen_kernel
f, i, f1, f2 = nt.float64, nt.int64, nt.float64[::1], nt.float64[:, ::1]
out = []
for kernel, sig in [(_band_kernel, (f2, f2, f1, f, f, f, i)),
                    (screen_kernel, (f2, f2, nt.int64[::1], nt.int64[::1], nt.int64[::1], f2,
                                     nt.boolean[::1]))]:
    kernel.compile(sig)
    out.append(kernel.inspect_llvm(sig))
print(f"memo entries {len(typing_memo._memo)}", file=sys.stderr)
sys.stdout.write("\\n".join(out))
"""


def _run(code: str, mode: str, **env: str) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter with the memo ``mode`` ("on", or "off": uninstalled)."""
    return subprocess.run(
        [sys.executable, "-c", code, mode],
        env=dict(os.environ, PYTHONPATH=str(REPO_ROOT), **env),
        capture_output=True,
        text=True,
        check=True,
    )


def test_kernels_compile_to_the_same_code_with_and_without_the_memo(tmp_path) -> None:
    llvm = {}
    for mode in ("on", "off"):
        run = _run(_COMPILE, mode, NUMBA_CACHE_DIR=str(tmp_path / mode))
        llvm[mode] = run.stdout
        entries = int(run.stderr.split("memo entries ")[1].split()[0])
        assert (entries > 0) == (mode == "on")  # the memo was used, or not at all
    assert llvm["on"] == llvm["off"]


# An overload of math.sqrt for exact int64 only (cpu-specific templates are asked before numba's
# generic ones): sqrt(int32) is numba's builtin, typed with the argument types (int64,), the same
# ``sig.args`` under which the overload's implementation is recorded by the int64 call between.
_IMPL_KEY = """
import math, sys
import numpy as np
from numba import njit, types
from numba.extending import overload
from dynamics import typing_memo
if sys.argv[1] == "off":
    typing_memo.uninstall()

@overload(math.sqrt, target="cpu")
def _sqrt_int64(x):
    if x is types.int64:
        return lambda x: -1.0

@njit
def k1(x):
    return math.sqrt(x)

@njit
def k2(x):
    return math.sqrt(x)

@njit
def k3(x):
    return math.sqrt(x)

print(k1(np.int32(4)), k2(np.int64(4)), k3(np.int32(4)))
"""


def test_a_kept_answer_lowers_to_its_own_implementation_after_an_overload() -> None:
    """A call answered from the memo after an overload was recorded for the same ``sig.args``
    is built with the builtin's implementation, as without the memo (2.0, not the overload's
    -1.0)."""
    out = {}
    for mode in ("on", "off"):
        out[mode] = _run(_IMPL_KEY, mode, NUMBA_DISABLE_CACHE="1").stdout.split()
    assert out["off"] == ["2.0", "-1.0", "2.0"]
    assert out["on"] == out["off"]
