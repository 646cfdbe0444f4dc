"""Share a first run's compiling between processes: one claim per kernel in numba's disk cache.

numba compiles a kernel on its first call and saves it in its on-disk cache; it looks there before
compiling. A first plan and its compile helper (``api.compile_notice``) would still compile the
same kernel twice whenever both reach it before either has saved it (seen: ``dense_check``, ~2 s
of CPU, in both). With claims installed, a process that misses one of omniplan's kernels in the
cache takes the kernel's claim before compiling it: an exclusive ``flock`` on a file beside the
cache entry (``<kernel's cache name>.claim``), given back once the kernel is saved. A process that
finds the claim taken waits for it and then loads the kernel from the cache.

No two processes wait for each other: a process holds claims only along one chain of nested
compilations (a kernel's claim while its callees compile), waits only for a callee of the
innermost one, and numba's call graphs have no cycles. A process that would wait holding no claim
(a top-level kernel: the plan reaching what the helper is compiling) first compiles the spare
kernels nobody has claimed (``Claims.spare``) rather than idle; nested, it only waits (compiling an
unrelated kernel while holding a claim could make the two processes wait for each other).

A compilation that fails keeps its claim until its process ends (the kernel is not saved, so the
other process then compiles it itself). Claims cover only the ``PACKAGES`` kernels of the
processes that installed them (``install``); any other process compiles as numba does.

Claims hook numba's cache internals (``FunctionCache.load_overload``/``save_overload``, a cache's
``_impl.filename_base`` and ``_py_func``, a dispatcher's ``_cache``); pyproject.toml bounds numba
to the versions known to have them, and ``install`` checks they exist: without them it claims
nothing (each process compiles as numba does) rather than fail.
"""

from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Callable, Iterable

from numba.core.caching import CacheImpl, FunctionCache
from numba.core.dispatcher import Dispatcher

#: Packages whose kernels are claimed.
PACKAGES = ("dynamics.", "planner.")

#: A kernel that may be compiled ahead of its first call, and how (compiles or loads it).
Spare = tuple[object, Callable[[], object]]


class Claims:
    """The claims this process holds, and what it compiles instead of waiting.

    Attributes:
        packages: prefixes of the modules whose kernels are claimed.
        spare: called when this process would wait for a top-level kernel; its ``(kernel,
            compile)`` pairs are compiled, each if nobody has claimed it.
        waited_s: wall time spent waiting for another process's claims (s).
        enabled: whether claims are made (False when numba lacks the internals they hook: then
            ``compile_unclaimed`` just compiles).
    """

    def __init__(
        self,
        spare: Callable[[], Iterable[Spare]] | None = None,
        packages: tuple[str, ...] = PACKAGES,
        enabled: bool = True,
    ) -> None:
        self.spare = spare
        self.packages = packages
        self.enabled = enabled
        self.waited_s = 0.0
        self._held: dict[str, int] = {}

    def holds(self, path: str) -> bool:
        """Whether this process holds the claim ``path`` (a claim file, ``claim_path``)."""
        return path in self._held

    def take(self, path: str, wait: bool) -> bool:
        """Take the claim ``path`` (waiting for it if ``wait``); False if another process holds it
        and ``wait`` is False. Taking a claim this process holds, or one that cannot be made (a
        directory this process may not write), is a no-op (True)."""
        if path in self._held:
            return True
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError:
            return True  # no claim can be made there: compile unclaimed, as numba does
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if not wait:
                os.close(fd)
                return False
            t0 = time.perf_counter()
            fcntl.flock(fd, fcntl.LOCK_EX)
            self.waited_s += time.perf_counter() - t0
        self._held[path] = fd
        return True

    def give_back(self, path: str) -> None:
        """Give back the claim ``path`` if this process holds it."""
        fd = self._held.pop(path, None)
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def compile_unclaimed(self, kernel: object, compile_kernel: Callable[[], object]) -> bool:
        """Run ``compile_kernel`` (which compiles, or loads, the dispatcher ``kernel``) under the
        kernel's claim unless another process holds it (then False, nothing run)."""
        if not self.enabled:
            compile_kernel()
            return True
        path = claim_path(kernel._cache)
        if self.holds(path) or not self.take(path, wait=False):
            return False
        try:
            compile_kernel()
        finally:
            self.give_back(path)
        return True

    def _compile_spare(self) -> None:
        if self.spare is not None:
            for kernel, compile_kernel in self.spare():
                self.compile_unclaimed(kernel, compile_kernel)


#: The claims of this process once ``install`` has run.
_active: Claims | None = None
_load_overload = FunctionCache.load_overload
_save_overload = FunctionCache.save_overload


def claim_path(cache: FunctionCache) -> str:
    """The claim file of a kernel's cache entry: beside its index, in the cache directory."""
    return os.path.join(cache.cache_path, cache._impl.filename_base + ".claim")


def _claimed_load(self: FunctionCache, sig, target_context):
    found = _load_overload(self, sig, target_context)
    claims = _active
    module = getattr(self._py_func, "__module__", None) or ""
    if found is not None or claims is None or not module.startswith(claims.packages):
        return found
    path = claim_path(self)
    if claims.holds(path):
        return None  # this process compiles it (numba then saves it: ``_claimed_save``)
    if not claims.take(path, wait=False):
        if not claims._held:
            claims._compile_spare()
        claims.take(path, wait=True)
    # The other process may have saved it since the first look (then its claim was free).
    found = _load_overload(self, sig, target_context)
    if found is not None:
        claims.give_back(path)
    return found


def _claimed_save(self: FunctionCache, sig, data) -> None:
    try:
        _save_overload(self, sig, data)
    finally:
        if _active is not None:
            _active.give_back(claim_path(self))


def numba_supports_claims() -> bool:
    """Whether this numba has the cache internals claims hook (see the module docstring): the
    methods and properties on the classes, and the instance attributes their constructors set."""
    cache_init = FunctionCache.__init__.__code__.co_names
    caching_init = Dispatcher.enable_caching.__code__.co_names
    return (
        callable(getattr(FunctionCache, "load_overload", None))
        and callable(getattr(FunctionCache, "save_overload", None))
        and isinstance(getattr(FunctionCache, "cache_path", None), property)
        and isinstance(getattr(CacheImpl, "filename_base", None), property)
        and {"_impl", "_py_func"} <= set(cache_init)
        and "_cache" in caching_init
    )


def install(
    spare: Callable[[], Iterable[Spare]] | None = None, packages: tuple[str, ...] = PACKAGES
) -> Claims:
    """Claim this process's compilations of ``packages``' kernels from now on (see the module
    docstring); ``spare``: what to compile instead of waiting (``Claims.spare``). Installing
    again replaces the claims. Without the numba internals claims hook
    (``numba_supports_claims``), claims nothing: the returned ``Claims`` is not ``enabled``."""
    global _active
    if not numba_supports_claims():
        return Claims(spare, packages, enabled=False)
    FunctionCache.load_overload = _claimed_load
    FunctionCache.save_overload = _claimed_save
    _active = Claims(spare, packages)
    return _active


def uninstall() -> None:
    """Compile as numba does again (claims still held are given back)."""
    global _active
    if _active is not None:
        for path in list(_active._held):
            _active.give_back(path)
    _active = None
    FunctionCache.load_overload = _load_overload
    FunctionCache.save_overload = _save_overload
