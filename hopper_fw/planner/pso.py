"""Particle swarm optimisation, as in the paper (Yang 2017, eqs. 10-11).

The swarm's math lives in pure functions on a :class:`SwarmState` (after
pyswarms' backend); :func:`minimize_pso` only loops.  Every array carries
any leading batch shape, so K independent swarms (one per maneuver) advance
in one vectorised step: positions have shape (..., particles, D).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hopper_fw.planner.config import PSOOptions
from hopper_fw.planner.result import SolverResult


@dataclass(frozen=True)
class SwarmState:
    """A swarm, batch shape ``...``: positions and velocities (..., P, D), costs (..., P)."""

    position: np.ndarray
    velocity: np.ndarray
    best_position: np.ndarray
    best_cost: np.ndarray
    global_position: np.ndarray  # (..., D)
    global_cost: np.ndarray  # (...,)


def inertia_weight(options: PSOOptions, iteration: int) -> float:
    """w for iteration ``iteration`` (0-based), falling linearly over the run."""
    w0, w1 = options.inertia
    if options.iterations == 1:
        return w0
    return w0 + (w1 - w0) * iteration / (options.iterations - 1)


def _global_best(best_position: np.ndarray, best_cost: np.ndarray):
    """The swarm's best position (..., D) and cost (...,) from the particles' bests."""
    p, d = best_position.shape[-2:]
    flat_cost = best_cost.reshape(-1, p)
    index = flat_cost.argmin(axis=-1)
    rows = np.arange(flat_cost.shape[0])
    batch = best_cost.shape[:-1]
    position = best_position.reshape(-1, p, d)[rows, index].reshape(batch + (d,))
    return position, flat_cost[rows, index].reshape(batch)


def initial_state(position: np.ndarray, velocity: np.ndarray, cost: np.ndarray) -> SwarmState:
    """The swarm before its first step: every particle's best is where it starts."""
    global_position, global_cost = _global_best(position, cost)
    return SwarmState(
        position=position,
        velocity=velocity,
        best_position=position.copy(),
        best_cost=cost.copy(),
        global_position=global_position,
        global_cost=global_cost,
    )


def next_velocity(state: SwarmState, w: float, r: np.ndarray, options: PSOOptions) -> np.ndarray:
    """Eq. 10, clamped to +-vmax; ``r`` holds r1 and r2, shape (2, ..., P, D)."""
    x = state.position
    v = w * state.velocity
    v += options.c1 * r[0] * (state.best_position - x)
    v += options.c2 * r[1] * (state.global_position[..., None, :] - x)
    vmax = options.vmax
    return np.clip(v, -vmax, vmax, out=v)


def next_position(state: SwarmState, velocity: np.ndarray, options: PSOOptions) -> np.ndarray:
    """Eq. 11, clamped to the bounds."""
    x = state.position + velocity
    return np.clip(x, options.bounds[0], options.bounds[1], out=x)


def update_bests(
    state: SwarmState, position: np.ndarray, velocity: np.ndarray, cost: np.ndarray
) -> SwarmState:
    """Moves the swarm to ``position`` and keeps each particle's and the swarm's best."""
    better = cost < state.best_cost
    best_position = np.where(better[..., None], position, state.best_position)
    best_cost = np.where(better, cost, state.best_cost)
    global_position, global_cost = _global_best(best_position, best_cost)
    return SwarmState(
        position=position,
        velocity=velocity,
        best_position=best_position,
        best_cost=best_cost,
        global_position=global_position,
        global_cost=global_cost,
    )


def minimize_pso(
    cost: Callable[[np.ndarray], np.ndarray],
    dim: int,
    options: PSOOptions,
    rng: np.random.Generator,
    batch: tuple[int, ...] = (),
    callback: Callable[[int, SwarmState], None] | None = None,
) -> tuple[SolverResult, SwarmState]:
    """Minimise ``cost`` (positions (..., P, D) -> costs (..., P)) with a swarm.

    Returns the result (``x`` shape batch + (D,), ``history`` the swarm's best
    cost after each iteration) and the final swarm state.
    """
    shape = batch + (options.particles, dim)
    lo, hi = options.bounds
    vmax = options.vmax
    position = rng.uniform(lo, hi, shape)
    velocity = rng.uniform(-vmax, vmax, shape)
    state = initial_state(position, velocity, cost(position))
    history = np.empty((options.iterations + 1,) + batch)
    history[0] = state.global_cost
    for i in range(options.iterations):
        r = rng.random((2,) + shape)
        velocity = next_velocity(state, inertia_weight(options, i), r, options)
        position = next_position(state, velocity, options)
        state = update_bests(state, position, velocity, cost(position))
        history[i + 1] = state.global_cost
        if callback is not None:
            callback(i + 1, state)
    result = SolverResult(
        x=state.global_position,
        fun=state.global_cost if batch else float(state.global_cost),
        success=True,
        message=f"completed {options.iterations} iterations",
        nit=options.iterations,
        nfev=(options.iterations + 1) * options.particles,
        history=history,
    )
    return result, state
