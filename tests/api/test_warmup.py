"""omniplan warmup: after it, the example plan and the simulations compile nothing; the CLI
notice appears exactly when kernels are compiled."""

from __future__ import annotations

import io
import json
import subprocess
import sys

from tests.conftest import REPO_ROOT

_SCRIPT = """
import json, sys
from api.compile_notice import install
from api.warmup import warm_all
first = warm_all()
notice = install(sys.stderr)
second = warm_all()
print(json.dumps({"first": list(first.kernels), "compiled_after": notice.kernels}))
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
    assert "dynamics.simulate._run_lane" in out["first"]
    assert "dynamics.model.inverse_dynamics_batch_kernel" in out["first"]
    assert "compiling kernels" not in proc.stderr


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
