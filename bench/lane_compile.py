"""Cold compile of the verifying simulation lane alone: CPU time of its first call, this tree vs a
baseline revision, in this run.

The lane (``dynamics.simulate._run_lane`` and the helpers it inlines) is the largest single
compilation of a fresh install's first plan, done by the compile helper process while the plan
prepares its map (``api.compile_notice``). This copies the sources (``bench/first_run.py``'s
copies: this tree, and ``git archive`` of the baseline, default ``main``) into temporary folders
and, alternating between the two, clears each copy's numba cache and times the first call of
``api.warmup._warm_simulation`` in a child process: process CPU time (a busy shared machine
inflates it less than wall time), and the part spent holding numba's LLVM lock (LLVM's own
optimisation and code generation; the rest is numba's typing and lowering). Medians of
``--repeats`` runs each. ``--functions`` also lists, per tree, the CPU each compiled function
took itself (its callees' compilations excluded; medians), the largest first: numba compiles
every helper the lane calls as a function of its own.

Usage: ``python bench/lane_compile.py [--baseline REV] [--repeats N] [--functions]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._report import result  # noqa: E402
from bench.first_run import _archive, _copy_tree  # noqa: E402

# The first call of the lane, with numba's LLVM-lock events summed (the lock nests) and each
# compiled function's own CPU (numba's compile events nest: a callee compiles inside its caller).
_CHILD = """
import json, time
from numba.core import event
llvm = [0.0, 0, 0.0]
own, stack = {}, []
class Lock(event.Listener):
    def on_start(self, ev):
        llvm[1] += 1
        if llvm[1] == 1:
            llvm[2] = time.process_time()
    def on_end(self, ev):
        llvm[1] -= 1
        if llvm[1] == 0:
            llvm[0] += time.process_time() - llvm[2]
class Compile(event.Listener):
    def on_start(self, ev):
        now = time.process_time()
        if stack:
            name, t = stack[-1]
            own[name] = own.get(name, 0.0) + now - t
        f = ev.data["dispatcher"].py_func
        stack.append((f.__module__ + "." + f.__qualname__, now))
    def on_end(self, ev):
        now = time.process_time()
        name, t = stack.pop()
        own[name] = own.get(name, 0.0) + now - t
        if stack:
            stack[-1] = (stack[-1][0], now)
event.register("numba:llvm_lock", Lock())
event.register("numba:compile", Compile())
from api.warmup import _warm_simulation
import dynamics.simulate  # imported before t0: _warm_simulation would import it inside the timing
t0 = time.process_time()
_warm_simulation()
print(json.dumps({"cpu": time.process_time() - t0, "llvm": llvm[0], "own": own}))
"""


def _cold_lane(tree: Path) -> dict:
    """CPU (s) of the lane's first call in ``tree`` with an empty numba cache (``cpu``), its LLVM
    part (``llvm``) and each compiled function's own CPU (``own``, by qualified name)."""
    for cached in tree.rglob("*.nb[ic]"):
        cached.unlink()
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run(
        [sys.executable, "-c", _CHILD],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def _print_functions(tree: str, runs: list[dict]) -> None:
    """Each compiled function's own CPU in ``tree``'s runs (median; absent = 0), largest first."""
    names = {name for run in runs for name in run["own"]}
    own = {n: statistics.median(run["own"].get(n, 0.0) for run in runs) for n in names}
    print(f"{tree}: {len(own)} compiled functions, own CPU s (median of {len(runs)}):")
    for name, cpu in sorted(own.items(), key=lambda item: -item[1]):
        print(f"    {cpu:6.3f}  {name}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="main", help="git revision to compare with")
    parser.add_argument("--repeats", type=int, default=5, help="cold compiles per tree")
    parser.add_argument("--functions", action="store_true", help="each function's own CPU")
    args = parser.parse_args()
    repeats = max(1, args.repeats)
    load = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="omniplan-lane-") as tmp:
        base, this = Path(tmp) / "base", Path(tmp) / "this"
        base.mkdir()
        this.mkdir()
        _archive(args.baseline, base)
        _copy_tree(this)
        runs: dict[str, list[dict]] = {"base": [], "this": []}
        for _ in range(repeats):
            runs["base"].append(_cold_lane(base))
            runs["this"].append(_cold_lane(this))
    med = {
        (tree, key): statistics.median(r[key] for r in rs)
        for tree, rs in runs.items()
        for key in ("cpu", "llvm")
    }
    for tree in ("base", "this"):
        cpus = " ".join(f"{r['cpu']:.2f}" for r in runs[tree])
        print(f"{tree}: CPU s of each cold lane compile: {cpus}")
    if args.functions:
        for tree in ("base", "this"):
            _print_functions(tree, runs[tree])
    for key, what in (("cpu", "CPU"), ("llvm", "CPU holding the LLVM lock")):
        result(
            f"cold compile of the simulation lane, {what} (median of {repeats})",
            med[("this", key)],
            "s",
            baseline=f"same run, revision {args.baseline}",
            baseline_value=med[("base", key)],
            goal="<= 1.0" if key == "cpu" else "",
        )
    end = os.getloadavg()
    print(f"load average  : {load[0]:.2f} at start, {end[0]:.2f} at end (1 min)")


if __name__ == "__main__":
    main()
