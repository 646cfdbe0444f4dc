"""PNG figure of one closed-loop run, laid out as the seed's Fig. 1–3.

Rows: tracking in the plane and of the orientation; position and orientation error; desired vs
realised accelerations (translational and rotational); vertical forces with the F_safe line and the
drive power, all vs time. matplotlib is imported inside the function so that importing the CLI
stays fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dynamics.limits import wheel_rim_speed_coefficients
from dynamics.reference import Reference
from dynamics.vehicle import Vehicle


def drive_power_w(vehicle: Vehicle, result: Any) -> np.ndarray:
    """Mechanical power the three drives deliver, Σ F_f,i · (rim speed along f_i) (W), Shape (K,).

    ``result`` is a ``dynamics.simulate.LaneResult`` (recorded pose, velocity and drive series).
    """
    rim = wheel_rim_speed_coefficients(
        vehicle, result.pose[:, 2], result.velocity[:, :2], result.velocity[:, 2]
    )
    return np.sum(np.asarray(result.drive) * rim, axis=1)


def plot_simulation(
    path: str | Path,
    reference: Reference,
    result: Any,
    vehicle: Vehicle,
    title: str = "",
) -> Path:
    """Write the seed-style figure of a run to ``path`` (PNG) and return the path.

    Args:
        path: output file; its suffix picks the format (``.png``).
        reference: the nominal motion the run tracked (sampled every ``dt_s``).
        result: the ``LaneResult`` of the run (series recorded at a decimation of the steps).
        vehicle: the exact vehicle (its F_safe and geometry for the power).
        title: figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    t = np.asarray(result.t)
    # The reference sample at each recorded instant (the run records every few steps).
    rows = np.clip(np.rint(t / reference.dt_s).astype(int), 0, reference.pose.shape[0] - 1)
    nominal = reference.pose[rows]

    fig, axes = plt.subplots(4, 2, figsize=(12, 13), constrained_layout=True)
    (ax_xy, ax_q), (ax_pe, ax_qe), (ax_a, ax_aq), (ax_fz, ax_p) = axes
    _tracking_row(ax_xy, ax_q, t, reference, nominal, result)
    _error_row(ax_pe, ax_qe, t, nominal, result)
    _acceleration_row(ax_a, ax_aq, t, reference.accel[rows], result)
    _force_row(ax_fz, ax_p, t, vehicle, result)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _tracking_row(ax_xy, ax_q, t: np.ndarray, reference: Reference, nominal, result: Any) -> None:
    """Nominal vs realised path in the plane (m) and orientation q3 (rad) vs time (s);
    ``nominal``: the reference pose at each recorded instant, shape (K, 3)."""
    ax_xy.plot(reference.pose[:, 0], reference.pose[:, 1], "k--", lw=1, label="nominal")
    ax_xy.plot(result.pose[:, 0], result.pose[:, 1], "C0", lw=1.2, label="realised")
    ax_xy.set(xlabel="x (m)", ylabel="y (m)", title="Trajectories on the plane (x, y)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(loc="best", fontsize=8)

    ax_q.plot(t, nominal[:, 2], "k--", lw=1, label="nominal")
    ax_q.plot(t, result.pose[:, 2], "C0", lw=1.2, label="realised")
    ax_q.set(xlabel="t (s)", ylabel="q3 (rad)", title="Orientation tracking")
    ax_q.legend(loc="best", fontsize=8)


def _error_row(ax_pe, ax_qe, t: np.ndarray, nominal: np.ndarray, result: Any) -> None:
    """Position error (m, per axis and its norm) and orientation error (rad) vs time (s)."""
    ax_pe.plot(t, result.pose[:, 0] - nominal[:, 0], "C0", lw=1, label="x error")
    ax_pe.plot(t, result.pose[:, 1] - nominal[:, 1], "C1", lw=1, label="y error")
    ax_pe.plot(t, result.position_error_m, "k", lw=1, label="|error|")
    ax_pe.set(xlabel="t (s)", ylabel="m", title="Position error")
    ax_pe.legend(loc="best", fontsize=8)

    ax_qe.plot(t, result.orientation_error_rad, "C3", lw=1)
    ax_qe.set(xlabel="t (s)", ylabel="rad", title="Orientation error")


def _acceleration_row(ax_a, ax_aq, t: np.ndarray, nominal_accel: np.ndarray, result: Any) -> None:
    """Nominal, desired and realised accelerations: translational (m/s²) and rotational
    (rad/s²) vs time (s); ``nominal_accel`` shape (K, 3)."""
    realised_accel = np.asarray(result.accel)
    desired_accel = np.asarray(result.accel_desired)
    for j, (label, colour) in enumerate((("a_x", "C0"), ("a_y", "C1"))):
        ax_a.plot(t, nominal_accel[:, j], color=colour, ls=":", lw=1, label=f"{label} nominal")
        ax_a.plot(t, desired_accel[:, j], color=colour, ls="--", lw=1, label=f"{label} desired")
        ax_a.plot(t, realised_accel[:, j], color=colour, lw=1, label=f"{label} realised")
    ax_a.set(xlabel="t (s)", ylabel="m/s²", title="Accelerations: desired vs realised")
    ax_a.legend(loc="best", fontsize=7, ncol=2)

    ax_aq.plot(t, nominal_accel[:, 2], "k:", lw=1, label="nominal")
    ax_aq.plot(t, desired_accel[:, 2], "C2--", lw=1, label="desired")
    ax_aq.plot(t, realised_accel[:, 2], "C2", lw=1, label="realised")
    ax_aq.set(xlabel="t (s)", ylabel="rad/s²", title="Rotational acceleration")
    ax_aq.legend(loc="best", fontsize=8)


def _force_row(ax_fz, ax_p, t: np.ndarray, vehicle: Vehicle, result: Any) -> None:
    """Vertical wheel forces (N) with the F_safe line, and the drive power (W), vs time (s)."""
    for j, wheel in enumerate("ABC"):
        ax_fz.plot(t, result.vertical[:, j], f"C{j}", lw=1, label=f"F_z,{wheel}")
    ax_fz.axhline(
        vehicle.f_safe, color="r", ls="--", lw=1, label=f"F_safe = {vehicle.f_safe:.0f} N"
    )
    ax_fz.axhline(0.0, color="k", lw=0.6)
    ax_fz.set(xlabel="t (s)", ylabel="N", title="Vertical floor forces")
    ax_fz.legend(loc="best", fontsize=8)

    ax_p.plot(t, drive_power_w(vehicle, result), "C4", lw=1)
    ax_p.set(xlabel="t (s)", ylabel="W", title="Drive power")
