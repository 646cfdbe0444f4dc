"""Closed-loop simulation of the exact world under a controller, many lanes in one compiled call.

Per control cycle n (period Δt = ``reference.dt_s``): the controller observes the state at t_n and
the acceleration realised over the previous cycle, ``(ξ̇(t_n) − ξ̇(t_n−1)) / Δt``, and commands drive
forces that are held (zero-order hold) while one classical RK4 step of Δt integrates the plant.
Summaries (errors, minimum vertical force, events, slip time, energy) are accumulated on every
cycle; series are recorded every ``record_every`` cycles. The first cycle with any F_z < F_safe is
the F_safe breach; the first with any F_z < 0 is rollover onset, and (by default) ends that lane,
because eq. (2) is not valid for a vehicle that has left the floor. The controller is told whether
a command was clipped by a motor or slipped within its hold time (for its anti-windup, see
``dynamics.control``).

Lanes are independent and are run in parallel threads (the compiled lane releases the GIL); each
lane writes only its own slices, so results are bit-identical whatever the thread count.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import config, njit

from dynamics._kernels import (
    A_DRIVE,
    A_SLIP,
    A_SPRING,
    A_VERTICAL,
    C_SAT_HOLD,
    F_CA,
    F_SA,
    F_X,
    F_Y,
    N_AUX,
    N_CONTROL_STATE,
    N_STATE,
    S_BX,
    S_BY,
    S_Q3,
    S_VX,
    S_VY,
    S_W,
    S_X,
    S_Y,
    burden_tuple,
    control_tuple,
    controller_step_tuple,
    rk4_step_tuple,
    state_tuple,
    store_frames,
    vehicle_tuple,
)
from dynamics.control import ControllerSpec
from dynamics.jit import KERNEL
from dynamics.plant import Plant
from dynamics.reference import Reference
from dynamics.vehicle import P_F_MOTOR, P_F_SAFE, P_MU

# Columns of a recorded row.
R_T = 0
R_POSE = 1  # 1..3
R_VEL = 4  # 4..6
R_ACC = 7  # 7..9 realised over the cycle
R_ACC_DES = 10  # 10..12 r_des
R_ACC_DEF = 13  # 13..15 r_def
R_VERT = 16  # 16..18
R_DRIVE = 19  # 19..21 exerted
R_CMD = 22  # 22..24 commanded
R_SLIP = 25  # 25..27
R_SPRING = 28
R_PERR = 29
R_OERR = 30
R_POWER = 31
R_BURDEN = 32  # 32..33
N_REC = 34

# ``_run_lane`` builds a recorded row as one tuple of runs of its loop's tuples (the state up
# to the burden: pose then velocity; the plant outputs up to the slips: vertical then drive
# forces; the slips and the spring), in this order.
_ROW_STARTS = (R_POSE, R_VEL, R_ACC, R_ACC_DES, R_ACC_DEF, R_VERT, R_DRIVE, R_CMD, R_SLIP, R_SPRING)
_RUN_ENDS = (S_X, S_VX, S_BX, A_VERTICAL, A_DRIVE, A_SLIP, A_SPRING, N_AUX)
_ROW_REST = (R_T, R_PERR, R_OERR, R_POWER, R_BURDEN, N_REC)  # the time first, then scalars
if (
    _ROW_STARTS != (1, 4, 7, 10, 13, 16, 19, 22, 25, 28)
    or _RUN_ENDS != (0, 3, 6, 0, 3, 6, 9, 10)
    or _ROW_REST != (0, 29, 30, 31, 32, 34)
):
    raise ImportError("dynamics.simulate: the recorded row's layout no longer matches _run_lane")

# Entries of a lane's summary vector.
SM_SUM_SQ_POS = 0
SM_MAX_POS = 1
SM_MAX_POS_T = 2
SM_SUM_SQ_ORI = 3
SM_MAX_ORI = 4
SM_N_ERR = 5
SM_MIN_FZ = 6
SM_MIN_FZ_T = 7
SM_MIN_FZ_WHEEL = 8
SM_FSAFE_T = 9
SM_ROLL_T = 10
SM_SLIP_T = 11
SM_ENERGY = 12
SM_STEPS = 13
SM_N_REC = 14
SM_DIVERGED = 15
SM_MAX_TRACTION = 16
SM_MAX_SPRING = 17
SM_STOPPED = 18
SM_BREACH_STOP = 19
N_SUMMARY = 20

# Entries of a lane's carried loop state (``Checkpoint.carry``): everything the loop of
# ``_run_lane`` holds between two control cycles, so that a run started from it goes on exactly
# as the run it was taken from.
CY_STATE = 0  # 0..N_STATE-1 plant state
CY_MEMORY = N_STATE  # controller memory (N_CONTROL_STATE)
CY_R_OBS = CY_MEMORY + N_CONTROL_STATE  # 3: acceleration realised over the previous cycle
CY_R_DES = CY_R_OBS + 3  # 3: r_des of the previous cycle
CY_SATURATED = CY_R_DES + 3
CY_SINCE_CLIP = CY_SATURATED + 1
CY_SUMS = CY_SINCE_CLIP + 1  # the summaries' accumulators, SM_* order up to SM_MAX_SPRING
N_SUMS = SM_MAX_SPRING + 1  # the summaries carried (SM_N_REC and SM_DIVERGED among them are not)
CY_CYCLE = CY_SUMS + N_SUMS  # the control cycle it was taken at (before its step)
N_CARRY = CY_CYCLE + 1

# Lane metadata columns.
L_REF_OFFSET = 0
L_STEPS = 1
L_REC_OFFSET = 2
L_REC_CAP = 3
N_META = 4


@njit(**KERNEL, error_model="numpy")
def rk4_step_kernel(p, bp, state, command, dt, frames_first, aux, out):
    """One classical RK4 step of the plant with the drive command held.

    Args:
        p, bp: vehicle and burden kernel parameters.
        state: Shape (N_STATE,); command: Shape (3,) N.
        dt: step (s).
        frames_first: written with the wheel frames at ``state`` (``model.inverse_dynamics_kernel``
            layout), Shape (3, 6).
        aux: written with the auxiliary outputs (``A_*``) of the first stage, at ``state``,
            Shape (N_AUX,).
        out: written with the state after dt, Shape (N_STATE,).
    """
    new, ax, fr = rk4_step_tuple(p, bp, state_tuple(state), command[0], command[1], command[2], dt)
    store_frames(fr, frames_first)
    for j in range(N_AUX):
        aux[j] = ax[j]
    for j in range(N_STATE):
        out[j] = new[j]


@njit(**KERNEL, error_model="numpy")
def _open_loop_kernel(p, bp, state0, commands, dt, states):
    pt = vehicle_tuple(p)
    bt = burden_tuple(bp)
    state = state_tuple(state0)
    for j in range(N_STATE):
        states[0, j] = state[j]
    for n in range(commands.shape[0]):
        state, _, _ = rk4_step_tuple(
            pt, bt, state, commands[n, 0], commands[n, 1], commands[n, 2], dt
        )
        for j in range(N_STATE):
            states[n + 1, j] = state[j]


@njit(**KERNEL, nogil=True, error_model="numpy")
def _run_lane(
    ref_pose,
    ref_vel,
    ref_acc,
    p,
    bp,
    cp,
    mp,
    dt,
    hold_steps,
    n0,
    n_steps,
    record_every,
    stop_on_rollover,
    rec,
    summ,
    stop_breach,
    slip_stop,
    carry_in,
    ck_every,
    ck_out,
):
    """Simulate one lane from control cycle ``n0`` to ``n_steps``.

    ref_pose, ref_vel, ref_acc: Shape (n_steps + 1 - n0, 3) each, the reference of cycles
    n0..n_steps (views of the lane's ``Reference``, never copied); rec: Shape
    (K, N_REC), written row by row; summ: Shape (N_SUMMARY,), written. ``hold_steps``: how many
    control cycles a clip or slip counts as saturation (``_hold_steps``). ``stop_breach``: end at
    the first cycle with some F_z < F_safe; ``slip_stop``: end once the slip time exceeds it (s;
    inf = never). ``carry_in``: Shape (N_CARRY,), the loop state to start from at cycle ``n0``
    (``CY_*``; ``_rest_carry`` for a start at rest on the reference's first row). ``ck_out``: Shape
    (M, N_CARRY), row n // ck_every written with the loop state at the start of every cycle n
    that is a multiple of ``ck_every`` (0 = none) and lies below M × ck_every.

    Parameters, state and controller memory live in tuples and scalars inside the loop (see
    ``model.vehicle_tuple``); the summaries' accumulators live in ``summ`` itself, in the carry's
    order, so that taking them in and storing them are loops, not a statement per entry: numba's
    compile time grows with the statements of a function, and spelt out, those were a quarter of
    this kernel's (a fifth of its compile time). The saturation hold and the step count are
    counted in floats (exact), as ``int()`` compiles a function of its own. Everything always
    starts from ``carry_in``: a start at rest built here, in a branch, redefined some thirty
    locals and took a third of this kernel's compile time.
    """
    pt = vehicle_tuple(p)
    bt = burden_tuple(bp)
    ct = control_tuple(cp)
    mt = vehicle_tuple(mp)
    f_safe = pt[P_F_SAFE]
    mu = pt[P_MU]
    f_motor = pt[P_F_MOTOR]
    cin = carry_in
    state = (cin[0], cin[1], cin[2], cin[3], cin[4], cin[5], cin[6], cin[7], cin[8], cin[9])
    mi = CY_MEMORY
    memory = (
        cin[mi], cin[mi + 1], cin[mi + 2], cin[mi + 3], cin[mi + 4], cin[mi + 5], cin[mi + 6]
    )  # fmt: skip
    # The acceleration realised over the previous cycle, and r_des of the previous cycle (the
    # saturated controller measures its held deformation with it).
    r_obs = (cin[CY_R_OBS], cin[CY_R_OBS + 1], cin[CY_R_OBS + 2])
    r_des = (cin[CY_R_DES], cin[CY_R_DES + 1], cin[CY_R_DES + 2])
    # Whether a command was clipped (motor) or slipped (traction) within the controller's hold
    # time: its anti-windup needs it, because r_obs then is not the answer to its command.
    saturated = cin[CY_SATURATED] != 0.0
    since_clip = cin[CY_SINCE_CLIP]
    for j in range(N_SUMS):
        summ[j] = cin[CY_SUMS + j]
    n_rec = 0
    diverged = False
    stopped = False
    breach_stop = 0.0
    for n in range(n0, n_steps + 1):
        if ck_every > 0 and n % ck_every == 0 and n // ck_every < ck_out.shape[0]:
            # The loop state between cycles, the layout of carry_in above.
            row = ck_out[n // ck_every]
            for j in range(N_STATE):
                row[CY_STATE + j] = state[j]
            for j in range(N_CONTROL_STATE):
                row[CY_MEMORY + j] = memory[j]
            for j in range(3):
                row[CY_R_OBS + j] = r_obs[j]
                row[CY_R_DES + j] = r_des[j]
            row[CY_SATURATED] = saturated  # a bool stored as 1.0 or 0.0
            row[CY_SINCE_CLIP] = since_clip
            for j in range(N_SUMS):
                # Not the run's own rows and divergence: those are not carried (NaN).
                if j != SM_N_REC and j != SM_DIVERGED:
                    row[CY_SUMS + j] = summ[j]
            row[CY_CYCLE] = n
        ri = n - n0
        t = n * dt
        ex = ref_pose[ri, 0] - state[S_X]
        ey = ref_pose[ri, 1] - state[S_Y]
        perr = math.sqrt(ex * ex + ey * ey)
        oerr = ref_pose[ri, 2] - state[S_Q3]
        if not (math.isfinite(perr) and math.isfinite(oerr)):
            diverged = True
            break
        summ[SM_SUM_SQ_POS] += perr * perr
        summ[SM_SUM_SQ_ORI] += oerr * oerr
        summ[SM_N_ERR] += 1.0
        if perr > summ[SM_MAX_POS]:
            summ[SM_MAX_POS] = perr
            summ[SM_MAX_POS_T] = t
        if abs(oerr) > summ[SM_MAX_ORI]:
            summ[SM_MAX_ORI] = abs(oerr)
        if n == n_steps:
            break
        forces, r_des, r_def, memory = controller_step_tuple(
            ct,
            mt,
            memory,
            dt,
            (state[S_X], state[S_Y], state[S_Q3]),
            (state[S_VX], state[S_VY], state[S_W]),
            (ref_pose[ri, 0], ref_pose[ri, 1], ref_pose[ri, 2]),
            (ref_vel[ri, 0], ref_vel[ri, 1], ref_vel[ri, 2]),
            (ref_acc[ri, 0], ref_acc[ri, 1], ref_acc[ri, 2]),
            r_obs,
            r_des,
            saturated,
        )
        command = (forces[0], forces[1], forces[2])
        new_state, aux, frames = rk4_step_tuple(
            pt, bt, state, command[0], command[1], command[2], dt
        )
        finite = True
        for j in range(N_STATE):
            if not math.isfinite(new_state[j]):
                finite = False
        for i in range(3):
            if not math.isfinite(aux[A_VERTICAL + i]):
                finite = False
        if not finite:
            diverged = True
            break
        rolled = False
        slipping = False
        saturated = False
        power = 0.0
        for i in range(3):
            if abs(command[i]) > f_motor:
                saturated = True
            fz = aux[A_VERTICAL + i]
            if fz < summ[SM_MIN_FZ]:
                summ[SM_MIN_FZ] = fz
                summ[SM_MIN_FZ_T] = t
                summ[SM_MIN_FZ_WHEEL] = i
            if fz < f_safe and math.isnan(summ[SM_FSAFE_T]):
                summ[SM_FSAFE_T] = t
            if fz < 0.0:
                rolled = True
            if aux[A_SLIP + i] > 0.5:
                slipping = True
            drive = aux[A_DRIVE + i]
            if math.isfinite(mu):
                cap = mu * fz
                use = abs(drive) / cap if cap > 0.0 else (np.inf if drive != 0.0 else 0.0)
                if use > summ[SM_MAX_TRACTION]:
                    summ[SM_MAX_TRACTION] = use
            # Rim speed: contact-point velocity Ṡ + q̇3 e_z × (−x_i) along f_i = (−e_y, e_x).
            ca = frames[4 * i + F_CA]
            sa = frames[4 * i + F_SA]
            vcx = state[S_VX] + state[S_W] * frames[4 * i + F_Y]
            vcy = state[S_VX + 1] - state[S_W] * frames[4 * i + F_X]
            power += drive * (vcx * -sa + vcy * ca)
        summ[SM_ENERGY] += abs(power) * dt
        if slipping:
            saturated = True
            summ[SM_SLIP_T] += dt
        since_clip = 0.0 if saturated else since_clip + 1.0
        saturated = since_clip <= hold_steps
        if abs(aux[A_SPRING]) > summ[SM_MAX_SPRING]:
            summ[SM_MAX_SPRING] = abs(aux[A_SPRING])
        if rolled and math.isnan(summ[SM_ROLL_T]):
            summ[SM_ROLL_T] = t
        r_obs = (
            (new_state[S_VX] - state[S_VX]) / dt,
            (new_state[S_VY] - state[S_VY]) / dt,
            (new_state[S_W] - state[S_W]) / dt,
        )
        stopping = rolled and stop_on_rollover
        if (stop_breach and summ[SM_MIN_FZ] < f_safe) or summ[SM_SLIP_T] > slip_stop:
            # The run has already failed its pass criterion; the rest would not change that.
            stopping = True
            breach_stop = 1.0
        if (n % record_every == 0 or stopping) and n_rec < rec.shape[0]:
            # The row as one tuple in the R_* order (checked at import), stored by a loop.
            row = (
                (t,) + state[S_X:S_BX] + r_obs + r_des + r_def + aux[A_VERTICAL:A_SLIP] + command
                + aux[A_SLIP:N_AUX] + (perr, oerr, power, state[S_BX], state[S_BY])
            )  # fmt: skip
            for j in range(N_REC):
                rec[n_rec, j] = row[j]
            n_rec += 1
        summ[SM_STEPS] += 1.0
        if stopping:
            stopped = True
            break
        state = new_state
    summ[SM_BREACH_STOP] = breach_stop
    summ[SM_N_REC] = n_rec
    summ[SM_DIVERGED] = diverged
    summ[SM_STOPPED] = stopped


#: The lane kernel (dispatcher): the last and largest kernel a first plan compiles, which
#: ``api.compile_notice`` looks up in the cache and ``api.warmup`` compiles ahead.
LANE_KERNEL = _run_lane


def _run_lanes(
    meta,
    refs,
    vp,
    bp,
    cp,
    mp,
    dts,
    holds,
    record_every,
    stop,
    rec,
    summ,
    breach,
    slip,
    threads,
    carry,
) -> None:
    """Run every lane: ``threads`` Python threads (1 = this thread) call the compiled lane.

    ``_run_lane`` releases the GIL (``nogil``), so the threads run lanes truly in parallel. Not a
    ``prange`` kernel (numba ``parallel=True``): that one cost a fresh install 2-4 s of compiling
    for a loop that only hands out lanes (a lane is thousands of steps; a call costs µs). Each
    lane writes only its own slices, so the results do not depend on the thread count or order.
    ``refs``: per lane, its reference's (pose, velocity, accel) arrays, of which ``meta``'s row
    (``L_REF_OFFSET``) is that of its carry's cycle; ``carry``: per lane, ``(carry_in,
    ck_every, ck_out)`` of ``_run_lane``.
    """

    def lane(k: int) -> None:
        r0, n, o, cap = (int(v) for v in meta[k])
        n0 = int(carry[k][0][CY_CYCLE])
        _run_lane(
            *(rows[r0 : r0 + n + 1 - n0] for rows in refs[k]),
            vp[k],
            bp[k],
            cp[k],
            mp[k],
            dts[k],
            holds[k],
            n0,
            n,
            record_every,
            stop,
            rec[o : o + cap],
            summ[k],
            breach,
            slip,
            *carry[k],
        )

    n_lanes = meta.shape[0]
    if threads <= 1 or n_lanes == 1:
        for k in range(n_lanes):
            lane(k)
        return
    with ThreadPoolExecutor(max_workers=min(threads, n_lanes)) as pool:
        # list(): re-raise the first exception of a lane here.
        list(pool.map(lane, range(n_lanes)))


@dataclass(frozen=True)
class RecordedRows:
    """The rows a run recorded (``R_*`` columns), as consecutive read-only blocks, Shape
    (K_i, N_REC) each: a run started from a checkpoint shares the rows its start's run recorded
    before it (views, never copied) and adds its own. A column is assembled when it is read.
    """

    blocks: tuple[np.ndarray, ...]

    def __post_init__(self) -> None:
        views = tuple(block.view() for block in self.blocks)
        for view in views:
            view.flags.writeable = False
        object.__setattr__(self, "blocks", views)

    @property
    def size(self) -> int:
        """Number of rows (K)."""
        return sum(block.shape[0] for block in self.blocks)

    def columns(self, start: int, width: int) -> np.ndarray:
        """Columns ``start`` to ``start + width`` of every row, a new array, Shape (K, width)."""
        if not self.blocks:
            return np.zeros((0, width))
        return np.concatenate([block[:, start : start + width] for block in self.blocks])

    def before(self, t_s: float) -> RecordedRows:
        """The rows recorded at times up to ``t_s`` (s); the times increase along the rows."""
        kept = []
        for block in self.blocks:
            end = int(np.searchsorted(block[:, R_T], t_s, side="right"))
            if end:
                kept.append(block[:end])
            if end < block.shape[0]:
                break
        return RecordedRows(tuple(kept))

    def row(self, k: int) -> np.ndarray:
        """Row ``k`` (0 <= k < K), Shape (N_REC,), a read-only view."""
        for block in self.blocks:
            if k < block.shape[0]:
                return block[k]
            k -= block.shape[0]
        raise IndexError("recorded row out of range")

    def then(self, rows: np.ndarray) -> RecordedRows:
        """These rows followed by ``rows`` (Shape (J, N_REC), viewed, not copied)."""
        return RecordedRows((*self.blocks, rows))


@dataclass(frozen=True)
class Checkpoints:
    """The loop states a run stored on its way, to start later runs from (``Checkpoint``).

    Attributes:
        every: cycles between two checkpoints (row j was taken at the start of cycle j × every).
        carries: Shape (M, N_CARRY) (``CY_*`` layout); a row the run never reached is NaN.
        rows: every row the run recorded (``N_REC`` columns, one per ``record_every`` cycles
            and the stop row), K rows in all.
        record_every: the run's recording step (cycles).
        dt_s: the run's control period (s).
    """

    every: int
    carries: np.ndarray = field(repr=False)
    rows: RecordedRows = field(repr=False)
    record_every: int
    dt_s: float

    def before(self, cycle: int) -> Checkpoint | None:
        """The latest checkpoint taken at or before control cycle ``cycle`` (>= 1), or None.

        A run started from it equals the run it was taken from up to ``cycle`` when its
        reference agrees with that run's on every row before the checkpoint's cycle.
        """
        j = min(int(cycle) // self.every, self.carries.shape[0] - 1)
        while j >= 1 and math.isnan(self.carries[j, CY_CYCLE]):
            j -= 1
        if j < 1:
            return None
        return Checkpoint(self, j)


@dataclass(frozen=True)
class Checkpoint:
    """The whole loop state of a run at the start of one of its control cycles: the plant state,
    the controller's adaptive memory and held signals, the saturation hold and the summaries'
    accumulators, with the rows recorded before it.

    ``Lane(start=...)`` starts a run there: it then reproduces, bit for bit, the run it was
    taken from after that cycle as long as its reference is the same on those rows too, and
    otherwise is the run a start at rest would give on its reference, provided that reference
    agrees with the old one on every row before ``cycle`` (the caller's to ensure, e.g. by
    comparing the references).

    Attributes:
        source: the run's checkpoints; index: the row of ``source.carries``.
    """

    source: Checkpoints = field(repr=False)
    index: int

    @property
    def cycle(self) -> int:
        """The control cycle the state was taken at (before its step)."""
        return self.index * self.source.every

    @property
    def carry(self) -> np.ndarray:
        """The loop state, Shape (N_CARRY,)."""
        return self.source.carries[self.index]

    @property
    def prefix(self) -> RecordedRows:
        """The rows the run recorded before ``cycle`` (views of the run's, not copies)."""
        return self.source.rows.before((self.cycle - 0.5) * self.source.dt_s)


@dataclass(frozen=True)
class Lane:
    """One closed-loop run: what to track, with which controller, in which world.

    Attributes:
        reference: the nominal motion, one row per control cycle (its dt_s is the step).
        controller: the controller and its approximate model.
        plant: the exact world (vehicle, burden).
        n_steps: number of control cycles to run (counted from t = 0); ``None`` = the whole
            reference. The reference must have at least ``n_steps + 1`` rows.
        start: where to start (``Checkpoint``, of a run of the same controller and plant with
            the same ``record_every`` and dt); ``None`` = at rest on the reference's first row.
            Only the reference rows from its cycle on are read.
        reference_from: the control cycle of the reference's first row (0 = t = 0): a lane
            with a start may be given only the reference from that cycle on (at or before its
            start's), since the rows before are never read.
    """

    reference: Reference
    controller: ControllerSpec = field(default_factory=ControllerSpec)
    plant: Plant = field(default_factory=Plant)
    n_steps: int | None = None
    start: Checkpoint | None = field(default=None, repr=False)
    reference_from: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.reference, Reference):
            raise ValueError(
                f"lane reference must be a dynamics.reference.Reference, got "
                f"{type(self.reference).__name__}"
            )
        if not isinstance(self.controller, ControllerSpec):
            raise ValueError(
                f"lane controller must be a ControllerSpec, got {type(self.controller).__name__}"
            )
        if not isinstance(self.plant, Plant):
            raise ValueError(f"lane plant must be a Plant, got {type(self.plant).__name__}")
        first = self.reference_from
        if isinstance(first, bool) or not isinstance(first, int | np.integer) or first < 0:
            raise ValueError(f"reference_from must be an integer >= 0, got {first!r}")
        if self.n_steps is not None:
            if isinstance(self.n_steps, bool) or not isinstance(self.n_steps, int | np.integer):
                raise ValueError(f"n_steps must be an integer or None, got {self.n_steps!r}")
            if self.n_steps < 1:
                raise ValueError(f"n_steps must be >= 1, got {self.n_steps}")
            if self.n_steps > first + self.reference.n_steps:
                after = f" after cycle {first}" if first else ""
                raise ValueError(
                    f"the reference covers {self.reference.n_steps} control cycles "
                    f"({self.reference.duration_s:g} s){after} but n_steps = {self.n_steps} "
                    "were asked; extend the reference or ask for fewer steps"
                )
        self._check_start()

    def _check_start(self) -> None:
        if self.start is None:
            if self.reference_from:
                raise ValueError(
                    f"a lane whose reference begins at cycle {self.reference_from} needs a start "
                    "at or after it (a start at rest is on the reference's row of cycle 0)"
                )
            return
        if not isinstance(self.start, Checkpoint):
            raise ValueError(f"lane start must be a Checkpoint, got {type(self.start).__name__}")
        if self.start.source.dt_s != self.reference.dt_s:
            raise ValueError(
                f"lane start was taken at dt {self.start.source.dt_s:g} s but the reference's "
                f"dt_s is {self.reference.dt_s:g} s"
            )
        if self.start.cycle < self.reference_from:
            raise ValueError(
                f"lane start is at cycle {self.start.cycle}, before its reference begins "
                f"(cycle {self.reference_from})"
            )
        if self.start.cycle >= self.steps:
            raise ValueError(
                f"lane start is at cycle {self.start.cycle}, not before the lane's last "
                f"({self.steps})"
            )

    @property
    def steps(self) -> int:
        """Number of control cycles this lane runs (counted from t = 0)."""
        if self.n_steps is None:
            return int(self.reference_from) + self.reference.n_steps
        return int(self.n_steps)

    @property
    def first_cycle(self) -> int:
        """The control cycle the lane starts at (0 unless it starts from a checkpoint)."""
        return 0 if self.start is None else self.start.cycle


def _opt_time(value: float) -> float | None:
    return None if math.isnan(value) else float(value)


def _series(start: int, width: int | None = 3) -> functools.cached_property:
    """A ``LaneResult`` series: columns ``start`` to ``start + width`` of its rows, Shape
    (K, width), or column ``start``, Shape (K,), for ``width`` None; a new array, kept."""

    def read(self: LaneResult) -> np.ndarray:
        if width is None:
            return self.rows.columns(start, 1)[:, 0]
        return self.rows.columns(start, width)

    return functools.cached_property(read)


@dataclass(frozen=True)
class LaneResult:
    """Outcome of one lane.

    Recorded series (K rows, one every ``record_every`` cycles, row k at time ``t[k]``; forces and
    accelerations are those of the cycle starting then):
        t (K,) s; pose (K, 3) (x m, y m, q3 rad); velocity (K, 3); accel (K, 3) realised over the
        cycle; accel_desired (K, 3) r_des; accel_deformed (K, 3) r_def; vertical (K, 3) N;
        drive (K, 3) N exerted; drive_command (K, 3) N; slipping (K, 3) bool; spring_force_n (K,)
        N (+ = tension); position_error_m (K,); orientation_error_rad (K,); power_w (K,) total
        wheel drive power; burden_position (K, 2) m. Each is assembled from ``rows`` (the
        recorded rows, shared with the run a restarted one started from) when first read.

    Summaries (every cycle, not only recorded ones): rms/max position error (m), time of the max
    (s), rms/max orientation error (rad), min vertical force (N) with its time (s) and wheel
    (0, 1, 2; -1 if no cycle ran), first F_safe breach and rollover onset times (s or None), slip
    time (s), energy (J, ∫ Σ|F_f,i v_rim,i| dt), max traction use (|F_f|/(μ F_z), 0 when μ is
    unlimited), max |spring force| (N), steps run, whether the lane ran to the end (``completed``),
    whether it stopped because the state stopped being finite (``diverged``) and whether it was
    ended early by ``simulate``'s ``stop_on_breach`` / ``stop_after_slip_s``
    (``stopped_on_breach``).

    A run started from a checkpoint (``Lane.start``) has the whole run's series and summaries;
    ``first_cycle`` is the cycle it started at (``steps - first_cycle`` cycles were simulated by
    it). ``checkpoints``: the loop states stored on the way (``simulate(checkpoint_every=...)``).
    """

    rows: RecordedRows = field(repr=False)
    rms_position_error_m: float
    max_position_error_m: float
    max_position_error_time_s: float
    rms_orientation_error_rad: float
    max_orientation_error_rad: float
    min_vertical_force_n: float
    min_vertical_force_time_s: float | None
    min_vertical_force_wheel: int
    f_safe_breach_time_s: float | None
    rollover_time_s: float | None
    slip_time_s: float
    energy_j: float
    max_traction_use: float
    max_spring_force_n: float
    steps: int
    dt_s: float
    completed: bool
    diverged: bool
    stopped_on_breach: bool = False
    first_cycle: int = 0
    checkpoints: Checkpoints | None = field(default=None, repr=False, compare=False)

    # The series, each assembled from ``rows`` when first read (a check reads a few of them).
    t = _series(R_T, None)
    pose = _series(R_POSE)
    velocity = _series(R_VEL)
    accel = _series(R_ACC)
    accel_desired = _series(R_ACC_DES)
    accel_deformed = _series(R_ACC_DEF)
    vertical = _series(R_VERT)
    drive = _series(R_DRIVE)
    drive_command = _series(R_CMD)
    spring_force_n = _series(R_SPRING, None)
    position_error_m = _series(R_PERR, None)
    orientation_error_rad = _series(R_OERR, None)
    power_w = _series(R_POWER, None)
    burden_position = _series(R_BURDEN, 2)

    @functools.cached_property
    def slipping(self) -> np.ndarray:
        """Whether each wheel slipped in the cycle, Shape (K, 3) bool."""
        return self.rows.columns(R_SLIP, 3) > 0.5

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary; includes the ``simulate --json`` keys of DESIGN §5.

        A figure that does not exist (no cycle ran, no event happened) is ``None``, never NaN.
        """
        out = {
            "rms_position_error_m": self.rms_position_error_m,
            "max_position_error_m": self.max_position_error_m,
            "max_position_error_time_s": self.max_position_error_time_s,
            "rms_orientation_error_rad": self.rms_orientation_error_rad,
            "max_orientation_error_rad": self.max_orientation_error_rad,
            "min_vertical_force_n": self.min_vertical_force_n,
            "min_vertical_force_time_s": self.min_vertical_force_time_s,
            "min_vertical_force_wheel": "ABC"[self.min_vertical_force_wheel]
            if self.min_vertical_force_wheel >= 0
            else None,
            "f_safe_breach_time_s": self.f_safe_breach_time_s,
            "rollover_time_s": self.rollover_time_s,
            "slip_time_s": self.slip_time_s,
            "energy_j": self.energy_j,
            "max_traction_use": self.max_traction_use,
            "max_spring_force_n": self.max_spring_force_n,
            "steps": self.steps,
            "duration_s": self.steps * self.dt_s,
            "completed": self.completed,
            "diverged": self.diverged,
        }
        return {
            k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in out.items()
        }


def _result(
    lane: Lane, rec: np.ndarray, summ: np.ndarray, ck: tuple[int, np.ndarray], record_every: int
) -> LaneResult:
    """The lane's result from its own recorded rows (after the prefix of its start, if any),
    its summary vector and its checkpoints ``(every, carries)`` (every = 0: none)."""
    k = int(summ[SM_N_REC])
    r = RecordedRows((rec[:k],)) if lane.start is None else lane.start.prefix.then(rec[:k])
    n_err = max(summ[SM_N_ERR], 1.0)
    steps = int(summ[SM_STEPS])
    min_fz = float(summ[SM_MIN_FZ])
    dt = float(lane.reference.dt_s)
    checkpoints = Checkpoints(ck[0], ck[1], r, record_every, dt) if ck[0] > 0 else None
    return LaneResult(
        rows=r,
        rms_position_error_m=math.sqrt(summ[SM_SUM_SQ_POS] / n_err),
        max_position_error_m=float(summ[SM_MAX_POS]),
        max_position_error_time_s=float(summ[SM_MAX_POS_T]),
        rms_orientation_error_rad=math.sqrt(summ[SM_SUM_SQ_ORI] / n_err),
        max_orientation_error_rad=float(summ[SM_MAX_ORI]),
        min_vertical_force_n=min_fz if math.isfinite(min_fz) else math.nan,
        min_vertical_force_time_s=_opt_time(summ[SM_MIN_FZ_T]),
        min_vertical_force_wheel=int(summ[SM_MIN_FZ_WHEEL]),
        f_safe_breach_time_s=_opt_time(summ[SM_FSAFE_T]),
        rollover_time_s=_opt_time(summ[SM_ROLL_T]),
        slip_time_s=float(summ[SM_SLIP_T]),
        energy_j=float(summ[SM_ENERGY]),
        max_traction_use=float(summ[SM_MAX_TRACTION]),
        max_spring_force_n=float(summ[SM_MAX_SPRING]),
        steps=steps,
        dt_s=dt,
        completed=bool(
            steps == lane.steps and summ[SM_DIVERGED] == 0.0 and summ[SM_STOPPED] == 0.0
        ),
        diverged=bool(summ[SM_DIVERGED]),
        stopped_on_breach=bool(summ[SM_BREACH_STOP]),
        first_cycle=lane.first_cycle,
        checkpoints=checkpoints,
    )


def _checked_lanes(lanes: Sequence[Lane], record_every: int) -> tuple[list[Lane], int]:
    """The lanes as a list and ``record_every`` as an int, or a ValueError naming the input."""
    if isinstance(lanes, Lane):
        raise ValueError("simulate takes a sequence of lanes; wrap a single lane in a list")
    lanes = list(lanes)
    if not lanes:
        raise ValueError("simulate needs at least one lane")
    for i, lane in enumerate(lanes):
        if not isinstance(lane, Lane):
            raise ValueError(f"lane {i} must be a Lane, got {type(lane).__name__}")
    if isinstance(record_every, bool) or not isinstance(record_every, int | np.integer):
        raise ValueError(f"record_every must be a positive integer, got {record_every!r}")
    if record_every < 1:
        raise ValueError(f"record_every must be >= 1, got {record_every}")
    for i, lane in enumerate(lanes):
        if lane.start is not None and lane.start.source.record_every != record_every:
            raise ValueError(
                f"lane {i} starts from a run recorded every {lane.start.source.record_every} "
                f"cycles, not record_every = {record_every}"
            )
    return lanes, int(record_every)


def _layout(lanes: list[Lane], record_every: int) -> np.ndarray:
    """Per lane (L_* columns): the row of its reference at its first cycle (its start's, or 0),
    its last cycle, and where its recorded rows go (offset and room, one row per
    ``record_every`` cycles and the stop row). Shape (len(lanes), N_META)."""
    meta = np.zeros((len(lanes), N_META), dtype=np.int64)
    rec_off = 0
    for k, lane in enumerate(lanes):
        cap = -(-(lane.steps + 1 - lane.first_cycle) // record_every) + 1
        meta[k] = (lane.first_cycle - lane.reference_from, lane.steps, rec_off, cap)
        rec_off += cap
    return meta


def _hold_steps(lane: Lane) -> int:
    """How many control cycles after a motor clip or a wheel slip the lane's controller counts
    as saturated: its ``saturation_hold_s`` in cycles of the lane's dt, rounded up."""
    hold_s = lane.controller.kernel_params()[C_SAT_HOLD]
    return int(math.ceil(hold_s / lane.reference.dt_s - 1e-9))


def _rest_carry(lane: Lane) -> np.ndarray:
    """The loop state (``CY_*``, Shape (N_CARRY,)) of a run starting at rest on its reference's
    first row: the plant on the reference's first pose and twist, its burden at rest
    (``Plant.initial_state``); the controller's memory fresh and no saturation within its hold;
    nothing summed yet (no minimum vertical force, no event times, no wheel)."""
    ref = lane.reference
    carry = np.zeros(N_CARRY)
    carry[CY_STATE : CY_STATE + N_STATE] = lane.plant.initial_state(ref.pose[0], ref.velocity[0])
    carry[CY_SINCE_CLIP] = _hold_steps(lane) + 1
    for entry in (SM_MIN_FZ_T, SM_FSAFE_T, SM_ROLL_T):
        carry[CY_SUMS + entry] = np.nan
    carry[CY_SUMS + SM_MIN_FZ] = np.inf
    carry[CY_SUMS + SM_MIN_FZ_WHEEL] = -1.0
    return carry


def _carries(lanes: list[Lane], every: int) -> list[tuple[np.ndarray, int, np.ndarray]]:
    """Per lane ``(carry_in, ck_every, ck_out)`` of ``_run_lane``: its start's state, or a start
    at rest (``_rest_carry``), Shape (N_CARRY,); and the checkpoint rows to fill (Shape
    (M, N_CARRY), NaN; those of its start's run before its start copied in, so that they stay
    available)."""
    out = []
    for lane in lanes:
        start = lane.start
        carry_in = _rest_carry(lane) if start is None else np.ascontiguousarray(start.carry)
        m = lane.steps // every + 1 if every > 0 else 0
        ck = np.full((m, N_CARRY), np.nan)
        if start is not None and every > 0 and start.source.every == every:
            j = min(start.index, m)
            ck[:j] = start.source.carries[:j]
        out.append((carry_in, int(every), ck))
    return out


def simulate(
    lanes: Sequence[Lane],
    record_every: int = 10,
    stop_on_rollover: bool = True,
    parallel: bool | None = None,
    stop_on_breach: bool = False,
    stop_after_slip_s: float | None = None,
    checkpoint_every: int = 0,
) -> list[LaneResult]:
    """Run closed-loop simulations of all lanes in one compiled call.

    Args:
        lanes: the runs; they may differ in reference (and its dt_s), controller and plant, and
            may start from checkpoints of earlier runs (``Lane.start``).
        record_every: record one row of the series every this many control cycles (>= 1).
        stop_on_rollover: end a lane at the first cycle where a vertical force is negative.
        stop_on_breach: end a lane at the first cycle where a vertical force is below the lane
            vehicle's F_safe (for a pass/fail check that needs nothing after the first breach).
        stop_after_slip_s: end a lane once its total slip time exceeds this (s); ``None`` =
            never. Lanes ended by either have ``stopped_on_breach`` set.
        parallel: run lanes in parallel threads; ``None`` = when there is more than one lane.
            Results do not depend on it.
        checkpoint_every: store the loop state every this many control cycles
            (``LaneResult.checkpoints``; 0 = none), to start later runs from.

    Returns:
        One ``LaneResult`` per lane, in order. A lane started from a checkpoint has the whole
        run's series and summaries: the rows recorded before its start, then its own.
    """
    lanes, record_every = _checked_lanes(lanes, record_every)
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int | np.integer):
        raise ValueError(f"checkpoint_every must be an integer >= 0, got {checkpoint_every!r}")
    if checkpoint_every < 0:
        raise ValueError(f"checkpoint_every must be >= 0, got {checkpoint_every}")
    slip_stop = math.inf if stop_after_slip_s is None else float(stop_after_slip_s)
    if math.isnan(slip_stop):
        raise ValueError("stop_after_slip_s must be a number of seconds or None, not NaN")
    meta = _layout(lanes, record_every)
    carry = _carries(lanes, int(checkpoint_every))
    rec = np.zeros((int(meta[-1, L_REC_OFFSET] + meta[-1, L_REC_CAP]), N_REC))
    summ = np.zeros((len(lanes), N_SUMMARY))
    threads = len(lanes) > 1 if parallel is None else bool(parallel)
    _run_lanes(
        meta,
        [(lane.reference.pose, lane.reference.velocity, lane.reference.accel) for lane in lanes],
        np.ascontiguousarray([lane.plant.vehicle.kernel_params() for lane in lanes]),
        np.ascontiguousarray([lane.plant.burden_params() for lane in lanes]),
        np.ascontiguousarray([lane.controller.kernel_params() for lane in lanes]),
        np.ascontiguousarray([lane.controller.model.kernel_params() for lane in lanes]),
        np.array([lane.reference.dt_s for lane in lanes], dtype=float),
        np.array([_hold_steps(lane) for lane in lanes], dtype=np.int64),
        record_every,
        bool(stop_on_rollover),
        rec,
        summ,
        bool(stop_on_breach),
        slip_stop,
        # the configured count, without starting numba's threading layer (nothing here uses it)
        config.NUMBA_NUM_THREADS if threads else 1,
        carry,
    )
    return [
        _result(
            lane,
            rec[meta[k, L_REC_OFFSET] : meta[k, L_REC_OFFSET] + meta[k, L_REC_CAP]],
            summ[k],
            (int(checkpoint_every), carry[k][2]),
            record_every,
        )
        for k, lane in enumerate(lanes)
    ]


def open_loop(
    plant: Plant, initial_state: np.ndarray, commands: np.ndarray, dt_s: float
) -> np.ndarray:
    """Integrate the plant (RK4, compiled) under given drive commands, one per step.

    Args:
        plant: the exact world.
        initial_state: Shape (N_STATE,), e.g. from ``plant.initial_state``.
        commands: drive-force commands along f_A..f_C held over each step (N), Shape (N, 3).
        dt_s: step (s).

    Returns:
        States at t = 0, dt, …, N dt. Shape (N + 1, N_STATE).
    """
    if not isinstance(plant, Plant):
        raise ValueError(f"plant must be a Plant, got {type(plant).__name__}")
    try:
        dt = float(dt_s)
        s0 = np.array(initial_state, dtype=float)
        u = np.array(commands, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError("initial_state, commands and dt_s must be numeric") from exc
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt_s must be a finite positive number, got {dt_s!r}")
    if s0.shape != (N_STATE,) or not np.all(np.isfinite(s0)):
        raise ValueError(f"initial_state must be finite with shape ({N_STATE},), got {s0.shape}")
    if u.ndim != 2 or u.shape[1] != 3 or u.shape[0] < 1 or not np.all(np.isfinite(u)):
        raise ValueError(f"commands must be finite with shape (N, 3), N >= 1, got {u.shape}")
    states = np.empty((u.shape[0] + 1, N_STATE))
    _open_loop_kernel(
        plant.vehicle.kernel_params(),
        plant.burden_params(),
        s0,
        np.ascontiguousarray(u),
        dt,
        states,
    )
    return states
