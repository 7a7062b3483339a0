"""The plan file (``hopper-plan/1``, JSON): the contract with the profile compiler.

This module is the only place that writes or reads it.  ``controls.<axis>.
poly_tau`` holds the ascending coefficients in tau = t / T of each control in
SI units (rad/s, m/s) at full float64 precision (``repr`` round-trips).  A
``checksum`` (SHA-256 of the canonical JSON of everything else) lets a
reader reject a hand-edited or damaged file.
"""

from __future__ import annotations

import json
import math
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hopper_fw import __version__
from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.errors import InputError, PlanFileError
from hopper_fw.fileio import content_checksum, read_input
from hopper_fw.model import STATE_NAMES, Limits, Robot, State
from hopper_fw.planner.poly import horner

if TYPE_CHECKING:  # the reader (compiler, streamer) must not load the planner's solvers
    from hopper_fw.planner.solve import PlanResult
    from hopper_fw.planner.trajectory import Trajectory

FORMAT = "hopper-plan/1"
MAX_COEFFICIENTS = 16
MAX_PLAN = 1 << 20
"""Largest plan file (bytes): a plan is a few kB."""


@dataclass(frozen=True)
class PlanFile:
    """A loaded, validated plan file."""

    name: str
    robot: Robot
    duration: float
    start: State
    goal: State
    limits: Limits
    psi_poly: tuple[float, ...]
    l_poly: tuple[float, ...]
    smooth_ends: bool
    method: str
    energy: float
    final: State
    terminal_error: float
    checksum: str
    document: dict

    @property
    def trajectory(self) -> Trajectory:
        from hopper_fw.planner.trajectory import Trajectory

        return Trajectory(self.robot, self.duration, self.start, self.psi_poly, self.l_poly)

    def poly(self, axis: str) -> tuple[float, ...]:
        return {"psi": self.psi_poly, "l": self.l_poly}[axis]


def _history_summary(history: np.ndarray) -> dict:
    n = len(history) - 1
    marks = sorted({0, *(round(n * f / 10) for f in range(1, 11))})
    return {"iterations": marks, "best_cost": [float(history[i]) for i in marks]}


def plan_document(result: PlanResult, name: str, profile_sha256: str = "") -> dict:
    """The plan file's content as a JSON-ready dict (no timestamps: same input, same bytes)."""

    m = result.maneuver
    cfg = result.config
    traj = result.trajectory
    peak = traj.peak_rates()
    l_lo, l_hi = traj.l_range()
    doc = {
        "format": FORMAT,
        "name": name,
        "model": m.robot.as_dict(),
        "duration": m.duration,
        "start": m.start.as_dict(),
        "goal": m.goal.as_dict(),
        "limits": m.limits.as_dict(),
        "controls": {
            axis: {
                "poly_tau": [float(c) for c in poly],
                "unit": VELOCITY_UNIT[axis],
                "degree": len(poly) - 1,
            }
            for axis, poly in zip(AXES, (traj.psi_poly, traj.l_poly), strict=True)
        },
        "smooth_ends": cfg.parametrization.smooth_ends,
        "result": {
            "energy": result.energy,
            "final": State.from_array(result.final).as_dict(),
            "terminal_error": result.terminal_error,
            "peak_rate": {"psi": peak[0], "l": peak[1]},
            "l_range": [l_lo, l_hi],
            "message": result.message,
            "local_optima": list(result.optima),
        },
        "planner": {
            "method": cfg.method,
            "parametrization": cfg.parametrization.as_dict(),
            "pso": cfg.pso.as_dict(),
            "penalty": cfg.penalty,
            "swarm_best_cost": float(result.swarm.fun),
            "swarm_history": _history_summary(result.swarm.history),
            "evaluations": result.nfev,
            "refine_iterations": result.refinement.nit if result.refinement else 0,
        },
        "provenance": provenance(profile_sha256),
    }
    doc["checksum"] = content_checksum(doc)
    return doc


def provenance(profile_sha256: str) -> dict:
    """What made a plan: hopper-fw, numpy, scipy and Python versions, and the profile."""
    import scipy

    return {
        "hopper_fw": __version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "python": platform.python_version(),
        "profile_sha256": profile_sha256,
    }


def dumps_plan(result: PlanResult, name: str, profile_sha256: str = "") -> str:
    """The plan file's text."""
    return json.dumps(plan_document(result, name, profile_sha256), indent=2, allow_nan=False) + "\n"


# --- reading -------------------------------------------------------------------


def _get(doc: dict, path: str):
    node = doc
    for key in path.split("."):
        if not isinstance(node, dict) or key not in node:
            raise PlanFileError(f"missing key {path!r}")
        node = node[key]
    return node


