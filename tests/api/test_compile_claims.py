"""Compile claims (api.compile_claims): a kernel another process is compiling is waited for and
loaded from the disk cache, not compiled a second time; while waiting at the top level this
process compiles the spare kernels nobody has claimed, and leaves those claimed alone."""

from __future__ import annotations

import fcntl
import importlib
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from numba import float64
from numba.core import event
from numba.core.caching import FunctionCache

from api import compile_claims
from tests.conftest import REPO_ROOT

# Three cached kernels of a module of their own (numba caches beside a real source file).
_MODULE = """
from numba import njit

@njit(cache=True)
def slow(x):
    return x + 1.0

@njit(cache=True)
def spare(x):
    return x * 2.0

@njit(cache=True)
def taken(x):
    return x * 3.0
"""

# Another process: claims `names` of the probe module, says so, waits, then compiles them (under
# its claims, so into the cache) and ends, giving the claims back.
_HOLDER = """
import importlib, sys, time
from numba import float64
from api import compile_claims
sys.path.insert(0, sys.argv[1])
probe = importlib.import_module(sys.argv[4])
claims = compile_claims.install(packages=(sys.argv[4],))
names = sys.argv[5:]
for name in names:
    assert claims.take(compile_claims.claim_path(getattr(probe, name)._cache), wait=False)
open(sys.argv[3], "w").close()
time.sleep(1.0)  # long enough for the test process to reach the claimed kernel and wait
for name in names:
    getattr(probe, name).compile((float64,))  # argument types only, as a call compiles
"""


class _Compiled(event.Listener):
    def __init__(self) -> None:
        self.names: list[str] = []

    def on_start(self, ev: event.Event) -> None:
        self.names.append(ev.data["dispatcher"].py_func.__name__)

    def on_end(self, ev: event.Event) -> None:
        pass


def _name(tmp_path: Path) -> str:
    return f"claims_probe_{tmp_path.name}"  # a module of its own per test


def _probe(tmp_path: Path, monkeypatch):
    """The probe module, importable by name (numba's cache entries name their module)."""
    (tmp_path / f"{_name(tmp_path)}.py").write_text(_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    return importlib.import_module(_name(tmp_path))


def _hold(tmp_path: Path, *names: str) -> subprocess.Popen:
    """A process holding the claims of ``names`` until it has compiled them (about 1 s)."""
    ready = tmp_path / "ready"
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(tmp_path), "-", str(ready), _name(tmp_path), *names],
        env=env,
    )
    deadline = time.monotonic() + 120
    while not ready.exists():
        assert holder.poll() is None, "the holder process failed"
        assert time.monotonic() < deadline
        time.sleep(0.02)
    return holder


@pytest.fixture
def compiled():
    listener = _Compiled()
    event.register("numba:compile", listener)
    yield listener
    event.unregister("numba:compile", listener)
    compile_claims.uninstall()


def test_a_kernel_claimed_elsewhere_is_loaded_not_compiled(tmp_path, monkeypatch, compiled) -> None:
    probe = _probe(tmp_path, monkeypatch)
    holder = _hold(tmp_path, "slow")
    compile_claims.install(packages=(probe.__name__,))
    assert probe.slow(1.0) == 2.0
    assert holder.wait(timeout=120) == 0
    assert compiled.names == []  # waited for the holder, then loaded its compilation
    assert compile_claims._active.waited_s > 0.0  # it did wait (the holder had not saved yet)
    assert probe.slow.stats.cache_hits[probe.slow.signatures[0]] == 1
    assert not compile_claims._active._held  # nothing left claimed


def test_without_claims_both_processes_compile(tmp_path, monkeypatch, compiled) -> None:
    # The same race with claims off in this process: it compiles too (what claims prevent).
    probe = _probe(tmp_path, monkeypatch)
    holder = _hold(tmp_path, "slow")
    assert probe.slow(1.0) == 2.0
    assert holder.wait(timeout=120) == 0
    assert compiled.names == ["slow"]


def test_waiting_compiles_unclaimed_spares_and_leaves_claimed_ones(
    tmp_path, monkeypatch, compiled
) -> None:
    probe = _probe(tmp_path, monkeypatch)
    holder = _hold(tmp_path, "slow", "taken")
    spares = [(k, lambda k=k: k.compile((float64,))) for k in (probe.spare, probe.taken)]
    compile_claims.install(spare=lambda: spares, packages=(probe.__name__,))
    assert probe.slow(1.0) == 2.0
    assert holder.wait(timeout=120) == 0
    # While the holder had "slow", this process compiled "spare" (unclaimed) and not "taken".
    assert compiled.names == ["spare"]
    assert probe.spare.signatures and not probe.taken.signatures
    assert probe.taken(1.0) == 3.0  # the holder's compilation, from the cache
    assert compiled.names == ["spare"]


def test_compile_unclaimed_runs_only_under_a_free_claim(tmp_path, monkeypatch, compiled) -> None:
    probe = _probe(tmp_path, monkeypatch)
    claims = compile_claims.install(packages=(probe.__name__,))
    path = compile_claims.claim_path(probe.spare._cache)
    fd = os.open(path, os.O_RDWR | os.O_CREAT)  # another open file: flock sees another owner
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        assert not claims.compile_unclaimed(probe.spare, lambda: probe.spare.compile((float64,)))
        assert not probe.spare.signatures
    finally:
        os.close(fd)
    assert claims.compile_unclaimed(probe.spare, lambda: probe.spare.compile((float64,)))
    assert probe.spare.signatures
    assert not claims._held


def test_a_claim_that_cannot_be_made_does_not_stop_compiling(tmp_path) -> None:
    claims = compile_claims.Claims()
    blocker = tmp_path / "file"
    blocker.write_text("")  # a file where the claim's directory would be
    assert claims.take(str(blocker / "kernel.claim"), wait=False)
    assert not claims._held


def test_without_numbas_cache_internals_install_claims_nothing(monkeypatch, compiled) -> None:
    from numba.core.caching import CacheImpl

    monkeypatch.delattr(CacheImpl, "filename_base")
    assert not compile_claims.numba_supports_claims()
    loaded = FunctionCache.load_overload
    claims = compile_claims.install()
    assert not claims.enabled
    assert compile_claims._active is None  # nothing hooked: numba compiles as it does
    assert FunctionCache.load_overload is loaded
    ran = []
    assert claims.compile_unclaimed(object(), lambda: ran.append(1))  # compiled, not claimed
    assert ran == [1]
