"""A lower μ or traction fraction never makes a route faster, and on a straight route driven at a
fixed heading neither does a heavier or higher payload: the verified (closed-loop) time never
shrinks along each sweep.

Why the payload sweeps use the straight route: there eq. (1) gives F_f,i = (2/3) m S̈·f_i and
F_z,i = (m/3)(g − (2h/R) S̈·e_i), so the admissible accelerations are
{S̈ : max_i S̈·e_i <= (1 − 0.1) g R / (2h)} (F_safe = 10 % of the static load) ∩
{|S̈·f_i| <= 3 F_motor / (2m)}: both shrink as h or m grow. While the yaw turns, a payload on the
axis adds mass (and traction, ∝ m) but no Θ33, so a heavier load can turn *faster*: the quarter
arc below is 0.8 % faster with 120 kg than with none. Lower μ or traction fraction shrink the
admissible set on every route.
"""

from __future__ import annotations

import numpy as np
import pytest

from dynamics import Vehicle
from dynamics.payload import OperatingLimits, Payload
from planner.path.analytic_paths import ArcPath, StraightPath
from planner.path.heading import make_heading
from planner.speed.profile import time_optimal_profile
from planner.verify.local import verify_local
from planner.verify.verdict import VerifySettings

#: A quarter turn of radius 2 m: tight enough that tip-over and traction bind.
ARC = ArcPath((0.0, 0.0), 2.0, 0.0, 0.5 * np.pi * 2.0)
HEADING = make_heading(ARC, 0.5 * np.pi, np.pi, "tangent")
LINE = StraightPath((0.0, 0.0), 0.0, 6.0)
FIXED = make_heading(LINE, 0.0, 0.0, "fixed", offset_rad=0.0)
SETTINGS = VerifySettings()
#: The verification's local tightening stops within its bisection tolerance; a sweep step may
#: look faster by at most that much without contradicting physics.
SLACK = 1.0 + SETTINGS.bisect_tolerance


def _times(vehicle: Vehicle, route: str) -> tuple[float, float]:
    path, heading = (ARC, HEADING) if route == "arc" else (LINE, FIXED)
    prof = time_optimal_profile(path, heading, vehicle, ds_m=0.05)
    verified = verify_local(prof, lambda s: np.full(np.shape(s), 1.0), SETTINGS)
    assert verified.verdict.passed, verified.verdict.reasons
    return prof.duration_s, verified.profile.duration_s


SWEEPS = {
    "payload mass": (
        "line",
        [Vehicle(mu=None, payload=Payload(m, (0.0, 0.0), 0.8)) for m in (0.0001, 60.0, 120.0)],
    ),
    "payload height": (
        "line",
        # Strong motors, so that tip-over (not the motors) binds.
        [
            Vehicle(mu=None, motor_force_max_n=5000.0, payload=Payload(120.0, (0.0, 0.0), h))
            for h in (0.3, 0.8, 1.4)
        ],
    ),
    "mu": ("arc", [Vehicle(mu=m) for m in (0.8, 0.6, 0.4)]),
    "traction fraction": (
        "arc",
        [Vehicle(operating=OperatingLimits(traction_fraction=f)) for f in (1.0, 0.8, 0.6)],
    ),
}


@pytest.mark.parametrize("sweep", sorted(SWEEPS))
def test_worse_vehicle_is_never_faster(sweep: str) -> None:
    route, vehicles = SWEEPS[sweep]
    times = [_times(v, route) for v in vehicles]
    bounds = [t[0] for t in times]
    verified = [t[1] for t in times]
    # The lower bound is monotone exactly (the admissible set shrinks) ...
    assert all(b1 >= b0 * (1 - 1e-9) for b0, b1 in zip(bounds, bounds[1:], strict=False))
    # ... and strictly here: every sweep step binds on this route.
    assert bounds[-1] > bounds[0] * 1.01
    # The verified time too, to within the verification's bisection tolerance.
    assert all(v1 * SLACK >= v0 for v0, v1 in zip(verified, verified[1:], strict=False))
