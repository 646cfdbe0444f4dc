"""First ``omniplan plan --example`` after a fresh install: wall and CPU time with no numba cache.

A fresh install has no compiled kernels: its first plan compiles them. This copies the sources
(``dynamics``, ``planner``, ``api``; no ``__pycache__``) of this tree, and of a baseline revision
(``git archive``, default ``main``), into temporary folders and runs the example plan in each with
an empty per-map cache (``XDG_CACHE_HOME``), then once more warm. The figures: wall time of the
first run (the goal: <= 10 s on 2 cores) and its CPU time (user + system of the child, and of
the compile helper process it forks and reaps, ``api.compile_notice``; a busy shared machine
inflates CPU time less), against the baseline's, in this run.

``--kernels`` also lists, per run, each kernel the plan process and its compile helper compiled
(outermost compilations, from numba's compile events) with its CPU and wall time and when it
started, then the plan process's own CPU time and lifetime, how long it waited for kernels the
helper was compiling, and the helper's CPU time (busy against idle: CPU against wall).

Usage: ``python bench/first_run.py [--baseline REV] [--no-baseline] [--kernels]``
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._report import result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dynamics", "planner", "api")
_CLI = "import sys; sys.argv[0] = 'omniplan'; from api.cli import main; main()"
# The CLI with a listener that appends one "pid CPU wall start name" line per outermost compile
# (start: s since the launch, FIRST_RUN_T0) to the file FIRST_RUN_KERNELS names, in the plan
# process and in the compile helper it forks alike; at its exit the plan process appends
# "pid END CPU wall waited": its own CPU and lifetime and the wall time it waited for the
# helper's claims (api.compile_claims).
_CLI_KERNELS = (
    """
import atexit, os, time
from numba.core import event
from api import compile_claims
T0 = float(os.environ["FIRST_RUN_T0"])
stack = []
def line(text):
    with open(os.environ["FIRST_RUN_KERNELS"], "a") as out:
        out.write(f"{os.getpid()} {text}\\n")
class Timer(event.Listener):
    def on_start(self, ev):
        stack.append((time.process_time(), time.perf_counter(), time.time()))
    def on_end(self, ev):
        c0, w0, t0 = stack.pop()
        if not stack:
            f = ev.data["dispatcher"].py_func
            cpu, wall = time.process_time() - c0, time.perf_counter() - w0
            line(f"{cpu:.3f} {wall:.3f} {t0 - T0:.3f} {f.__module__}.{f.__name__}")
event.register("numba:compile", Timer())
claims, install, plan_pid = [], compile_claims.install, os.getpid()
def installing(*args, **kwargs):
    claims.append(install(*args, **kwargs))
    return claims[-1]
compile_claims.install = installing
def ended():
    if os.getpid() == plan_pid:
        waited = sum(c.waited_s for c in claims)
        line(f"END {time.process_time():.3f} {time.time() - T0:.3f} {waited:.3f}")
atexit.register(ended)
"""
    + _CLI
)


def _copy_tree(dest: Path) -> None:
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, dest / pkg, ignore=shutil.ignore_patterns("__pycache__"))


def _archive(rev: str, dest: Path) -> None:
    tar = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, *PACKAGES], capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=tar, check=True)


def _run(tree: Path, cache: Path, code: str = _CLI) -> tuple[float, float, str, int]:
    """Wall (s), CPU (s, user + system), stderr and process id of one ``omniplan plan
    --example``."""
    env = dict(os.environ, PYTHONPATH=str(tree), XDG_CACHE_HOME=str(cache))
    env["FIRST_RUN_KERNELS"] = str(cache.parent / "kernels.txt")
    env["FIRST_RUN_T0"] = repr(time.time())
    env.pop("NUMBA_CACHE_DIR", None)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-c", code, "plan", "--example"],
        cwd=tree,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    _, err = proc.communicate()
    wall = time.perf_counter() - t0
    if proc.returncode:
        raise subprocess.CalledProcessError(proc.returncode, proc.args, stderr=err)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, err, proc.pid


def _measure(label: str, fill, kernels: bool = False) -> tuple[float, float, float]:
    with tempfile.TemporaryDirectory(prefix=f"omniplan-first-{label}-") as tmp:
        tree, cache = Path(tmp) / "src", Path(tmp) / "cache"
        tree.mkdir()
        fill(tree)
        wall, cpu, err, pid = _run(tree, cache, _CLI_KERNELS if kernels else _CLI)
        listed = cache.parent / "kernels.txt"
        rows = listed.read_text().splitlines() if listed.exists() else []
        warm_wall, _, _, _ = _run(tree, cache)
    notice = [ln for ln in err.splitlines() if ln.startswith("omniplan: compiled")]
    print(
        f"{label:9s}: first run {wall:6.1f} s wall, {cpu:6.1f} s CPU; warm run {warm_wall:5.1f} s"
        + (f"  ({notice[0][10:]})" if notice else "")
    )
    ended = [row.split() for row in rows if row.split()[1] == "END"]
    for row in rows:
        who, c, w, at, name = row.split(" ", 4)
        if c == "END":
            continue
        who = "plan  " if int(who) == pid else "helper"
        print(f"    {who} {float(c):6.2f} s CPU {float(w):6.2f} s wall at {float(at):6.2f}  {name}")
    if ended:
        _, _, plan_cpu, plan_wall, waited = ended[0]
        # The helper is the plan's child: the run's CPU less the plan's own.
        print(
            f"    plan process {float(plan_cpu):.2f} s CPU over {float(plan_wall):.2f} s, waited"
            f" {float(waited):.2f} s for the helper's claims; helper {cpu - float(plan_cpu):.2f}"
            " s CPU"
        )
    return wall, cpu, warm_wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="main", help="git revision to compare with")
    parser.add_argument("--no-baseline", action="store_true", help="measure this tree only")
    parser.add_argument("--quick", action="store_true", help="same run (it has no size knob)")
    parser.add_argument("--kernels", action="store_true", help="list each kernel's compile time")
    args = parser.parse_args()
    load = os.getloadavg()
    base = None
    if not args.no_baseline:
        base = _measure(args.baseline, lambda d: _archive(args.baseline, d), args.kernels)
    this = _measure("this tree", _copy_tree, args.kernels)
    base_label = f"same run, revision {args.baseline}" if base else ""
    # The wall goal is absolute (<= 10 s on 2 cores), so it applies to the value (the baseline's
    # figure beside it); the CPU time must not exceed the baseline's.
    result(
        "first plan --example after a fresh install, wall",
        this[0],
        "s",
        baseline=base_label,
        baseline_value=base[0] if base else None,
        ratio=this[0],
        goal="<= 10",
        note="goal on the value (s), 2 cores; wall time depends on the load",
    )
    result(
        "first plan --example after a fresh install, CPU",
        this[1],
        "s",
        baseline=base_label,
        baseline_value=base[1] if base else None,
        goal="<= 1.0" if base else "",
    )
    end = os.getloadavg()
    print(f"load average  : {load[0]:.2f} at start, {end[0]:.2f} at end (1 min)")


if __name__ == "__main__":
    main()
