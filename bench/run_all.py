"""Run every benchmark and write ``bench/RESULTS.md``: the machine, then every figure as a ratio
against a baseline measured in the same run, with the goal beside it and pass/miss stated.

Each script runs in its own process (so one crash or timeout costs only its own figures) with a
time limit. Figures come from ``RESULT {json}`` lines (``bench/_report.py``); for scripts that
print prose only, a small extractor per script reads the figures out of their text. A script
that is absent, fails, or prints no figure is listed as such — nothing is filled in by hand.

Usage (from the repository root)::

    python bench/run_all.py            # every benchmark, full sizes (several minutes)
    python bench/run_all.py --quick    # smaller sizes, same figures
    python bench/run_all.py --only sim_throughput,scaling --out /tmp/R.md

Every run also keeps its scripts' outcomes in ``bench/RESULTS.json`` (beside ``--out``). A run
with ``--only`` reruns just those scripts and keeps the other scripts' last outcomes, each
stamped with its own date, commit and load average, so one bench can be refreshed without
rerunning the rest; a run without ``--only`` replaces everything.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import re
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path.insert(0, str(BENCH))

from _report import result  # noqa: E402

Figure = dict
Extractor = Callable[[str], list[Figure]]

LIBRARIES = (
    "numpy",
    "scipy",
    "numba",
    "shapely",
    "networkx",
    "fastapi",
    "uvicorn",
    "pydantic",
    "sqlalchemy",
    "httpx",
    "dask",
    "distributed",
    "psutil",
    "scikit-image",
    "skan",
    "toppra",
)


def _silent_result(*args, **kwargs) -> Figure:
    # _report.result prints the RESULT line; extractors only need the dict.
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        return result(*args, **kwargs)


def _num(text: str) -> float:
    return float(text.replace(",", ""))


def _sim_throughput(out: str) -> list[Figure]:
    figs = []
    comp = re.search(r"compiled loop\s*:\s*([\d,.]+) steps/s/core", out)
    py = re.search(r"plain Python\s*:\s*([\d,.]+) steps/s/core", out)
    if comp and py:
        c, p = _num(comp.group(1)), _num(py.group(1))
        figs.append(
            _silent_result(
                "simulation throughput, compiled loop vs plain Python",
                c,
                "steps/s/core",
                baseline="same loop, NUMBA_DISABLE_JIT=1",
                baseline_value=p,
                goal=">= 50",
            )
        )
        figs.append(
            _silent_result(
                "simulation throughput, absolute",
                c,
                "steps/s/core",
                goal=">= 1000000",
                note="an absolute goal, no baseline",
            )
        )
    return figs


def _profile_vs_toppra(out: str) -> list[Figure]:
    figs = []
    if "toppra is not installed" in out:
        return [
            _silent_result(
                "speed profile vs toppra",
                float("nan"),
                "",
                goal="<= 1.005",
                note="not run: toppra absent (pip install toppra)",
            )
        ]
    paths = re.search(r"paths: (\d+)", out)
    n = paths.group(1) if paths else "?"
    t = re.search(r"traversal time ours/toppra, dense-checked: median ([\d.]+), max ([\d.]+)", out)
    if t:
        figs.append(
            _silent_result(
                "traversal time ours / toppra (max over paths, dense-checked)",
                _num(t.group(2)),
                "ratio",
                baseline="toppra, same paths and limits",
                ratio=_num(t.group(2)),
                goal="<= 1.005",
                note=f"{n} paths; median {t.group(1)}",
            )
        )
    w = re.search(r"wall time ours/toppra, dense-checked:\s*median ([\d.]+)", out)
    if w:
        figs.append(
            _silent_result(
                "profile wall time ours / toppra (median, dense-checked)",
                _num(w.group(1)),
                "ratio",
                baseline="toppra seidel solver",
                ratio=_num(w.group(1)),
                goal="<= 0.5",
                note=f"{n} paths",
            )
        )
    return figs


def _territory_time(out: str) -> list[Figure]:
    figs = []
    m = re.search(
        r"nav2 warehouse 1006x1674: .*territory ([\d.]+) s .*raster EDT baseline ([\d.]+) s", out
    )
    if m:
        figs.append(
            _silent_result(
                "territory, Nav2 warehouse",
                _num(m.group(1)),
                "s",
                baseline="scipy EDT raster inflation (no sigma field)",
                baseline_value=_num(m.group(2)),
                note="no goal in DESIGN §7; reported",
            )
        )
    m = re.search(r"example warehouse .*territory ([\d.]+) s .*without σ ([\d.]+) s", out)
    if m:
        figs.append(
            _silent_result(
                "territory, example map",
                _num(m.group(1)),
                "s",
                baseline="scipy EDT raster inflation at 0.05 m (no sigma field)",
                baseline_value=_num(m.group(2)),
            )
        )
    return figs


def _bench_exports(out: str) -> list[Figure]:
    figs = []
    base = re.search(r"baseline path_samples: ([\d.]+) ms", out)
    for m in re.finditer(r"^(\S[^\n]*?)\s+([\d.]+) ms\s+×\s*([\d.]+) baseline", out, re.M):
        figs.append(
            _silent_result(
                f"export {m.group(1).strip()}",
                _num(m.group(2)) / 1e3,
                "s",
                baseline="parsing the plan's path samples",
                baseline_value=_num(base.group(1)) / 1e3 if base else None,
            )
        )
    return figs


def _skeleton_build(out: str) -> list[Figure]:
    figs = []
    for block in re.split(r"\n== ", out)[1:]:
        name = block.split(":", 1)[0].strip()
        vor = re.search(r"Voronoi alone \(baseline\)\s+([\d.]+) ms", block)
        sw = re.search(r"skeleton \+ weights\s+([\d.]+) ms", block)
        if vor and sw:
            figs.append(
                _silent_result(
                    f"skeleton + weights build, {name}",
                    _num(sw.group(1)) / 1e3,
                    "s",
                    baseline="scipy Voronoi alone on the same boundary samples",
                    baseline_value=_num(vor.group(1)) / 1e3,
                    note="DESIGN §7: a few seconds for a 50 m × 30 m map",
                )
            )
        q = re.search(r"query, k = 5 \(median\)\s+([\d.]+) ms", block)
        b = re.search(r"plain Dijkstra \(baseline\)\s+([\d.]+) ms", block)
        if q and b:
            figs.append(
                _silent_result(
                    f"candidate search (k = 5, median), {name}",
                    _num(q.group(1)) / 1e3,
                    "s",
                    baseline="plain Dijkstra without turn costs",
                    baseline_value=_num(b.group(1)) / 1e3,
                )
            )
    return figs


def _plan_latency(out: str) -> list[Figure]:
    figs = []
    total = re.search(r"total\s+([\d.]+) s", out)
    unc = re.search(r"baseline uncached \(prepare_map ([\d.]+) s \+ query\)", out)
    if total:
        t = _num(total.group(1))
        stages = "; ".join(
            f"{m.group(1)} {m.group(2)} s"
            for m in re.finditer(r"^  (\w+)\s+([\d.]+) s$", out, re.M)
            if m.group(1) != "total"
        )
        figs.append(
            _silent_result(
                "plan latency, example map, cached (median total)",
                t,
                "s",
                goal="<= 0.25",
                note=f"stages: {stages}" if stages else "",
            )
        )
        if unc:
            figs.append(
                _silent_result(
                    "plan latency cached vs uncached (prepare_map + query)",
                    t,
                    "s",
                    baseline="uncached query",
                    baseline_value=_num(unc.group(1)) + t,
                )
            )
    bb = re.search(r"baseline without branch and bound: ([\d.]+) s", out)
    if total and bb:
        figs.append(
            _silent_result(
                "plan latency with vs without branch and bound",
                _num(total.group(1)),
                "s",
                baseline="every candidate verified",
                baseline_value=_num(bb.group(1)),
            )
        )
    return figs


def _verification_ratio(out: str) -> list[Figure]:
    figs = []
    loc = re.search(r"verified / lower bound, local:\s+median ([\d.]+), max ([\d.]+)", out)
    if loc:
        figs.append(
            _silent_result(
                "verified traversal time / profile lower bound (local tightening, max)",
                _num(loc.group(2)),
                "ratio",
                baseline="profile lower bound T_lb",
                ratio=_num(loc.group(2)),
                goal="<= 1.15",
                note=f"median {loc.group(1)}",
            )
        )
    narrow = re.search(
        r"narrow aisles \(0.6 m vehicle\), verified / lower bound: median ([\d.]+), max ([\d.]+)"
        r" over (\d+) plans",
        out,
    )
    if narrow:
        figs.append(
            _silent_result(
                "verified time / lower bound, narrow aisles, 0.6 m vehicle (max)",
                _num(narrow.group(2)),
                "ratio",
                baseline="profile lower bound T_lb",
                ratio=_num(narrow.group(2)),
                goal="<= 1.15",
                note=f"median {narrow.group(1)} over {narrow.group(3)} plans (Moving AI, 1.2 m)",
            )
        )
    lu = re.search(r"local / uniform verified time:\s+median ([\d.]+), max ([\d.]+)", out)
    if lu:
        figs.append(
            _silent_result(
                "local tightening vs uniform bisection, verified time (median)",
                _num(lu.group(1)),
                "ratio",
                baseline="uniform bisection",
                ratio=_num(lu.group(1)),
                goal="< 1.0",
                note=f"max {lu.group(2)}",
            )
        )
    return figs


@dataclass(frozen=True)
class Bench:
    """One script: its arguments (full and ``--quick``), time limit and figure extractor."""

    script: str
    args: tuple[str, ...] = ()
    quick_args: tuple[str, ...] = ()
    timeout_s: float = 600.0
    extract: Extractor | None = None
    about: str = ""
    env: dict[str, str] = field(default_factory=dict)


BENCHES = (
    Bench(
        "sim_throughput.py",
        quick_args=("--steps", "100000", "--python-steps", "1000"),
        extract=_sim_throughput,
        about="DESIGN §7 dynamics: plant + controller steps per second per core",
    ),
    Bench(
        "profile_vs_toppra.py",
        quick_args=("--paths", "20"),
        extract=_profile_vs_toppra,
        about="speed profile vs toppra on >= 20 generated paths",
    ),
    Bench(
        "skeleton_vs_raster.py",
        quick_args=("--queries", "10", "--repeats", "1"),
        about="skeleton + weights vs skimage + skan on the example map and Nav2",
    ),
    Bench(
        "skeleton_build.py",
        quick_args=("--queries", "10"),
        extract=_skeleton_build,
        about="skeleton + weights build time per map vs Voronoi alone; candidate search",
    ),
    Bench("territory_time.py", extract=_territory_time, about="territory vs raster inflation"),
    Bench(
        "plan_latency.py",
        quick_args=("--repeat", "2"),
        extract=_plan_latency,
        about="plan latency per stage, example map, cached",
    ),
    Bench(
        "site_rules_latency.py",
        quick_args=("--repeat", "1", "--k", "2"),
        about="plan latency with speed zones + keep-out and with a payload vs plain (no goal)",
    ),
    Bench(
        "verification_ratio.py",
        quick_args=("--narrow", "4"),
        extract=_verification_ratio,
        about="verified time / lower bound; local vs uniform",
    ),
    Bench(
        "long_routes.py",
        quick_args=("--quick",),
        timeout_s=1200.0,
        about="verified plans of 0.56 km and 1.41 km Moving AI routes",
    ),
    Bench(
        "scaling.py",
        quick_args=("--quick",),
        about="build and plan time vs map area and path length, fitted exponents",
    ),
    Bench(
        "batch_throughput.py",
        quick_args=("--quick",),
        about="batch items/s with 1 and 2 workers: local processes and Dask LocalCluster",
    ),
    Bench(
        "service_latency.py",
        quick_args=("--quick",),
        about="plan latency over HTTP vs in-process, example map cached",
    ),
    Bench(
        "load_test.py",
        quick_args=("--quick",),
        about="HTTP load: 50 and 200 concurrent clients, loopback",
    ),
    Bench(
        "first_run.py",
        # the baseline is the revision before issue 12's compile-time work (forceinline, one
        # array layout, lanes on threads, the compile helper), so the ratio is before/after
        args=("--baseline", "6c1daef"),
        quick_args=("--baseline", "6c1daef"),
        timeout_s=900.0,
        about="issue 12: first plan --example after a fresh install (no numba cache)",
    ),
    Bench(
        "lane_compile.py",
        # the baseline is this session's start, before the lane's wrappers and branch were cut
        args=("--baseline", "35787a9", "--repeats", "3"),
        quick_args=("--baseline", "35787a9", "--repeats", "1"),
        timeout_s=900.0,
        about="issue 12: cold compile of the simulation lane alone, CPU",
    ),
    Bench("bench_exports.py", extract=_bench_exports, about="export timings"),
    Bench(
        "geometry_time.py",
        quick_args=("--quick",),
        timeout_s=1800.0,
        about="verified time of skeleton, naive taut-string and time-optimised geometry",
    ),
    Bench(
        "warehouse_scale.py",
        quick_args=("--quick",),
        timeout_s=1500.0,
        about="issue 14: Nav2 build vs SWAGGER, route queries k = 1/5, big-map territory, success",
    ),
    Bench(
        "hostile_load.py",
        quick_args=("--quick",),
        timeout_s=900.0,
        about="plan p95 on the example map while another client hammers a huge map",
    ),
)


def machine() -> dict[str, str]:
    """CPU model, cores, OS, Python and library versions (commit and load are per script)."""
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 0
    versions = {}
    for lib in LIBRARIES:
        try:
            versions[lib] = importlib.metadata.version(lib)
        except importlib.metadata.PackageNotFoundError:
            versions[lib] = "absent"
    return {
        "cpu": cpu,
        "cores": f"{os.cpu_count()} logical, {usable} usable by this process",
        "os": platform.platform(),
        "python": platform.python_version(),
        **{f"{k}": v for k, v in versions.items()},
    }


def _load() -> str:
    try:
        return ", ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "unknown"


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True
        ).stdout.strip()
    except OSError:
        return "unknown"


def _now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")


@dataclass
class Outcome:
    """One script's run: status ("ok", "absent", "failed (rc N)", "timeout"), wall time, the
    figures it printed and its output, stamped with when, at which commit and under which load
    average (1, 5, 15 min, at its start) it ran, and whether with ``--quick``."""

    bench: Bench
    status: str
    seconds: float
    figures: list[Figure]
    output: str
    started: str = field(default_factory=_now)
    commit: str = field(default_factory=_commit)
    load: str = field(default_factory=_load)
    quick: bool = False

    def to_json(self) -> dict:
        return {
            "script": self.bench.script,
            "status": self.status,
            "seconds": self.seconds,
            "figures": self.figures,
            "output": self.output,
            "started": self.started,
            "commit": self.commit,
            "load": self.load,
            "quick": self.quick,
        }

    @classmethod
    def from_json(cls, rec: dict) -> Outcome | None:
        bench = next((b for b in BENCHES if b.script == rec.get("script")), None)
        if bench is None:
            return None  # a script no longer registered: its old figures are dropped
        keys = ("status", "seconds", "figures", "output", "started", "commit", "load", "quick")
        # a record without its stamps says so, rather than taking today's date and commit
        unknown = {"started": "unknown", "commit": "unknown", "load": "unknown"}
        return cls(bench, **{**unknown, **{k: rec[k] for k in keys if k in rec}})


def run_one(bench: Bench, quick: bool) -> Outcome:
    path = BENCH / bench.script
    if not path.is_file():
        return Outcome(bench, "absent", 0.0, [], "", quick=quick)
    cmd = [sys.executable, str(path), *(bench.quick_args if quick else bench.args)]
    stamp = {"started": _now(), "commit": _commit(), "load": _load(), "quick": quick}
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(
            cmd,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=bench.timeout_s,
            env={**os.environ, **bench.env},
        )
    except subprocess.TimeoutExpired as exc:
        out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        return Outcome(bench, "timeout", bench.timeout_s, _figures(bench, out), out, **stamp)
    seconds = time.perf_counter() - t0
    out = proc.stdout + (("\n[stderr]\n" + proc.stderr[-3000:]) if proc.returncode else "")
    status = "ok" if proc.returncode == 0 else f"failed (rc {proc.returncode})"
    return Outcome(bench, status, seconds, _figures(bench, proc.stdout), out, **stamp)


def _figures(bench: Bench, out: str) -> list[Figure]:
    figs = []
    for line in out.splitlines():
        if line.startswith("RESULT "):
            try:
                figs.append(json.loads(line[7:]))
            except json.JSONDecodeError:
                continue
    if bench.extract is not None:
        # Prose figures first, then the script's own RESULT lines (a script may print both).
        figs = bench.extract(out) + figs
    return figs


def _fmt(x: object) -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        if x != x:
            return "n/a"
        if x == 0 or 1e-3 <= abs(x) < 1e6:
            return f"{x:.4g}"
        return f"{x:.3e}"
    return str(x)


def render(info: dict[str, str], outcomes: list[Outcome], written: str) -> str:
    runs = sorted({o.started for o in outcomes if o.status != "absent"})
    span = f"{runs[0]} to {runs[-1]}" if len(runs) > 1 else (runs[0] if runs else written)
    lines = [
        "# Benchmark results",
        "",
        f"Written by `python bench/run_all.py` on {written}; its scripts ran {span} (each "
        "script's own date, commit, load average and `--quick` flag are in the Scripts table, "
        "and each figure's load average beside it). Every ratio is against a baseline measured "
        "in the same run of the same script on the same machine; the goal applies to the ratio "
        "(to the value where there is no baseline). Nothing here is typed in by hand: rerun "
        "the command to reproduce.",
        "",
        "## Machine",
        "",
        "| | |",
        "|---|---|",
        *[f"| {k} | {v} |" for k, v in info.items()],
        "",
        "## Figures",
        "",
        "| figure | value | unit | baseline | baseline value | ratio | goal | result | load |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    n_pass = n_miss = 0
    for o in outcomes:
        for f in o.figures:
            verdict = {True: "**pass**", False: "**miss**", None: "reported"}[f.get("pass")]
            n_pass += f.get("pass") is True
            n_miss += f.get("pass") is False
            note = f" ({f['note']})" if f.get("note") else ""
            lines.append(
                f"| {f['name']}{note} | {_fmt(f.get('value'))} | {f.get('unit', '')} | "
                f"{f.get('baseline') or '—'} | {_fmt(f.get('baseline_value'))} | "
                f"{_fmt(f.get('ratio'))} | {f.get('goal') or '—'} | {verdict} | "
                f"{o.load.split(',')[0]} |"
            )
    lines += [
        "",
        f"{n_pass} goals met, {n_miss} missed.",
        "",
        "## Scripts",
        "",
        "| script | what | status | wall time (s) | figures | ran | commit | load (1, 5, 15 min) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for o in outcomes:
        status = o.status
        if o.status == "ok" and not o.figures:
            status = "ok, but printed no figure the runner understands"
        if o.quick:
            status += " (`--quick`)"
        lines.append(
            f"| `{o.bench.script}` | {o.bench.about} | {status} | {o.seconds:.1f} | "
            f"{len(o.figures)} | {o.started} | {o.commit} | {o.load} |"
        )
    lines += ["", "## Output of each script", ""]
    for o in outcomes:
        if o.status == "absent":
            continue
        text = "\n".join(ln for ln in o.output.splitlines() if not ln.startswith("RESULT "))
        lines += [f"### `{o.bench.script}`", "", "```text", text.strip()[-6000:], "```", ""]
    return "\n".join(lines) + "\n"


def _kept(path: Path) -> dict[str, Outcome]:
    """The outcomes a previous run stored, by script (none if the file is absent or unreadable)."""
    try:
        records = json.loads(path.read_text())["scripts"]
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    kept = {}
    for rec in records:
        o = Outcome.from_json(rec) if isinstance(rec, dict) else None
        if o is not None:
            kept[o.bench.script] = o
    return kept


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes, same figures")
    parser.add_argument("--only", default="", help="comma-separated script stems to run")
    parser.add_argument("--out", type=Path, default=BENCH / "RESULTS.md")
    args = parser.parse_args()
    only = {s.strip().removesuffix(".py") for s in args.only.split(",") if s.strip()}
    unknown = only - {b.script.removesuffix(".py") for b in BENCHES}
    if unknown:
        parser.error(f"--only: no such script(s): {', '.join(sorted(unknown))}")
    store = args.out.with_suffix(".json") if args.out.suffix != ".json" else args.out
    kept = _kept(store) if only else {}
    for bench in BENCHES:
        if only and bench.script.removesuffix(".py") not in only:
            continue
        print(f"running {bench.script} ...", flush=True)
        o = run_one(bench, args.quick)
        print(f"  {o.status}, {o.seconds:.1f} s, {len(o.figures)} figures", flush=True)
        kept[bench.script] = o
    outcomes = [kept[b.script] for b in BENCHES if b.script in kept]
    store.write_text(json.dumps({"scripts": [o.to_json() for o in outcomes]}, indent=1) + "\n")
    args.out.write_text(render(machine(), outcomes, _now()))
    print(f"wrote {args.out} and {store}")


if __name__ == "__main__":
    main()
