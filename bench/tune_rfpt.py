"""The documented sweep behind the ``tuned`` preset: the position-channel A of RFPT.

The seed's position A = 1e-6 was evidently meant for a force-like quantity; on accelerations the
per-cycle contraction 1 − |K| A B f′ is 0.996 and RFPT barely adapts. This sweep re-expresses it:
on ``seed-turns`` with the burden (speed 1, nominal model), it runs rfpt6 and rfpt5 over a log grid
of A_pos (all other gains at the ``tuned`` preset), each with the controller's model at three
identification errors (mass × 0.8, 1.0, 1.2), then refines the grid around rfpt6's best value, and
prints RMS position and orientation errors per value.

Criterion: the tuned value minimises rfpt6's *worst-case* RMS position error over the three model
errors, among values where every run completes without rollover and the predicted per-cycle factor
1 − |K| A B f′ stays inside (−1, 1) for every model (f′ = model mass / true mass, the slope of the
realised acceleration in the deformed input); rounded down to two significant digits. Within the
basin the error falls monotonically with A, so an exact-model optimum would sit at the basin's
edge (|K| A = 2) and leave it as soon as the model overestimates the mass: the sweep shows this —
past the edge the iteration no longer converges and the error jumps (the sigmoid keeps it bounded,
as a 500 Hz chatter of r_def instead of a divergence). All lanes of a stage run in one compiled
call.

Run: ``python bench/tune_rfpt.py`` (add ``--json`` for machine-readable output).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dynamics.control import PRESETS  # noqa: E402
from dynamics.experiments import Experiment, run_experiments  # noqa: E402

#: The coarse grid (s²/m); |K| A = 2 (A = 5e-4) is the edge of the basin for f′ = 1.
COARSE_GRID = (
    1e-6, 3e-6, 1e-5, 3e-5, 6e-5, 1e-4, 1.5e-4, 2e-4, 2.5e-4, 3e-4, 3.5e-4, 4e-4, 4.5e-4, 5e-4,
    5.5e-4, 6e-4,
)  # fmt: skip
KINDS = ("rfpt6", "rfpt5")
MODEL_MASS_SCALES = (0.8, 1.0, 1.2)
SCENARIO = "seed-turns"


def _sweep(values: list[float]) -> list[dict]:
    experiments = [
        Experiment(
            scenario=SCENARIO,
            controller=kind,
            burden=True,
            model_mass_scale=scale,
            gains=(("a_pos_s2pm", a),),
        )
        for kind in KINDS
        for a in values
        for scale in MODEL_MASS_SCALES
    ]
    runs = run_experiments(experiments)
    rows = []
    for i in range(0, len(runs), len(MODEL_MASS_SCALES)):
        group = runs[i : i + len(MODEL_MASS_SCALES)]
        summaries = [run.result.summary() for run in group]
        row = {
            "controller": group[0].experiment.controller,
            "a_pos_s2pm": dict(group[0].experiment.gains)["a_pos_s2pm"],
            "completed": all(
                bool(s["completed"]) and s["rollover_time_s"] is None for s in summaries
            ),
        }
        row["in_basin"] = in_basin(row["a_pos_s2pm"])
        for run, s in zip(group, summaries, strict=True):
            tag = f"x{run.experiment.model_mass_scale:g}"
            row[f"rms_position_error_m_{tag}"] = s["rms_position_error_m"]
            row[f"rms_orientation_error_rad_{tag}"] = s["rms_orientation_error_rad"]
        row["worst_rms_position_error_m"] = max(s["rms_position_error_m"] for s in summaries)
        rows.append(row)
    return rows


def predicted_factors(a_pos_s2pm: float) -> list[float]:
    """Per-cycle factors 1 − |K| A B f′ of the position channel, one per model mass scale."""
    tuned = PRESETS["tuned"]
    gain = abs(tuned["k_pos_mps2"]) * a_pos_s2pm * tuned["b_pos"]
    return [1.0 - gain * f for f in MODEL_MASS_SCALES]


def in_basin(a_pos_s2pm: float) -> bool:
    """Whether the fixed point is locally attractive for every model of the sweep."""
    return all(abs(q) < 1.0 for q in predicted_factors(a_pos_s2pm))


def _best(rows: list[dict], kind: str) -> dict:
    ok = [r for r in rows if r["controller"] == kind and r["completed"] and r["in_basin"]]
    if not ok:
        raise SystemExit(f"no {kind} run completed without rollover; the sweep cannot choose")
    return min(ok, key=lambda r: r["worst_rms_position_error_m"])


def _refined_grid(best_a: float) -> list[float]:
    """Seven values across the coarse neighbours of the best value, log-spaced."""
    grid = np.array(COARSE_GRID)
    i = int(np.argmin(np.abs(grid - best_a)))
    lo = grid[max(i - 1, 0)]
    hi = grid[min(i + 1, grid.size - 1)]
    return [float(v) for v in np.geomspace(lo, hi, 9)[1:-1]]


def sweep() -> dict:
    """Run the coarse and refined sweeps; return the rows and the chosen value."""
    start = time.perf_counter()
    rows = _sweep(list(COARSE_GRID))
    refined = _refined_grid(_best(rows, "rfpt6")["a_pos_s2pm"])
    rows += _sweep(refined)
    rows.sort(key=lambda r: (r["controller"], r["a_pos_s2pm"]))
    best6 = _best(rows, "rfpt6")
    best5 = _best(rows, "rfpt5")
    # Rounded down so that the preset stays inside the basin the sweep required.
    exponent = math.floor(math.log10(best6["a_pos_s2pm"])) - 1
    chosen = math.floor(best6["a_pos_s2pm"] / 10.0**exponent) * 10.0**exponent
    chosen = float(f"{chosen:.2g}")
    return {
        "scenario": SCENARIO,
        "burden": True,
        "rows": rows,
        "best_rfpt6": best6,
        "best_rfpt5": best5,
        "chosen_a_pos_s2pm": chosen,
        "preset_a_pos_s2pm": PRESETS["tuned"]["a_pos_s2pm"],
        "wall_s": time.perf_counter() - start,
    }


def main() -> None:
    out = sweep()
    if "--json" in sys.argv[1:]:
        print(json.dumps(out, indent=2))
        return
    print(
        f"RFPT position-A sweep on {out['scenario']} with the burden (other gains: tuned); "
        f"RMS position error (m) with the model's mass × {MODEL_MASS_SCALES}"
    )
    tags = [f"x{s:g}" for s in MODEL_MASS_SCALES]
    head = "".join(f"{'pos ' + t:>12}" for t in tags)
    print(
        f"{'controller':>10} {'A_pos s²/m':>11}{head} {'worst':>11} {'q3 x1 rad':>11} "
        f"{'ok':>4} {'basin':>6}"
    )
    for r in out["rows"]:
        cells = "".join(f"{r[f'rms_position_error_m_{t}']:>12.4g}" for t in tags)
        print(
            f"{r['controller']:>10} {r['a_pos_s2pm']:>11.3g}{cells} "
            f"{r['worst_rms_position_error_m']:>11.4g} {r['rms_orientation_error_rad_x1']:>11.4g} "
            f"{'yes' if r['completed'] else 'NO':>4} {'in' if r['in_basin'] else 'OUT':>6}"
        )
    for kind in KINDS:
        b = out[f"best_{kind}"]
        print(
            f"best {kind}: A_pos = {b['a_pos_s2pm']:.3g} "
            f"(worst-case RMS pos {b['worst_rms_position_error_m']:.4g} m)"
        )
    print(
        f"chosen tuned A_pos = {out['chosen_a_pos_s2pm']:.2g} s²/m "
        f"(preset now {out['preset_a_pos_s2pm']:.2g}); sweep wall time {out['wall_s']:.2f} s"
    )


if __name__ == "__main__":
    main()
