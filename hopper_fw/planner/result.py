"""The one result type every solver of the planner returns (after scipy.optimize)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SolverResult:
    """Outcome of one solver run.

    ``x``: best decision vector, shape (D,), or (K, D) for a batch of K problems;
    ``fun``: objective at ``x``, float or shape (K,);
    ``nit``/``nfev``: iterations and objective evaluations (per candidate);
    ``history``: best objective after each iteration, shape (nit + 1,) or (nit + 1, K).
    """

    x: np.ndarray
    fun: float | np.ndarray
    success: bool
    message: str
    nit: int
    nfev: int
    history: np.ndarray | None = None
