"""Verify's checks of a build's re-plan at liftoff (``firmware.replan``), and the random
liftoff states they run on.

On :data:`STATES` liftoff states over the build's domain (:func:`liftoff_states`): the
generated C through gcc and on QEMU's mps2-an386 gives the float32 mirror's plans bit for
bit (status, steps, coefficients, every played setpoint by hash); for every plan the
status passes, the played setpoints, integrated independently under zero-order hold
(:func:`hopper_fw.model.zoh_final_state`), reach the goal within :data:`GOAL_TOLERANCE`;
its energy is within :data:`ENERGY_TOLERANCE` of the host planner's exact optimum for
that state (the refiner's SLSQP from the re-plan and from the library's start); both
ends are exactly 0; and the limit test was right (the played rates within the limits'
caps, the held l within l_range, every setpoint within its type).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hopper_fw.compiler import replan as rp

STATES = 1000
"""Liftoff states verify re-plans."""
SEED = 24
"""Their generator's seed: the same states on every run."""
GOAL_TOLERANCE = 2e-6
"""Played goal error allowed (rad, m)."""
ENERGY_TOLERANCE = 1e-3
"""Energy allowed above the host planner's exact optimum (relative)."""
SPREAD = 0.2
"""T, and l0 where the build has no l_range, vary by +-this (relative; l0 of the leg's
travel)."""


@dataclass(frozen=True)
class LiftoffStates:
    """S re-plan inputs: ``liftoff`` and ``goal`` (S, 3) (psi rad, l m, theta rad) and
    ``ticks`` (S,) N."""

    liftoff: np.ndarray
    goal: np.ndarray
    ticks: np.ndarray


def liftoff_states(man, count: int = STATES, seed: int = SEED) -> LiftoffStates:
    """Random liftoff states over a build's domain: l0 within l_range (else within
    +-:data:`SPREAD` of the leg's travel around the start), psi0 and theta0 anywhere in
    [-pi, pi]; the goal the liftoff plus a displacement the grid holds (goal.psi and
    goal.theta shifted with the liftoff, goal.l as given) and the base maneuver's for
    what the grid does not vary; T within +-:data:`SPREAD` of the grid's durations (the
    base duration's), N = T * rate rounded to the nearest."""
    rng = np.random.default_rng(seed)
    base, lim = man.base, man.limits
    start, goal0 = base.start.as_array(), base.goal.as_array()
    if lim.l_range is not None:
        l0 = rng.uniform(*lim.l_range, count)
    else:
        travel = abs(goal0[1] - start[1]) or 0.01
        l0 = start[1] + rng.uniform(-SPREAD, SPREAD, count) * travel
    liftoff = np.column_stack([rng.uniform(-math.pi, math.pi, count), l0,
                               rng.uniform(-math.pi, math.pi, count)])  # fmt: skip
    goal = np.column_stack([liftoff[:, 0] + goal0[0] - start[0], np.full(count, goal0[1]),
                            liftoff[:, 2] + goal0[2] - start[2]])  # fmt: skip
    lo, hi = base.duration, base.duration
    index = {"psi": 0, "l": 1, "theta": 2}
    for g in man.grid:
        if g.key == rp.DURATION_KEY:
            lo, hi = g.start, g.stop
            continue
        k = index[g.key.split(".")[1]]
        value = rng.uniform(g.start, g.stop, count)
        goal[:, k] = value if k == 1 else liftoff[:, k] + value - start[k]
    t = rng.uniform(lo * (1 - SPREAD), hi * (1 + SPREAD), count)
    ticks = np.maximum(2, np.round(t * man.rate_hz)).astype(np.int64)
    return LiftoffStates(liftoff, goal, ticks)


def check_record(man) -> None:
    """InputError unless the build's re-plan was generated with this version's solver
    constants (the mirror is this version's): a build from another one must be rebuilt."""
    from hopper_fw.errors import InputError

    record = man.replan or {}
    ours = rp.record_constants()
    differ = [(f"{k} missing" if k not in record else f"{k} {record[k]}")
              + f" (this version: {v})" for k, v in ours.items() if record.get(k) != v]  # fmt: skip
    if differ:
        raise InputError(
            f"{man.directory}: its re-plan was generated with other constants"
            f" ({'; '.join(differ)}); rebuild it with this version"
        )


def mirror(man, states: LiftoffStates) -> rp.Replanned:
    """The mirror's re-plans of ``states`` for a build manifest (InputError for a build
    whose re-plan another version generated)."""
    check_record(man)
    view = rp.manifest_view(man)
    return rp.replan_states(view, states.liftoff, states.goal, states.ticks)


