"""The planner: a paper-faithful PSO, then exact refinement to the goal.

:func:`plan` plans one maneuver, :func:`plan_many` plans K maneuvers with
one vectorised swarm of shape (K, particles, D).  Both return
:class:`PlanResult`, whose trajectory has zero ends exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from hopper_fw.errors import InputError, PlanningError
from hopper_fw.model import Maneuver
from hopper_fw.planner.config import Parametrization, PlannerConfig, RefineOptions
from hopper_fw.planner.objective import PenaltyObjective
from hopper_fw.planner.physics import FastPath, gauss_legendre_01
from hopper_fw.planner.poly import exact_zero_ends, grid_step, zero_end_moves
from hopper_fw.planner.pso import SwarmState, minimize_pso
from hopper_fw.planner.refine import LIMIT_MARGIN, Extremum, Refiner, newton_step
from hopper_fw.planner.result import SolverResult
from hopper_fw.planner.trajectory import Trajectory

LIMITED_STARTS = 4
"""Multiple of ``refine.starts`` tried on the grid for a limited plan."""
GOAL_TOLERANCE = 1e-9
"""Largest |q(T) - qf| (rad, m) a refined plan may have, checked on its final polynomials."""

Progress = Callable[[float, str], None]
"""progress(fraction done in [0, 1], stage name)."""


@dataclass(frozen=True)
class PlanResult:
    """A planned maneuver.

    ``x``: coefficients (a1, a2) of the family, shape (2 * size,);
    ``final``: q(T) of the emitted polynomials, shape (3,);
    ``swarm``: the PSO's result (with its best-cost history);
    ``refinement``: the SLSQP multi-start's result, None for the paper method;
    ``optima``: energies of the distinct local optima the multi-start found.
    """

    maneuver: Maneuver
    config: PlannerConfig
    trajectory: Trajectory
    x: np.ndarray
    success: bool
    message: str
    energy: float
    final: np.ndarray
    swarm: SolverResult
    refinement: SolverResult | None = None
    optima: tuple[float, ...] = ()

    @property
    def terminal_error(self) -> float:
        """max |q(T) - qf| (rad or m)."""
        return float(np.max(np.abs(self.final - self.maneuver.goal.as_array())))

    @property
    def nfev(self) -> int:
        return self.swarm.nfev + (self.refinement.nfev if self.refinement else 0)


def trajectory_of(
    maneuver: Maneuver, par: Parametrization, z: np.ndarray, refiner: Refiner | None = None
) -> Trajectory:
    """Exact-zero-end monomial polynomials for coefficients z, shape (2 * size,).

    With a ``refiner``, the monomials are also corrected by Newton steps on
    the goal, so that the conversion from the basis to monomials (whose
    coefficients grow with the degree) does not cost the goal accuracy.
    """
    basis = par.zero_end
    n = basis.size
    mono = basis.monomial  # (size, degree + 1), extended precision

    def monomial(coef: np.ndarray) -> np.ndarray:
        return (coef.astype(np.longdouble) @ mono).astype(float)

    c1 = exact_zero_ends(monomial(z[:n]), par.smooth_ends)
    c2 = exact_zero_ends(monomial(z[n:]), par.smooth_ends)
    goal = maneuver.goal.as_array()
    for _ in range(4 if refiner is not None else 0):
        traj = Trajectory(maneuver.robot, maneuver.duration, maneuver.start, tuple(c1), tuple(c2))
        error = traj.final_state() - goal
        if np.max(np.abs(error)) <= 1e-12:
            break
        dz = -newton_step(refiner.constraint_jacobian(z), error)
        z = z + dz
        c1 = exact_zero_ends(c1 + monomial(dz[:n]), par.smooth_ends)
        c2 = exact_zero_ends(c2 + monomial(dz[n:]), par.smooth_ends)
    if refiner is not None:
        c1, c2 = _lattice_round(maneuver, par.smooth_ends, c1, c2)
        c2 = _end_within_l_range(maneuver, par.smooth_ends, c2)
    return Trajectory(
        maneuver.robot,
        maneuver.duration,
        maneuver.start,
        tuple(float(c) for c in c1),
        tuple(float(c) for c in c2),
    )


def _lattice_round(
    maneuver: Maneuver, smooth: bool, c1: np.ndarray, c2: np.ndarray, passes: int = 400
):
    """Moves the monomials by whole grid steps (ends stay exactly zero) towards the goal.

    At high degree the grid of :func:`exact_zero_ends` is coarse enough
    (~1e-10) for its rounding to show in q(T); a greedy search over moves of
    single grid steps, predicted with the linearised q(T), takes that back.
    """
    traj = Trajectory(maneuver.robot, maneuver.duration, maneuver.start, tuple(c1), tuple(c2))
    error = traj.final_state() - maneuver.goal.as_array()
    jac1, jac2 = _monomial_jacobian(traj)
    moves = []
    for coef, jac, axis in ((c1, jac1, 0), (c2, jac2, 1)):
        step = grid_step(coef)
        for move in zero_end_moves(len(coef), smooth):
            effect = sum(n * jac[:, k] for k, n in move.items()) * step
            moves.append((axis, move, step, effect))
    if not moves:
        return c1, c2
    effects = np.array([m[3] for m in moves])  # (moves, 3)
    coefs = [c1.copy(), c2.copy()]
    for _ in range(passes):
        norm = float(error @ error)
        plus = ((error + effects) ** 2).sum(1)
        minus = ((error - effects) ** 2).sum(1)
        i_p, i_m = int(np.argmin(plus)), int(np.argmin(minus))
        sign, i = (1, i_p) if plus[i_p] <= minus[i_m] else (-1, i_m)
        if min(plus[i_p], minus[i_m]) >= norm:
            break
        axis, move, step, effect = moves[i]
        for k, n in move.items():
            coefs[axis][k] += sign * n * step
        error = error + sign * effect
    return coefs[0], coefs[1]


def _end_within_l_range(maneuver: Maneuver, smooth: bool, c2: np.ndarray) -> np.ndarray:
    """Moves u2's monomials by whole grid steps until l(T), in exact rationals, lies in
    l_range with room for the rounding of any float evaluation of it: a goal on a bound
    is otherwise met only to rounding, from either side.

    The room is 4 (n + 2) eps (|l0| + T sum |c_k| / (k + 1)), n = len(c2): a bound on
    the error of forming the integral's n + 1 coefficients and summing them (Horner
    at tau = 1), with a factor 2 to spare.  It is far below the goal tolerance.
    """
    if maneuver.limits.l_range is None:
        return c2
    lo, hi = (Fraction(v) for v in maneuver.limits.l_range)
    T, l0 = Fraction(maneuver.duration), Fraction(maneuver.start.l)
    size = abs(l0) + T * sum(abs(Fraction(c)) / (k + 1) for k, c in enumerate(c2))
    room = 4 * (len(c2) + 2) * Fraction(np.finfo(float).eps) * size
    if hi - lo > 4 * room:
        lo, hi = lo + room, hi - room
    effects = [
        (sum(Fraction(n, k + 1) for k, n in move.items()), move)
        for move in zero_end_moves(len(c2), smooth)
    ]
    effect, move = min((e for e in effects if e[0] != 0), key=lambda e: abs(e[0]))
    step = grid_step(c2)
    per_move = T * effect * Fraction(step)  # change of l(T) per application of ``move``
    end = l0 + T * sum(Fraction(c) / (k + 1) for k, c in enumerate(c2))
    if lo <= end <= hi:
        return c2
    need = ((lo if end < lo else hi) - end) / per_move  # moves to reach the bound
    count = math.ceil(need) if need > 0 else math.floor(need)  # ... and just past it
    c2 = c2.copy()
    for k, n in move.items():
        c2[k] += count * n * step
    return c2


def _monomial_jacobian(traj: Trajectory, nodes: int = 64):
    """d q(T) / d c for the monomial coefficients of u1 and u2, shapes (3, len)."""
    c1, c2 = (np.asarray(c) for c in (traj.psi_poly, traj.l_poly))
    T = traj.duration
    tau, w = gauss_legendre_01(nodes)
    (q, u) = traj.at_time(tau * T)
    k = traj.robot.k(q[:, 1])
    dk = traj.robot.dk(q[:, 1])
    j1 = np.zeros((3, len(c1)))
    j2 = np.zeros((3, len(c2)))
    powers1 = tau[:, None] ** np.arange(len(c1))
    powers2 = tau[:, None] ** np.arange(1, len(c2) + 1) / np.arange(1, len(c2) + 1)
    j1[0] = T / np.arange(1, len(c1) + 1)
    j1[2] = -T * (w * k) @ powers1
    j2[1] = T / np.arange(1, len(c2) + 1)
    j2[2] = -T * T * (w * dk * u[:, 0]) @ powers2
    return j1, j2


def _limit_report(extrema: list[Extremum]) -> str:
    """e.g. 'psi_rate 0.2041 beyond 0.2 (violated), l_max 0.4 at 0.4 (active)'."""
    parts = []
    for e in extrema:
        scale = max(abs(e.limit), 1e-3)
        if e.excess > 0.0:
            parts.append(f"{e.name} {e.value:.4g} beyond {e.limit:.4g} (violated)")
        elif e.excess > -1e-6 * scale:
            parts.append(f"{e.name} {e.value:.4g} at {e.limit:.4g} (active)")
        else:
            parts.append(f"{e.name} {e.value:.4g} within {e.limit:.4g}")
    return ", ".join(parts) if parts else "none set"


def _relaxed(maneuver: Maneuver, name: str, factor: float) -> Maneuver | None:
    """The maneuver with one limit loosened by ``factor`` (rates times it, a range bound
    moved out by (factor - 1) spans); None if that makes no valid maneuver."""
    from dataclasses import replace

    lim = maneuver.limits
    try:
        if name in ("psi_rate", "l_rate"):
            limits = replace(lim, **{name: getattr(lim, name) * factor})
        else:
            lo, hi = lim.l_range
            grow = (factor - 1.0) * (hi - lo)
            limits = replace(lim, l_range=(lo, hi + grow) if name == "l_max" else (lo - grow, hi))
        return replace(maneuver, limits=limits)
    except InputError:
        return None


_LOOSER = (1.1, 1.25, 1.5, 2.0, 3.0, 4.0)


def _what_would_reach(maneuver: Maneuver, config: PlannerConfig, near, starts) -> str:
    """What the feasibility search found would make the goal reachable (or that it did not)."""
    from dataclasses import replace

    par = config.parametrization

    def reachable(m: Maneuver) -> bool:
        ref = Refiner(par.zero_end, m, config.refine)
        return ref.closest([near.x, *starts[:2]]).residual <= config.refine.tolerance

    def smallest(make) -> tuple[float, Maneuver] | None:
        """The smallest factor (of _LOOSER, then 3 bisection steps) whose maneuver reaches."""
        below = 1.0
        for f in _LOOSER:
            m = make(f)
            if m is not None and reachable(m):
                for _ in range(3):
                    mid = 0.5 * (below + f)
                    mm = make(mid)
                    if mm is not None and reachable(mm):
                        f, m = mid, mm
                    else:
                        below = mid
                return f, m
            below = f
        return None

    found = []
    hit = smallest(lambda f: replace(maneuver, duration=maneuver.duration * f))
    if hit is not None:
        found.append(f"duration {hit[1].duration:.4g} s")
    for name in near.binding:
        hit = smallest(lambda f, name=name: _relaxed(maneuver, name, f))
        if hit is not None:
            lim = hit[1].limits
            value = (
                getattr(lim, name)
                if name.endswith("rate")
                else lim.l_range[1]
                if name == "l_max"
                else lim.l_range[0]
            )
            found.append(f"{name} {value:.4g}")
    if found:
        return "reachable, as found, with " + " or with ".join(found) + " (one change at a time)"
    if not near.binding:
        return "no limit binds there: the family itself cannot reach it (raise the degree)"
    return (
        f"no duration up to {_LOOSER[-1]:g}x and no single binding limit up to"
        f" {_LOOSER[-1]:g}x looser reached it"
    )


def _starts(
    par: Parametrization,
    state: SwarmState,
    best: np.ndarray,
    options: RefineOptions,
    rng: np.random.Generator,
    limited: bool = False,
) -> list[np.ndarray]:
    """Refinement starts: the swarm's best, the best distinct particles, then random draws
    at three scales; limited plans take LIMITED_STARTS times as many (their first phase,
    on the grid, is cheap, and limits make more local optima)."""
    count = options.starts * (LIMITED_STARTS if limited else 1)
    decode = par.block_decode
    order = np.argsort(state.best_cost)
    starts = [decode @ best]
    for i in order:
        z = decode @ state.best_position[i]
        if len(starts) >= max(1, options.starts // 2):
            break
        if all(np.max(np.abs(z - s)) > 1e-6 for s in starts):
            starts.append(z)
    scale = float(np.sqrt(np.mean(starts[0] ** 2))) or 0.1
    spread = (1.0, 0.3, 3.0)  # the swarm's scale, then smaller and larger (limits bend it)
    while len(starts) < count:
        starts.append(rng.normal(0.0, scale * spread[len(starts) % 3], starts[0].shape))
    return starts


def _refine(
    maneuver: Maneuver,
    config: PlannerConfig,
    state: SwarmState,
    best: np.ndarray,
    rng: np.random.Generator,
):
    par = config.parametrization
    refiner = Refiner(par.zero_end, maneuver, config.refine)
    starts = _starts(par, state, best, config.refine, rng, maneuver.limits.any)
    result, found, near = refiner.run(starts)
    optima: list[float] = []
    for energy, _ in found:
        if all(abs(energy - e) > 1e-7 * max(1.0, e) for e in optima):
            optima.append(energy)
    if not result.success and near.residual <= config.refine.tolerance:
        raise PlanningError(  # not seen in any sweep; stated rather than called unreachable
            f"planning failed: the goal is reachable within the limits (|q(T) - qf| ="
            f" {near.residual:.3g} found), but no optimum from {len(starts) + 1} starts kept"
            f" every limit a quarter margin ({LIMIT_MARGIN:g} relative) inside its bound;"
            f" limits there: {_limit_report(refiner.extrema(near.x))}"
        )
    if not result.success:
        r = refiner.residual(near.x)
        binding = ", ".join(near.binding) or "none"
        raise PlanningError(
            f"goal unreachable: the closest the family gets within the limits is"
            f" |q(T) - qf| = {near.residual:.3g} (psi {r[0]:+.3g} rad, l {r[1]:+.3g} m,"
            f" theta {r[2]:+.3g} rad), minimised from {len(starts) + 1} starts;"
            f" binding there: {binding}; limits: {_limit_report(refiner.extrema(near.x))};"
            f" {_what_would_reach(maneuver, config, near, starts)}"
        )
    return refiner, result, tuple(optima)


def _finish(
    maneuver: Maneuver,
    config: PlannerConfig,
    z: np.ndarray,
    swarm: SolverResult,
    refiner: Refiner | None,
    refinement: SolverResult | None,
    optima: tuple[float, ...],
) -> PlanResult:
    par = config.parametrization
    if refiner is None:
        refiner = Refiner(par.zero_end, maneuver, config.refine)
    traj = trajectory_of(maneuver, par, z, refiner if config.method == "refined" else None)
    final = traj.final_state()
    error = float(np.max(np.abs(final - maneuver.goal.as_array())))
    bad = [b for b in traj.limit_excess(maneuver.limits) if b[2] > 0.0]
    if bad:
        name, tau, excess = max(bad, key=lambda b: b[2])
        raise PlanningError(
            f"{config.method} plan violates {name} by {excess:.3g} at t = "
            f"{tau * maneuver.duration:.3f} s; limits: {_limit_report(refiner.extrema(z))}"
        )
    if config.method == "refined" and error > GOAL_TOLERANCE:
        raise PlanningError(f"goal missed after refinement: |q(T) - qf| = {error:.3g}")
    message = (
        refinement.message
        if refinement is not None
        else f"penalty PSO (mu = {config.penalty:g}); goal not enforced"
    )
    return PlanResult(
        maneuver=maneuver,
        config=config,
        trajectory=traj,
        x=z,
        success=True,
        message=message,
        energy=traj.energy(),
        final=final,
        swarm=swarm,
        refinement=refinement,
        optima=optima,
    )


def _one_blas_thread():
    """A context with one BLAS thread.  The planner's linear algebra is small (SLSQP's
    LAPACK subproblem on <= a few hundred rows, the swarm's matrices): there BLAS
    threads only cost, and on a 2-core machine under load OpenBLAS's two threads made
    a limited plan 2-3x slower (touchdown_prep 1.9 s against 0.8 s, in one process)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def plan(
    maneuver: Maneuver, config: PlannerConfig | None = None, progress: Progress | None = None
) -> PlanResult:
    """Plans one maneuver; raises :class:`PlanningError` when the goal is unreachable."""
    with _one_blas_thread():
        return _plan(maneuver, config or PlannerConfig(), progress)