def _number(doc: dict, path: str) -> float:
    value = _get(doc, path)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PlanFileError(f"{path}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise PlanFileError(f"{path}: not finite ({value!r})")
    return float(value)


def _finite(value, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PlanFileError(f"{path}: expected a number, got {value!r}")
    value = float(value)  # OverflowError for a huge int: caught in loads_plan
    if not math.isfinite(value):
        raise PlanFileError(f"{path}: not finite ({value!r})")
    return value


def _state(doc: dict, path: str) -> State:
    return State(*(_number(doc, f"{path}.{k}") for k in STATE_NAMES))


def _poly(doc: dict, axis: str, smooth: bool) -> tuple[float, ...]:
    path = f"controls.{axis}.poly_tau"
    coef = _get(doc, path)
    if not isinstance(coef, list) or not 3 <= len(coef) <= MAX_COEFFICIENTS:
        raise PlanFileError(f"{path}: expected a list of 3 to {MAX_COEFFICIENTS} numbers")
    for i, c in enumerate(coef):
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c):
            raise PlanFileError(f"{path}[{i}]: expected a finite number, got {c!r}")
    c = np.array(coef, dtype=float)
    checks = [("u(0)", c[0]), ("u(T)", horner(c, 1.0)), ("u(T) (sum)", math.fsum(c))]
    if smooth:
        d = c[1:] * np.arange(1, len(c))
        checks += [("du/dt(0)", c[1]), ("du/dt(T)", math.fsum(d))]
    for what, value in checks:
        if value != 0.0:
            raise PlanFileError(
                f"controls.{axis}.poly_tau: {what} = {float(value)!r}, not exactly zero"
            )
    return tuple(float(v) for v in c)


def loads_plan(text: str, source: str = "<plan>") -> PlanFile:
    """Parses and validates plan text; raises :class:`PlanFileError` (exit 2) when damaged."""
    return parse_and_validate(text, source, "a plan file", _validate)


def parse_and_validate(text: str, source: str, what: str, validate):
    """``validate(json of text)``, every failure a PlanFileError naming ``source`` (the
    plan file's and the library plan's readers)."""
    try:
        doc = json.loads(text, parse_constant=lambda s: float("nan"))
    except RecursionError:
        raise PlanFileError(f"{source}: nested too deeply to be {what}") from None
    except json.JSONDecodeError as exc:
        raise PlanFileError(
            f"{source}:{exc.lineno}:{exc.colno}: not valid JSON: {exc.msg}"
        ) from None
    try:
        return validate(doc)
    except (PlanFileError, InputError) as exc:
        raise PlanFileError(f"{source}: {exc}") from None
    except (TypeError, ValueError, OverflowError, KeyError, AttributeError) as exc:
        raise PlanFileError(f"{source}: malformed field ({type(exc).__name__}: {exc})") from None


def _validate(doc) -> PlanFile:
    if not isinstance(doc, dict):
        raise PlanFileError("expected a JSON object")
    tag = doc.get("format")
    if tag != FORMAT:
        raise PlanFileError(f"format is {tag!r}, expected {FORMAT!r}")
    name = _get(doc, "name")
    if not isinstance(name, str) or not name:
        raise PlanFileError("name: expected a non-empty string")
    robot = Robot(
        *(_number(doc, f"model.{k}") for k in ("body_inertia", "leg_mass", "upper_leg_length"))
    )
    duration = _number(doc, "duration")
    if duration <= 0.0:
        raise PlanFileError(f"duration: must be > 0, got {duration}")
    smooth = _get(doc, "smooth_ends")
    if not isinstance(smooth, bool):
        raise PlanFileError("smooth_ends: expected true or false")
    lim = doc.get("limits") or {}
    if not isinstance(lim, dict):
        raise PlanFileError("limits: expected an object")
    rates = [None if lim.get(k) is None else _number(lim, k) for k in ("psi_rate", "l_rate")]
    span = lim.get("l_range")
    if span is not None:
        if not isinstance(span, list) or len(span) != 2:
            raise PlanFileError(f"limits.l_range: expected [low, high] or null, got {span!r}")
        span = tuple(_finite(v, f"limits.l_range[{i}]") for i, v in enumerate(span))
    limits = Limits(*rates, span)
    psi_poly, l_poly = _poly(doc, "psi", smooth), _poly(doc, "l", smooth)
    start, goal = _state(doc, "start"), _state(doc, "goal")
    checksum = doc.get("checksum")
    if checksum != content_checksum(doc):
        raise PlanFileError("checksum does not match the content: the file was edited or damaged")
    return PlanFile(
        name=name,
        robot=robot,
        duration=duration,
        start=start,
        goal=goal,
        limits=limits,
        psi_poly=psi_poly,
        l_poly=l_poly,
        smooth_ends=smooth,
        method=str(_get(doc, "planner.method")),
        energy=_number(doc, "result.energy"),
        final=_state(doc, "result.final"),
        terminal_error=_number(doc, "result.terminal_error"),
        checksum=checksum,
        document=doc,
    )


def read_plan(path: str | Path) -> PlanFile:
    """Reads and validates a plan file."""
    return loads_plan(read_text(path, "plan", MAX_PLAN), str(path))


def read_text(path: str | Path, what: str, limit: int) -> str:
    """A plan's or library plan's text: a regular UTF-8 file of at most ``limit`` bytes,
    or a PlanFileError (exit 2) naming it."""
    try:
        return read_input(path, what, limit).decode("utf-8")
    except InputError as exc:
        raise PlanFileError(str(exc)) from None
    except UnicodeDecodeError:
        raise PlanFileError(f"{path}: cannot read {what}: not UTF-8 text") from None