def sources(man) -> dict[str, str]:
    """The build's C sources its re-plan is compiled with (file name -> text)."""
    names = [f"{man.name}.h", f"{man.name}.c", f"{man.name}_replan.h", f"{man.name}_replan.c"]
    return {n: (Path(man.directory) / n).read_text() for n in names}


def same_as_mirror(run, m: rp.Replanned) -> np.ndarray:
    """(S,) bool: a C run's plan is the mirror's bit for bit."""
    from hopper_fw.compiler.replan_check import mirror_hashes

    hashes = mirror_hashes(m.e, m.ticks)
    same = (run.status == m.status) & (run.iterations == m.iterations)
    for i in np.flatnonzero(same):
        same[i] = (
            np.array_equal(run.x[i].view(np.uint32), m.x[i].view(np.uint32))
            and np.array_equal(run.e[i], m.e[i])
            and np.array_equal(run.hashes[i], hashes[i])
            and run.residual[i].view(np.uint32) == m.residual[i].view(np.uint32)
        )
    return same


@dataclass(frozen=True)
class Played:
    """What the ok plans play, measured: per state (S,) the largest goal error (rad, m; nan
    where not ok), the energy relative to the host's optimum minus 1 (nan where not ok or
    the host found none), whether both ends (ticks 0, N and N + 1) are 0 and whether the
    limits held."""

    goal_error: np.ndarray
    energy: np.ndarray
    ends_zero: np.ndarray
    limits_held: np.ndarray


def played(man, states: LiftoffStates, m: rp.Replanned, host: bool = True) -> Played:
    """The played setpoints of every ok plan integrated under zero-order hold, its energy
    against the host planner's (``host``), its ends and its limits."""
    from hopper_fw.model import Maneuver, State, zoh_final_state

    view = rp.manifest_view(man)
    S = len(states.ticks)
    err = np.full(S, np.nan)
    energy = np.full(S, np.nan)
    ends = np.ones(S, dtype=bool)
    held = np.ones(S, dtype=bool)
    lim = man.limits
    caps = [None if r is None else math.floor(r / lsb * (1 + 1e-12))
            for r, lsb in zip((lim.psi_rate, lim.l_rate), view.lsb, strict=True)]  # fmt: skip
    refine = _host(view) if host else None
    for i in np.flatnonzero(m.status == rp.CONVERGED):
        n = int(m.ticks[i])
        v = m.setpoints(i)
        ends[i] = bool(np.all(v[:, 0] == 0) and np.all(v[:, n] == 0))
        dt = 1.0 / man.rate_hz
        u = [v[a, :n] * view.lsb[a] for a in (0, 1)]
        q = zoh_final_state(man.robot, states.liftoff[i], u[0], u[1], dt)
        err[i] = float(np.max(np.abs(q - states.goal[i])))
        ok = True
        for a in (0, 1):
            _, hi = rp.INT_RANGE[view.types[a]]
            ok &= bool(np.abs(v[a]).max() <= hi)
            if caps[a] is not None:
                ok &= bool(np.abs(v[a]).max() <= caps[a])
        if lim.l_range is not None:
            path = states.liftoff[i, 1] + np.concatenate([[0.0], np.cumsum(u[1]) * dt])
            ok &= bool(path.min() >= lim.l_range[0] and path.max() <= lim.l_range[1])
        held[i] = ok
        if refine is not None:
            T = n / man.rate_hz
            mv = Maneuver(man.robot, T, State(*states.liftoff[i]), State(*states.goal[i]), lim)
            best = refine(mv, m.x[i])
            if best is not None:
                energy[i] = (float((m.x[i].astype(float) ** 2).sum()) / T) / best - 1.0
    return Played(err, energy, ends, held)


def _host(view: rp.ReplanView):
    """refine(maneuver, x) -> the host planner's exact optimum's energy (J-like, as the
    planner states it) from the re-plan's coefficients ``x`` (2, n) and from zero, or None
    when it accepts none."""
    from hopper_fw.planner.basis import ZeroEndBasis
    from hopper_fw.planner.config import RefineOptions
    from hopper_fw.planner.refine import Refiner

    basis = ZeroEndBasis(view.degree, view.smooth)
    rot = view.tables(np.float64).rotation

    def refine(maneuver, x) -> float | None:
        T = maneuver.duration
        z = np.concatenate([rot.T @ x[a].astype(float) for a in (0, 1)]) / T
        res = Refiner(basis, maneuver, RefineOptions()).warm([z, np.zeros_like(z)])
        return None if res is None else float(res.fun)

    return refine
