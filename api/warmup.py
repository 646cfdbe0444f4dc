"""Build every compiled kernel's cache: ``omniplan warmup`` (run by the Docker image build).

numba compiles a kernel on its first call and caches the machine code on disk; a fresh install's
first plan would otherwise spend most of its time compiling. Warming runs the bundled example plan
(the planner's kernels and the verifying simulation, one lane and several) and each dynamics
entry point once. A kernel called only from other kernels is compiled when they are (and loaded
with them from the cache).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

#: Packages whose kernels are warmed.
PACKAGES = ("dynamics", "planner")


@dataclass(frozen=True)
class WarmupReport:
    """What ``warm_all`` did.

    Attributes:
        seconds: wall time (s).
        kernels: names (``module.function``) of the kernels with code of their own afterwards.
    """

    seconds: float
    kernels: tuple[str, ...]


def _warm_simulation() -> None:
    """The closed-loop simulation: one lane on this thread, two on threads (one compiled lane)."""
    from dynamics import Lane, Reference
    from dynamics.simulate import simulate

    n = 10
    ref = Reference(1e-3, np.zeros((n + 1, 3)), np.zeros((n + 1, 3)), np.zeros((n + 1, 3)))
    lane = Lane(ref)
    simulate([lane], parallel=False)
    simulate([lane, lane], parallel=True)


def helper_kernels() -> list[tuple[object, tuple]]:
    """What a first plan compiles that ``warm_late`` may compile for it: the planner's
    ``ahead_kernels`` (``(kernel, types)``, in the order the plan reaches them)."""
    from planner.kernels import ahead_kernels

    return ahead_kernels()


def late_steps() -> list[tuple[object, Callable[[], object]]]:
    """``helper_kernels`` then (last) the verifying simulation's lane, as ``(kernel, compile)``
    pairs (``api.compile_claims.Spare``: ``compile`` compiles, or loads, ``kernel``), in the
    order a first plan reaches them."""
    from dynamics.simulate import LANE_KERNEL

    steps: list[tuple[object, Callable[[], object]]] = [
        (kernel, partial(kernel.compile, types)) for kernel, types in helper_kernels()
    ]
    return [*steps, (LANE_KERNEL, _warm_simulation)]


def _early(steps: list[tuple[object, Callable[[], object]]]) -> int:
    """How many of ``steps`` (from the first) the helper compiles before the lane: the ones a
    first plan reaches right after its map's own kernels, up to the spline's arc-length table
    (the query's segment grid and screen, its graph search, the spline fit's), ~6 s of CPU:
    the plan reaches the lane last, after the speed profile's kernels, which it compiles
    meanwhile."""
    from planner.path.splines import _power_table

    return 1 + [kernel for kernel, _ in steps].index(_power_table)


def _verifying(steps: list[tuple[object, Callable[[], object]]]) -> int:
    """Where the verification's own kernels start in ``steps`` (the references a simulated
    trial follows, reached once the profile is done), before the lane."""
    from planner.speed.profile import _shaped_states_kernel

    return [kernel for kernel, _ in steps].index(_shaped_states_kernel)


def warm_late() -> None:
    """Compile, or load, what a first plan needs, sharing the work with it (the compile helper
    of ``api.compile_notice``): the first ``_early`` of ``late_steps``, the lane, the profile's
    kernels from the last, then the verification's, each unless the plan has claimed it
    (``api.compile_claims``).

    The plan compiles its kernels in the order it reaches them, starting with its map's, which
    this does not know; meanwhile this compiles the next ones the plan will reach, then the
    others from the other end (the lane, the largest, first). The plan loads from the cache
    what this has saved, waits for what this is compiling (compiling this one's remaining
    kernels rather than idle), and compiles the rest itself, so the two cores compile at the
    same time and nothing twice. The verification's references come last: the plan reaches
    them only after the profile's dense check (~1 s of compile), and compiles them while it
    waits for that one, where taken first they left this idle at the end while the plan
    compiled the dense check itself (``bench/first_run.py --kernels``, five runs each,
    alternated: median 10.5 -> 10.1 s wall).
    """
    from api import compile_claims

    claims = compile_claims.install()
    steps = late_steps()
    early, verifying = _early(steps), _verifying(steps)
    order = [*steps[:early], steps[-1], *reversed(steps[early:verifying]), *steps[verifying:-1]]
    for kernel, compile_kernel in order:
        claims.compile_unclaimed(kernel, compile_kernel)


def _warm_dynamics() -> None:
    from dynamics import (
        ControllerSpec,
        Plant,
        Vehicle,
        inverse_dynamics,
        inverse_dynamics_batch,
        open_loop,
        realized_motion,
    )
    from dynamics.control import N_CONTROL_OUT, controller_step_kernel, new_controller_state
    from dynamics.simulate import rk4_step_kernel

    vehicle = Vehicle()
    plant = Plant()
    state = plant.initial_state((0.0, 0.0, 0.1))
    inverse_dynamics(vehicle, 0.1, 0.0, (0.1, 0.0, 0.0))
    inverse_dynamics_batch(vehicle, np.zeros(2), np.zeros(2), np.zeros((2, 3)))
    realized_motion(vehicle, 0.1, 0.0, (1.0, 0.0, 0.0))
    plant.derivative(state, (1.0, 0.0, 0.0))
    open_loop(plant, state, np.zeros((2, 3)), 1e-3)
    rk4_step_kernel(
        vehicle.kernel_params(),
        plant.burden_params(),
        state,
        np.zeros(3),
        1e-3,
        np.empty((3, 6)),
        np.empty(10),
        np.empty(10),
    )
    spec = ControllerSpec()
    z3 = np.zeros(3)
    controller_step_kernel(
        spec.kernel_params(),
        spec.model.kernel_params(),
        new_controller_state(),
        1e-3,
        z3,
        z3,
        z3,
        z3,
        z3,
        z3,
        np.empty((3, 6)),
        np.empty(3),
        np.empty(3),
        np.empty(6),
        np.zeros(N_CONTROL_OUT),
        False,
    )
    _warm_simulation()


def _warm_planner() -> None:
    from api.cli.options import example_pose
    from dynamics import Vehicle
    from planner.maps import LocalisationSettings, load_example
    from planner.pipeline import PlanOptions, plan_prepared, prepare_map
    from planner.speed.profile import limit_rows

    m = load_example()
    prepared = prepare_map(m, Vehicle(), m.localisation or LocalisationSettings())
    query = prepared.example_query
    result = plan_prepared(
        prepared, example_pose(query, "start"), example_pose(query, "goal"), PlanOptions()
    )
    # The planner kernels the example's plan does not reach: the speed limit curve (a plot's)
    # and the limit rows.
    if result.profile is not None:
        result.profile.limit_sdot  # noqa: B018 (computed on first read)
    limit_rows(np.zeros((2, 6)), np.zeros((3, 6)))


def kernels() -> dict[str, object]:
    """Every compiled kernel of ``PACKAGES`` imported so far, by ``module.function``.

    Helpers that numba inlines on its IR (``inline="always"``) have no code of their own and are
    left out; ``forceinline`` helpers are compiled (and cached) functions of their own.
    """
    from numba.core.registry import CPUDispatcher

    found: dict[str, object] = {}
    seen: set[int] = set()  # a kernel bound to a second name too (``LANE_KERNEL``) counts once
    for name, module in list(sys.modules.items()):
        if module is None or name.split(".")[0] not in PACKAGES:
            continue
        for attr, value in vars(module).items():
            if not isinstance(value, CPUDispatcher):
                continue
            if value.targetoptions.get("inline", "never") == "always":
                continue
            if value.py_func.__module__ == name and id(value) not in seen:
                seen.add(id(value))
                found[f"{name}.{attr}"] = value
    return found


def warm_all() -> WarmupReport:
    """Compile, or load from the cache, every kernel; see the module docstring."""
    t0 = time.perf_counter()
    _warm_dynamics()
    _warm_planner()
    done = tuple(sorted(k for k, d in kernels().items() if d.signatures))
    return WarmupReport(seconds=time.perf_counter() - t0, kernels=done)
