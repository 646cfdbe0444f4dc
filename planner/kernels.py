"""The planner's kernels a first plan may compile ahead of reaching them (``api.warmup``).

numba compiles a kernel at its first call; compiling one ahead (``kernel.compile(types)``) needs
the exact argument types the plan will call it with, or it is compiled a second time for the
plan. They are listed here, beside the kernels and their call sites, rather than in ``api``.

Allocations. Inside a kernel, numba compiles the routine behind each array constructor a
process calls as a function of its own, per argument types (a dtype spelled ``dtype=np.int64``,
``np.int64`` or left out are three), per constructor (``np.zeros`` and ``np.ones`` are
``np.empty`` plus a fill of their own) and per set of options of the calling kernel: 0.03-0.08 s
of a fresh install's compile CPU each. The planner's kernels therefore allocate with
``np.empty(shape)`` (float64) or ``np.empty(shape, np.int64)`` only (bytes where a grid may be
large) and fill with a slice assignment of a number (``a[:] = 0.0``), which compiles inline; a
slice assignment from an array compiles numba's shape-mismatch message (seconds), so arrays are
copied element by element.

Integer powers: ``x * x`` and ``x * x * x`` rather than ``x**2`` and ``x**3``. numba compiles an
integer power as a function of its own per argument types and calling kernel's options (~0.1 s
of a fresh install's compile CPU each); it multiplies by repeated squaring, the same products,
so the bits are the same.

Typing: numba's answers for builtin operations are kept per process (``dynamics.typing_memo``),
so a kernel pays for its statements' lowering, not for typing ones other kernels typed already.

Smaller and larger of two numbers: ``smaller``/``larger`` rather than the builtins. numba
compiles ``min``/``max`` like an array constructor (per argument count and types, per calling
kernel's options: ~17 functions in a fresh install's first plan); these are compiled once per
argument types and cached with the kernels. Same results as ``min(a, b)``/``max(a, b)`` in
numba and in Python (the first argument unless the second is strictly smaller or larger, so a
NaN second argument is passed over); more arguments nest, left first, as the builtins reduce.
"""

from __future__ import annotations

from numba import njit

from dynamics.jit import KERNEL


# With a CPython wrapper (KERNEL), so that the kernels' pure-Python forms (``py_func``) the
# tests run may call them.
@njit(**KERNEL, forceinline=True)
def smaller(a, b):
    """``min(a, b)``: b if b < a, else a."""
    return b if b < a else a


@njit(**KERNEL, forceinline=True)
def larger(a, b):
    """``max(a, b)``: b if b > a, else a."""
    return b if b > a else a


def ahead_kernels() -> list[tuple[object, tuple]]:
    """What a first plan compiles that may be compiled ahead of it, in the order the plan
    reaches it, each kernel with the argument types the plan calls it with (numba types; one
    specialisation each): ``(kernel, types)``. The boundary's segment grid and screen (the
    query's attachments) and the query graph's search, the smoothing spline fit's and the
    spline's arc-length table, the batch inverse dynamics (the map's speed caps), the path's
    arc-length differentials, the speed profile's kernels and the path bending's band, the
    verification's references.

    After ``api.warmup.warm_all`` these are among the kernels' own signatures
    (``tests/api/test_warmup.py``), so a drift in a call site shows there.
    """
    from numba import types as nt

    from dynamics.model import inverse_dynamics_batch_kernel
    from planner.graph.candidates import _shortest_kernel
    from planner.graph.segment_screen import _screen
    from planner.path import penalised_fit as pf
    from planner.path.differentials import arc_differentials
    from planner.path.optimise import _band_kernel
    from planner.path.splines import _power_table
    from planner.space.segment_grid import _nearest
    from planner.speed import profile as pr
    from planner.speed import reachability as ra

    f, i = nt.float64, nt.int64
    f1, f2, i1, b1 = nt.float64[::1], nt.float64[:, ::1], nt.int64[::1], nt.boolean[::1]
    # Eq. (1)'s parts (a, b, c), the static one read-only (shared by the points of a law).
    parts = nt.Tuple((f2, f2, nt.Array(f, 2, "C", readonly=True)))
    lim = nt.Tuple((nt.int64[:, ::1], f2, i1, f1))
    return [
        (_nearest, (f2, f1, f, i, i, i1, i1, f2)),
        (_screen, (f2, f2, f1, f1, f, i, i, i1, i1, f2, f)),
        (_shortest_kernel, (i1, i1, f1, i1, i1, f1, i, i, f1, i1, f1, i1)),
        (pf._basis_rows, (f1, f1, i)),
        (pf._normal_equations, (i1, f2, f1, i, i)),
        (pf._rhs, (i1, f2, f1, f2, i)),
        (pf._jump_stencils, (f1, i, i)),
        (pf._solve_pinned, (f2, f2, f, f2, f1, f1)),
        (pf._residual, (i1, f2, f1, f2, f2)),
        (_power_table, (f1, f2, i, f, f1, f1)),
        (inverse_dynamics_batch_kernel, (f1, f1, f1, f2, f, f2)),
        (arc_differentials, (f1, f1, i, f2, f2, f2)),
        (ra.limit_rows_at, (parts, lim, i1, f2, f2, f2)),
        (ra.passes, (f2, f2, f2, i1, f1, f1, f1, f1, b1, f1, f1, f1, nt.boolean, nt.boolean)),
        (_band_kernel, (f2, f2, f1, f, f, f, i)),
        (ra.dense_check, (parts, lim, f1, f1, f1, f1, f1, f1, i, f, f, b1, i1, f1, f2)),
        (pr._shaped_states_kernel, (f1, f1, f1, f1, f1, f, f, f1, f2)),
        (pr._table_reference_kernel, (f1, f1, f1, f, f2, f2, f2, f2)),
    ]  # fmt: skip
