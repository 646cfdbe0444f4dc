"""Nominal trajectories of the seed's experiments as smooth functions of time.

Each scenario is a closed-form path ``P(τ) = (x, y, q3)`` in a *phase* τ (nominal seconds) with
analytic derivatives up to the third order. Time enters through a warp ``τ(t) = speed · ρ(t)``:
``ρ̇`` rises from 0 to 1 over ``ramp_s`` along a degree-7 smoothstep, so every scenario starts
at rest at ``P(0)`` with zero acceleration and jerk (the simulated vehicle starts at the
reference's first pose at rest), and the pose is C⁴ in time. ``speed`` is a pure time scale:
velocities scale by it and accelerations by its square once the ramp is over.

Scenarios (``scenario(name, ...)``):

- ``seed-turns``: forward at 1 m/s (× speed) with two superposed lateral sinusoids, giving a turn
  every 0.7–1.25 s, and a yaw that varies on its own (the seed's Fig. 1–3).
- ``ram-horn``: two mirrored spirals ``r = a u², θ = b u`` (u = τ − τ_c) meeting in a cusp: the mass
  centre stops at the critical point while the yaw swings sharply (``tanh``) there (the seed's
  Fig. 4).
- ``lissajous``: a 2:3 Lissajous figure with a sinusoidal yaw.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.polynomial import Polynomial

from dynamics.reference import Reference

#: Degree-7 smoothstep σ(u) on [0, 1]: σ(0) = 0, σ(1) = 1, derivatives 1–3 vanish at both ends.
_SMOOTHSTEP = Polynomial([0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0])
_SMOOTHSTEP_INTEGRAL = _SMOOTHSTEP.integ()
_SMOOTHSTEP_D1 = _SMOOTHSTEP.deriv(1)
_SMOOTHSTEP_D2 = _SMOOTHSTEP.deriv(2)
#: ∫₀¹ σ: the phase lag (in units of ramp_s) that the ramp leaves behind.
_RAMP_LAG = float(_SMOOTHSTEP_INTEGRAL(1.0))

#: Largest number of samples ``sample_reference`` builds (8 h at 1 ms would be 2.9e7).
MAX_SAMPLES = 5_000_000


class TrajectoryError(ValueError):
    """A trajectory or sampling request that cannot be honoured; the message says what to change."""


@dataclass(frozen=True)
class TrajectorySample:
    """A trajectory evaluated at times ``t``.

    Attributes:
        t: sample times (s), Shape (N,).
        pose: (x m, y m, q3 rad), Shape (N, 3).
        velocity: (vx m/s, vy m/s, q3dot rad/s), Shape (N, 3).
        accel: (ax m/s², ay m/s², q3ddot rad/s²), Shape (N, 3).
        jerk: (jx m/s³, jy m/s³, q3dddot rad/s³), Shape (N, 3).
    """

    t: np.ndarray
    pose: np.ndarray
    velocity: np.ndarray
    accel: np.ndarray
    jerk: np.ndarray


def _check_positive(name: str, value: float) -> None:
    try:
        ok = math.isfinite(value) and value > 0.0
    except TypeError:
        ok = False
    if not ok:
        raise TrajectoryError(f"{name} must be a finite positive number, got {value!r}")


def time_warp(t: np.ndarray, speed: float, ramp_s: float) -> np.ndarray:
    """Phase τ(t) = speed · ρ(t) and its first three time derivatives.

    ρ̇ follows the degree-7 smoothstep from 0 at t = 0 to 1 at t = ramp_s and stays 1 after;
    ρ = 0 for t ≤ 0 (at rest).

    Args:
        t: times (s), Shape (N,).
        speed: time scale (dimensionless, > 0).
        ramp_s: duration of the speed ramp (s, > 0).

    Returns:
        (τ, τ̇, τ̈, τ⃛) stacked, Shape (4, N); units s, 1, 1/s, 1/s².
    """
    t = np.asarray(t, dtype=float)
    u = np.clip(t / ramp_s, 0.0, 1.0)
    ramping = t < ramp_s
    rho = np.where(ramping, ramp_s * _SMOOTHSTEP_INTEGRAL(u), t - _RAMP_LAG * ramp_s)
    rho_d1 = np.where(ramping, _SMOOTHSTEP(u), 1.0)
    rho_d2 = np.where(ramping, _SMOOTHSTEP_D1(u) / ramp_s, 0.0)
    rho_d3 = np.where(ramping, _SMOOTHSTEP_D2(u) / ramp_s**2, 0.0)
    return speed * np.stack([rho, rho_d1, rho_d2, rho_d3])


@dataclass(frozen=True)
class NominalTrajectory(ABC):
    """Base of the scenarios: a phase path composed with the rest-start time warp.

    Subclasses implement ``path_derivatives(tau)`` and ``phase_span_s``.

    Attributes:
        speed: time scale (dimensionless, > 0); 2.0 runs the same path twice as fast.
        ramp_s: time over which the phase rate ramps up from rest (s).
    """

    speed: float = 1.0
    ramp_s: float = 1.0

    name: ClassVar[str] = ""

    def __post_init__(self) -> None:
        _check_positive("speed", self.speed)
        _check_positive("ramp_s", self.ramp_s)

    @property
    @abstractmethod
    def phase_span_s(self) -> float:
        """Phase length of the scenario's natural run (nominal seconds)."""

    @abstractmethod
    def path_derivatives(self, tau: np.ndarray) -> np.ndarray:
        """Path (x, y, q3) and its derivatives w.r.t. phase, orders 0–3. Shape (4, N, 3)."""

    def time_of_phase(self, tau: float) -> float:
        """Time (s) at which the phase reaches ``tau`` (≥ speed · ramp_s · lag, after the ramp)."""
        rho = tau / self.speed
        if rho < _RAMP_LAG * self.ramp_s:
            raise TrajectoryError(f"phase {tau} s is reached during the start ramp")
        return rho + _RAMP_LAG * self.ramp_s

    @property
    def default_duration_s(self) -> float:
        """Time (s) for the scenario's natural run at this speed, ramp included."""
        return self.time_of_phase(self.phase_span_s)

    def evaluate(self, t: np.ndarray) -> TrajectorySample:
        """Pose, velocity, acceleration and jerk at times ``t`` (s, Shape (N,)), analytically.

        Chain rule for P(τ(t)): Ṗ = P′τ̇, P̈ = P″τ̇² + P′τ̈, P⃛ = P‴τ̇³ + 3P″τ̇τ̈ + P′τ⃛.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1 or not np.all(np.isfinite(t)):
            raise TrajectoryError("times must be a finite 1-D array (s)")
        tau, tau1, tau2, tau3 = (w[:, None] for w in time_warp(t, self.speed, self.ramp_s))
        p0, p1, p2, p3 = self.path_derivatives(tau[:, 0])
        return TrajectorySample(
            t=t,
            pose=p0,
            velocity=p1 * tau1,
            accel=p2 * tau1**2 + p1 * tau2,
            jerk=p3 * tau1**3 + 3.0 * p2 * tau1 * tau2 + p1 * tau3,
        )


def _sinusoid(amplitude: float, omega: float, phase: float, tau: np.ndarray) -> np.ndarray:
    """a·sin(ωτ + φ) and its τ-derivatives 0–3. Shape (4, N)."""
    arg = omega * tau + phase
    s, c = np.sin(arg), np.cos(arg)
    return amplitude * np.stack([s, omega * c, -(omega**2) * s, -(omega**3) * c])


@dataclass(frozen=True)
class SeedTurns(NominalTrajectory):
    """A forward run with many small turns and an independently varying yaw (seed Fig. 1–3).

    x = v τ;  y = a₁ sin(2πτ/T₁) + a₂ sin(2πτ/T₂);  q3 = b₁ sin(2πτ/T₃) + b₂ sin(2πτ/T₄).

    Attributes:
        forward_mps: forward speed v at speed 1 (m/s).
        lateral_m: (a₁, a₂) lateral amplitudes (m).
        lateral_period_s: (T₁, T₂) (nominal s).
        yaw_rad: (b₁, b₂) yaw amplitudes (rad).
        yaw_period_s: (T₃, T₄) (nominal s).
        span_s: phase length of the natural run (nominal s).
    """

    forward_mps: float = 1.0
    lateral_m: tuple[float, float] = (0.3, 0.05)
    lateral_period_s: tuple[float, float] = (2.5, 1.4)
    yaw_rad: tuple[float, float] = (0.6, 0.2)
    yaw_period_s: tuple[float, float] = (4.0, 1.7)
    span_s: float = 10.0

    name: ClassVar[str] = "seed-turns"

    def __post_init__(self) -> None:
        super().__post_init__()
        for period in (*self.lateral_period_s, *self.yaw_period_s, self.span_s):
            _check_positive("periods and span_s", period)

    @property
    def phase_span_s(self) -> float:
        return self.span_s

    def path_derivatives(self, tau: np.ndarray) -> np.ndarray:
        out = np.zeros((4, tau.size, 3))
        out[0, :, 0] = self.forward_mps * tau
        out[1, :, 0] = self.forward_mps
        for amp, period in zip(self.lateral_m, self.lateral_period_s, strict=True):
            out[:, :, 1] += _sinusoid(amp, 2.0 * math.pi / period, 0.0, tau)
        for amp, period in zip(self.yaw_rad, self.yaw_period_s, strict=True):
            out[:, :, 2] += _sinusoid(amp, 2.0 * math.pi / period, 0.0, tau)
        return out


@dataclass(frozen=True)
class RamHorn(NominalTrajectory):
    """Two mirrored spirals meeting in a cusp where the mass centre stops (seed Fig. 4).

    With u = τ − τ_c: (x, y) = a u² (cos bu, sin bu), q3 = q_amp · tanh(u / w). At u = 0 the
    velocity vanishes (a cusp: the path reverses direction) while the yaw rate peaks at q_amp/w.

    Attributes:
        scale_m: a, (m per nominal s²).
        curl_rad_per_s: b, rate at which the spiral curls (rad per nominal s).
        critical_phase_s: τ_c, phase of the critical point (nominal s); the run spans 2 τ_c.
        yaw_swing_rad: q_amp, half the total yaw swing through the critical point (rad).
        yaw_width_s: w, the phase width of the swing (nominal s); smaller is sharper.
        ramp_s: the start ramp is longer than the other scenarios' (the spiral starts at its
            fastest, 1.2 m/s) so that the start is gentler than the critical point.

    The defaults keep the peak wheel rim speed (R q_amp / w = 2.9 m/s at the cusp) within the
    vehicle's 3 m/s.
    """

    ramp_s: float = 2.0
    scale_m: float = 0.1
    curl_rad_per_s: float = 0.6
    critical_phase_s: float = 4.0
    yaw_swing_rad: float = 0.75
    yaw_width_s: float = 0.3

    name: ClassVar[str] = "ram-horn"

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_positive("critical_phase_s", self.critical_phase_s)
        _check_positive("yaw_width_s", self.yaw_width_s)

    @property
    def phase_span_s(self) -> float:
        return 2.0 * self.critical_phase_s

    @property
    def critical_time_s(self) -> float:
        """Time (s) at which the mass centre stops at the critical point."""
        return self.time_of_phase(self.critical_phase_s)

    def path_derivatives(self, tau: np.ndarray) -> np.ndarray:
        a, b, w = self.scale_m, self.curl_rad_per_s, self.yaw_width_s
        u = tau - self.critical_phase_s
        # r(u) = a u² and its derivatives; unit vectors c = (cos bu, sin bu), n = (−sin bu, cos bu)
        # with c′ = b n, n′ = −b c: Leibniz on r·c.
        r = np.stack([a * u**2, 2.0 * a * u, np.full_like(u, 2.0 * a), np.zeros_like(u)])
        cos_bu, sin_bu = np.cos(b * u), np.sin(b * u)
        c = np.stack([cos_bu, sin_bu], axis=-1)
        n = np.stack([-sin_bu, cos_bu], axis=-1)
        # k-th derivative of the unit vector c: b^k times (c, n, −c, −n)[k].
        c_derivs = [c, b * n, -(b**2) * c, -(b**3) * n]
        out = np.zeros((4, u.size, 3))
        binomial = ((1,), (1, 1), (1, 2, 1), (1, 3, 3, 1))
        for k in range(4):
            for j, coeff in enumerate(binomial[k]):
                out[k, :, :2] += coeff * r[j][:, None] * c_derivs[k - j]
        th = np.tanh(u / w)
        sech2 = 1.0 - th**2
        out[0, :, 2] = th
        out[1, :, 2] = sech2 / w
        out[2, :, 2] = -2.0 * th * sech2 / w**2
        out[3, :, 2] = -2.0 * sech2 * (sech2 - 2.0 * th**2) / w**3
        out[:, :, 2] *= self.yaw_swing_rad
        return out


@dataclass(frozen=True)
class Lissajous(NominalTrajectory):
    """A Lissajous figure x = Aₓ sin(ωₓτ), y = A_y sin(ω_yτ + φ), with q3 = b sin(ω_q τ).

    Attributes:
        amplitude_m: (Aₓ, A_y) (m).
        frequency_ratio: (pₓ, p_y): ωₓ = 2π pₓ / period, ω_y = 2π p_y / period.
        period_s: time of one full figure at speed 1 (nominal s); also the natural run.
        phase_rad: φ (rad).
        yaw_rad: b (rad).
        yaw_period_s: 2π / ω_q (nominal s).
    """

    amplitude_m: tuple[float, float] = (1.2, 0.8)
    frequency_ratio: tuple[int, int] = (2, 3)
    period_s: float = 12.0
    phase_rad: float = math.pi / 2.0
    yaw_rad: float = 0.5
    yaw_period_s: float = 6.0

    name: ClassVar[str] = "lissajous"

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_positive("period_s", self.period_s)
        _check_positive("yaw_period_s", self.yaw_period_s)

    @property
    def phase_span_s(self) -> float:
        return self.period_s

    def path_derivatives(self, tau: np.ndarray) -> np.ndarray:
        base = 2.0 * math.pi / self.period_s
        out = np.zeros((4, tau.size, 3))
        out[:, :, 0] = _sinusoid(self.amplitude_m[0], base * self.frequency_ratio[0], 0.0, tau)
        out[:, :, 1] = _sinusoid(
            self.amplitude_m[1], base * self.frequency_ratio[1], self.phase_rad, tau
        )
        out[:, :, 2] = _sinusoid(self.yaw_rad, 2.0 * math.pi / self.yaw_period_s, 0.0, tau)
        return out


SCENARIOS: dict[str, type[NominalTrajectory]] = {
    cls.name: cls for cls in (SeedTurns, RamHorn, Lissajous)
}


def scenario(name: str, speed: float = 1.0, **params: object) -> NominalTrajectory:
    """The named scenario (``seed-turns``, ``ram-horn``, ``lissajous``) at a speed (time scale).

    Extra keyword arguments set the scenario's geometry fields (see each class).
    """
    try:
        cls = SCENARIOS[name]
    except KeyError:
        known = ", ".join(sorted(SCENARIOS))
        raise TrajectoryError(f"unknown scenario {name!r}; choose one of: {known}") from None
    try:
        return cls(speed=speed, **params)
    except TypeError as exc:
        raise TrajectoryError(f"bad parameters for scenario {name!r}: {exc}") from None


def sample_reference(
    trajectory: NominalTrajectory, duration_s: float | None = None, dt_s: float = 1e-3
) -> Reference:
    """Sample a trajectory at the control period into a ``Reference``.

    Args:
        trajectory: the nominal motion.
        duration_s: time span (s); ``None`` uses the scenario's natural run at its speed.
        dt_s: control period (s).

    Returns:
        A reference with round(duration_s / dt_s) + 1 rows starting at t = 0, at rest.
    """
    _check_positive("dt_s", dt_s)
    if duration_s is None:
        duration_s = trajectory.default_duration_s
    _check_positive("duration_s", duration_s)
    n_steps = round(duration_s / dt_s)
    if n_steps < 1:
        raise TrajectoryError(f"duration_s {duration_s} s is shorter than one period dt_s {dt_s} s")
    if n_steps + 1 > MAX_SAMPLES:
        raise TrajectoryError(
            f"{duration_s} s at dt_s = {dt_s} s needs {n_steps + 1} samples, more than "
            f"{MAX_SAMPLES}; shorten the run or use a larger dt_s"
        )
    sample = trajectory.evaluate(np.arange(n_steps + 1) * dt_s)
    return Reference(dt_s=dt_s, pose=sample.pose, velocity=sample.velocity, accel=sample.accel)