def _plan(maneuver: Maneuver, config: PlannerConfig, progress: Progress | None) -> PlanResult:
    swarm, state, rng = _swarm(maneuver, config, progress)
    if progress and config.method == "refined":
        progress(1.0, "refine")
    return _after_swarm(maneuver, config, swarm, state, swarm.x, rng)


def _swarm(maneuvers, config: PlannerConfig, progress: Progress | None):
    """The paper's PSO on one maneuver, or on a list of K as one (K, particles, D) swarm:
    (SolverResult, SwarmState, the generator the refinement continues with)."""
    par = config.parametrization
    rng = np.random.default_rng(config.pso.seed)
    path = FastPath(par.zero_end, par.decode, nodes=config.nodes)
    objective = PenaltyObjective(path, maneuvers, config.penalty)
    batch = (len(maneuvers),) if isinstance(maneuvers, list) else ()
    swarm, state = minimize_pso(
        objective,
        2 * par.dim,
        config.pso,
        rng,
        batch=batch,
        callback=_swarm_progress(progress, config.pso.iterations),
    )
    return swarm, state, rng


def _after_swarm(
    maneuver: Maneuver,
    config: PlannerConfig,
    swarm: SolverResult,
    state: SwarmState,
    best: np.ndarray,
    rng: np.random.Generator,
) -> PlanResult:
    """The paper method's plan from the swarm's best, or the refined plan from its swarm."""
    if config.method == "paper":
        return _finish(
            maneuver, config, config.parametrization.block_decode @ best, swarm, None, None, ()
        )
    refiner, refinement, optima = _refine(maneuver, config, state, best, rng)
    return _finish(maneuver, config, refinement.x, swarm, refiner, refinement, optima)


