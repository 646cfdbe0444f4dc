"""omniplan warmup: after it, the example plan and the simulations compile nothing and each
planner kernel has one specialisation; the CLI notice appears exactly when kernels are compiled;
a first plan (no lane in the cache) forks the helper process that compiles the plan's later
kernels and the simulation alongside, silently, and the notice's end stops it."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import time

from tests.conftest import REPO_ROOT

_SCRIPT = """
import json, sys
from api.compile_notice import _lane_cached, install
from api.warmup import kernels, warm_all, warm_late
first = warm_all()
lane_cached = _lane_cached()
notice = install(sys.stderr, helper=None)
second = warm_all()
warm_late()  # the helper's kernels are the plan's and the simulation's: nothing new
# planner.kernels' smaller/larger are min/max for floats and for ints (loop bounds), inlined:
# one form per number type, as the builtins they replace had, never a mixed pair.
from numba import types as nt
from planner.kernels import larger, smaller
generic = {"planner.kernels.smaller": smaller, "planner.kernels.larger": larger}
twice = [k for k, d in kernels().items()
         if k.startswith("planner.") and k not in generic and len(d.signatures) > 1]
forms = sorted({str({nt.unliteral(t) for t in sig}) for g in generic.values()
                for sig in g.signatures})
print(json.dumps({"first": list(first.kernels), "compiled_after": notice.kernels, "twice": twice,
                  "lane_cached": lane_cached, "generic_forms": forms}))
"""


def test_after_warmup_nothing_compiles() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=1200,
        check=True,
    )
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["compiled_after"] == 0, proc.stderr[-2000:]
    # One specialisation per planner kernel: each more is compiled again on a fresh install.
    assert out["twice"] == []
    assert set(out["generic_forms"]) <= {"{float64}", "{int64}"}, out["generic_forms"]
    assert "dynamics.simulate._run_lane" in out["first"]
    assert "dynamics.model.inverse_dynamics_batch_kernel" in out["first"]
    assert "compiling kernels" not in proc.stderr
    assert out["lane_cached"]  # a later plan starts no compile helper before its first compile


def test_an_empty_cache_has_no_lane(tmp_path) -> None:
    code = "from api.compile_notice import _lane_cached; print(_lane_cached())"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), PYTHONPATH=str(REPO_ROOT))
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"


def test_expect_planning_starts_the_helper_on_a_first_run_only(monkeypatch) -> None:
    from numba.core import event

    from api import compile_notice

    notice = compile_notice.install(io.StringIO(), helper=lambda: time.sleep(600))
    try:
        monkeypatch.setattr(compile_notice, "_lane_cached", lambda: True)
        compile_notice.expect_planning()
        assert notice.helper is None  # warm: nothing to compile ahead
        monkeypatch.setattr(compile_notice, "_lane_cached", lambda: False)
        compile_notice.expect_planning()
        helper = notice.helper
        assert helper is not None and helper.is_alive()
        compile_notice.expect_planning()
        assert notice.helper is helper  # one helper per process
    finally:
        event.unregister("numba:compile", notice)
        notice.finish()
    assert helper.exitcode is not None  # stopped and reaped, not left running


def test_notice_names_the_first_compile_and_its_time() -> None:
    from numba import njit
    from numba.core import event

    from api.compile_notice import CompileNotice, install

    stream = io.StringIO()
    notice = install(stream)
    assert isinstance(notice, CompileNotice)

    def double(x):
        return 2 * x

    # A kernel of our packages (the notice ignores other libraries' kernels), never cached.
    double.__module__ = "api.test_kernel"
    kernel = njit(double)
    try:
        assert kernel(21) == 42
        assert kernel(21) == 42  # the second call compiles nothing
    finally:
        event.unregister("numba:compile", notice)
    notice.finish()
    lines = stream.getvalue().splitlines()
    assert lines[0] == "omniplan: compiling kernels, first run only …"
    assert lines[1].startswith("omniplan: compiled 1 kernels in ")
    assert len(lines) == 2


def test_the_helper_runs_warm_late_silently(capfd) -> None:
    from api import compile_notice

    def noisy() -> None:
        print("from the helper")
        print("from the helper", file=sys.stderr)

    helper = compile_notice._start_helper(noisy)
    helper.join(timeout=60)
    assert helper.exitcode == 0
    assert capfd.readouterr() == ("", "")  # the helper's output goes nowhere
    helper = compile_notice._start_helper(compile_notice.warm_late)  # the real one
    helper.join(timeout=1200)
    assert helper.exitcode == 0


def test_the_plan_spares_the_helpers_kernels_but_not_its_lane() -> None:
    # The lane is reached by running simulations, which must not run inside a compilation.
    from api.compile_notice import _spare
    from api.warmup import helper_kernels, late_steps
    from dynamics.simulate import LANE_KERNEL, _run_lane

    spare = [k for k, _ in _spare()]
    assert LANE_KERNEL is _run_lane
    assert all(k is not LANE_KERNEL for k in spare)
    assert len(spare) == len(helper_kernels())
    assert late_steps()[-1][0] is LANE_KERNEL  # the helper reaches the lane, last


def test_the_helper_compiles_the_verifications_references_last(monkeypatch) -> None:
    """warm_late's order: the kernels the plan reaches right after its map's (up to the spline's
    arc table), the lane, the profile's from the last, then the verification's references, which
    the plan reaches only after the profile's dense check (each once, nothing left out)."""
    from api import compile_claims, warmup
    from dynamics.simulate import LANE_KERNEL
    from planner.path.splines import _power_table
    from planner.speed.profile import _shaped_states_kernel, _table_reference_kernel
    from planner.speed.reachability import dense_check

    order: list[object] = []

    class Recorder:
        def compile_unclaimed(self, kernel, compile_kernel) -> bool:
            order.append(kernel)
            return True

    monkeypatch.setattr(compile_claims, "install", lambda: Recorder())
    warmup.warm_late()
    steps = [k for k, _ in warmup.late_steps()]
    assert sorted(map(id, order)) == sorted(map(id, steps))
    early = steps.index(_power_table) + 1
    assert order[:early] == steps[:early]
    assert order[early] is LANE_KERNEL
    assert order[early + 1] is dense_check  # the profile's last kernel before the plan meets it
    assert order[-2:] == [_shaped_states_kernel, _table_reference_kernel]