def plan_many(
    maneuvers: Sequence[Maneuver],
    config: PlannerConfig | None = None,
    progress: Progress | None = None,
    gaps: bool = False,
) -> list[PlanResult]:
    """Plans K maneuvers with one vectorised swarm of shape (K, particles, D).

    The refined method then refines each maneuver from its own swarm.  A
    maneuver that cannot be planned raises :class:`PlanningError` naming its index;
    with ``gaps``, its :class:`PlanningError` takes its place in the list instead
    (a maneuver library lists its unreachable points), and the others are planned.
    """
    maneuvers = list(maneuvers)
    if not maneuvers:
        return []
    with _one_blas_thread():
        return _plan_many(maneuvers, config or PlannerConfig(), progress, gaps)


def _plan_many(
    maneuvers: list[Maneuver], config: PlannerConfig, progress: Progress | None, gaps: bool
) -> list[PlanResult | PlanningError]:
    swarm, state, rng = _swarm(maneuvers, config, progress)
    results = []
    for k, maneuver in enumerate(maneuvers):
        one = SolverResult(
            swarm.x[k],
            float(swarm.fun[k]),
            True,
            swarm.message,
            swarm.nit,
            swarm.nfev,
            swarm.history[:, k],
        )
        sub = SwarmState(*(getattr(state, f)[k] for f in SwarmState.__dataclass_fields__))
        try:
            results.append(_after_swarm(maneuver, config, one, sub, swarm.x[k], rng))
        except PlanningError as exc:
            failed = PlanningError(f"maneuver {k}: {exc}")
            if not gaps:
                raise failed from None
            results.append(failed)
        if progress:
            progress((k + 1) / len(maneuvers), "refine")
    return results


def _swarm_progress(progress: Progress | None, iterations: int):
    if progress is None:
        return None
    step = max(1, iterations // 100)

    def callback(i: int, _state: SwarmState) -> None:
        if i % step == 0 or i == iterations:
            progress(i / iterations, "swarm")

    return callback
