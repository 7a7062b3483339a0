"""Figures of a plan, as the paper's Figures 2 and 3 (needs the ``plot`` extra: matplotlib)."""

from __future__ import annotations

import functools
import io
import itertools
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hopper_fw.errors import InputError  # noqa: E402


def plot_plan(plan, fmt: str = "png", samples: int = 501) -> bytes:
    """Configuration q(t) with the goal marked (top) and the controls u(t) (bottom) of a
    single plan (a :class:`~hopper_fw.planner.planfile.PlanSet` of one); image bytes."""
    _formats(fmt)
    if plan.is_library:
        raise InputError(
            f"{plan.name}: a library plan of {plan.count} maneuvers; plot a single plan"
        )
    entry = plan.entry
    duration = entry.maneuver.duration
    t = np.linspace(0.0, duration, samples)
    q, u = entry.trajectory.at_time(t)
    goal = entry.maneuver.goal.as_array()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    labels = (r"$\psi$ (rad)", r"$l$ (m)", r"$\theta$ (rad)")
    for i, (label, colour) in enumerate(zip(labels, ("C0", "C1", "C2"), strict=True)):
        ax1.plot(t, q[:, i], color=colour, label=label)
        ax1.plot([duration], [goal[i]], "o", color=colour, mfc="none", ms=9)
        ax1.axhline(goal[i], color=colour, lw=0.6, ls=":")
    ax1.set_ylabel("configuration")
    ax1.set_title(f"{plan.name}: motion of the configuration (goal: open circles)")
    ax1.legend(loc="best")
    ax1.grid(alpha=0.3)
    ax2.plot(t, u[:, 0], color="C0", label=r"$u_1 = \dot\psi$ (rad/s)")
    ax2.plot(t, u[:, 1], color="C1", label=r"$u_2 = \dot l$ (m/s)")
    ax2.axhline(0.0, color="k", lw=0.6)
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("control")
    ax2.set_title(f"controls (energy {entry.energy:.6g}, {plan.method})")
    ax2.legend(loc="best")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, fmt)


MAX_SLICES = 12
"""Slices drawn of a grid of more than two axes (one per value of the other axes)."""
KINDS = {"unreachable": ("X", "crimson"), "planner failed": ("s", "darkorange")}
"""Marker and colour per gap kind; a gap of a file without kinds gets UNKNOWN."""
UNKNOWN = ("P", "dimgrey")


@dataclass(frozen=True)
class LibraryInput:
    """What a library picture reads: the library ``plan`` (a PlanSet) and, from a build,
    the manifest's ``blend`` record (None for a plan file alone)."""

    plan: object
    blend: dict | None
    source: str


def load_input(path: str) -> LibraryInput:
    """A plan file, a build directory or its manifest: the plan (a build's own
    NAME.plan.json, which must be the one it was compiled from) and the build's blend
    record; InputError (one line) otherwise."""
    from pathlib import Path

    from hopper_fw.compiler.manifest import read_build
    from hopper_fw.errors import PlanFileError
    from hopper_fw.planner.planfile import read_plan

    p = Path(path)
    if not p.is_dir():
        try:
            return LibraryInput(read_plan(p), None, "plan file")
        except PlanFileError:
            if not _is_manifest(p):
                raise
            p = p.parent  # a manifest: its build directory
    man = read_build(p)
    beside = man.directory / f"{man.name}.plan.json"
    if not beside.is_file():
        raise InputError(f"{man.directory}: no {beside.name} beside the manifest to draw")
    plan = read_plan(beside)
    if plan.checksum != man.plan_checksum:
        raise InputError(f"{beside}: not the plan {man.name} was compiled from (checksum)")
    return LibraryInput(plan, man.blend if man.is_library else None, "build")


def _is_manifest(p) -> bool:
    """Whether ``p`` is a JSON document whose parsed ``format`` field is a build
    manifest's (read as any input is: a regular file of bounded size)."""
    from hopper_fw.compiler.manifest import FORMAT, LIBRARY_FORMAT, MAX_LIBRARY_MANIFEST
    from hopper_fw.fileio import json_format, parse_json, read_input

    try:
        text = read_input(p, "manifest", MAX_LIBRARY_MANIFEST).decode("utf-8")
        doc = parse_json(text, str(p), InputError, "manifest")
    except (InputError, UnicodeDecodeError):
        return False
    return json_format(doc) in (FORMAT, LIBRARY_FORMAT)


def check_format(fmt: str) -> None:
    """InputError unless matplotlib can draw a ``fmt`` file."""
    _formats(fmt)


def _formats(fmt: str) -> None:
    formats = plt.figure().canvas.get_supported_filetypes()
    plt.close("all")
    if fmt not in formats:
        raise InputError(
            f"cannot draw a .{fmt} file: the output's suffix names the format, one of"
            f" {', '.join(sorted(formats))}"
        )


def plot_input(data: LibraryInput, fmt: str = "png") -> bytes:
    """The picture of a plan (:func:`plot_plan`) or of a library
    (:func:`library_figure`), image bytes in ``fmt``."""
    if not data.plan.is_library:
        return plot_plan(data.plan, fmt)
    _formats(fmt)
    fig = library_figure(data)
    return _save(fig, fmt)


def _save(fig, fmt: str) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=100, metadata={"Software": None} if fmt == "png" else None)
    plt.close(fig)
    return buf.getvalue()


def _shown(key: str, values: np.ndarray) -> tuple[str, np.ndarray]:
    """An axis' label and values as drawn: angles in degrees, the rest SI."""
    from hopper_fw.library import ANGLE_KEYS

    if key in ANGLE_KEYS:
        return f"{key} (deg)", np.degrees(values)
    return f"{key} ({'s' if key == 'duration' else 'm'})", values


def _edges(v: np.ndarray) -> np.ndarray:
    """Cell edges (n + 1,) around n grid values: halfway between them, half a step out."""
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def library_figure(data: LibraryInput):
    """A library's grid, one row per slice (a value of every axis past the first two):
    energy with the gaps marked by kind and labelled with the limits binding there, the
    grid points' terminal errors, and (from a build) the blend's largest theta error per
    cell; a matplotlib Figure."""
    plan = data.plan
    spec = plan.grid
    shape = spec.shape if len(spec.shape) > 1 else (1, *spec.shape)
    axes = spec.axes if len(spec.axes) > 1 else (None, *spec.axes)
    energy = np.full(plan.count, np.nan)
    terminal = np.full(plan.count, np.nan)
    for e in plan.planned:
        energy[e.index], terminal[e.index] = e.energy, e.terminal_error
    energy, terminal = energy.reshape(shape), terminal.reshape(shape)
    cells = _cell_errors(data, shape, axes)
    rest = list(itertools.product(*[range(n) for n in shape[2:]]))
    shown = rest[:: max(1, -(-len(rest) // MAX_SLICES))]
    fig, grid = plt.subplots(len(shown), 3, figsize=(16, 4.2 * len(shown) + 0.8), squeeze=False)
    gaps = {g.index: g for g in plan.gaps}
    for row, where in zip(grid, shown, strict=True):
        label = ", ".join(_at(a, i) for a, i in zip(axes[2:], where, strict=True))
        sl = (slice(None), slice(None), *where)
        titled = functools.partial(_titled, label=label)
        _point_heat(row[0], axes, energy[sl], titled("energy (integral |u|^2 dt)"), "viridis")
        _mark_gaps(row[0], axes, shape, where, gaps)
        _point_heat(
            row[1], axes, np.log10(terminal[sl]), titled("log10 terminal error max |q(T) - qf|"),
            "magma",
        )  # fmt: skip
        _blend_panel(row[2], axes, data, cells, where, titled)
    fig.suptitle(_summary(data, len(shown), len(rest)))
    fig.tight_layout()
    return fig


def _at(axis, i: int) -> str:
    """Value ``i`` of a grid axis as drawn, e.g. 'start.theta (deg) = 0.573'."""
    name, values = _shown(axis.key, axis.values())
    return f"{name} = {values[i]:.4g}"


def _titled(title: str, label: str) -> str:
    return f"{title}\n{label}" if label else title


def _summary(data: LibraryInput, shown: int, slices: int) -> str:
    plan = data.plan
    kinds = {}
    for g in plan.gaps:
        kinds[g.kind or "gap of unknown kind"] = kinds.get(g.kind or "gap of unknown kind", 0) + 1
    gaps = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items())) or "no gaps"
    text = f"{plan.name}: {len(plan.planned)} of {plan.count} grid points planned, {gaps}"
    blend = data.blend or {}
    if blend.get("theta_bound") is not None:
        text += f"; blend theta bound {blend['theta_bound']:.2e} rad"
    if slices > shown:
        text += f" (every {-(-slices // MAX_SLICES)}th of {slices} slices shown)"
    return text


def _xy(axes) -> tuple[tuple[str, np.ndarray], tuple[str, np.ndarray]]:
    """The slice's (label, values) across (the second grid axis) and up (the first; one
    row at 0 for a grid of one axis)."""
    x = _shown(axes[1].key, axes[1].values())
    y = _shown(axes[0].key, axes[0].values()) if axes[0] is not None else ("", np.zeros(1))
    return x, y


def _heat(ax, edges, labels, values: np.ndarray, title: str, cmap: str, unit: str = "") -> None:
    """A heatmap between ``edges`` (x, y), NaN blank (grey), with its colour bar."""
    colours = plt.get_cmap(cmap).with_extremes(bad="lightgrey")
    masked = np.ma.masked_invalid(values)
    mesh = ax.pcolormesh(*edges, masked, cmap=colours, shading="flat")
    if masked.count():
        ax.figure.colorbar(mesh, ax=ax, label=unit)
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_title(title, fontsize=10)


def _point_heat(ax, axes, values: np.ndarray, title: str, cmap: str) -> None:
    """A heatmap of one slice's grid points (rows: the first axis, columns: the second)."""
    x, y = _xy(axes)
    _heat(ax, (_edges(x[1]), _edges(y[1])), (x[0], y[0]), values, title, cmap)


BINDING_COLOURS = ("crimson", "royalblue", "darkviolet", "teal", "saddlebrown", "deeppink",
                   "olive", "black")  # fmt: skip
"""Colours of the unreachable gaps' binding sets, in order of first appearance in the
library (one colour per set in every slice)."""


def _binding(gap) -> tuple[str, ...]:
    """A gap's binding limits as a set, in report order (psi_rate, l_rate, l_max, l_min):
    the record lists them by multiplier, largest first."""
    from hopper_fw.planner.result import LIMIT_NAMES

    names = tuple(gap.binding or ())
    return tuple(sorted(names, key=lambda n: (LIMIT_NAMES.index(n) if n in LIMIT_NAMES else 9, n)))


def _mark_gaps(ax, axes, shape, where, gaps: dict) -> None:
    """Each gap of the slice: a marker by kind, unreachable ones coloured by the set of
    limits binding there, named in the legend (a label per point would not fit)."""
    (_, x), (_, y) = _xy(axes)
    sets = list(dict.fromkeys(_binding(g) for _, g in sorted(gaps.items())))
    seen = set()
    for index, g in sorted(gaps.items()):
        pos = np.unravel_index(index, shape)
        if tuple(pos[2:]) != tuple(where):
            continue
        marker, colour = KINDS.get(g.kind, UNKNOWN)
        label = g.kind or "gap (kind not recorded)"
        if g.kind == "unreachable":
            binding = _binding(g)
            colour = BINDING_COLOURS[sets.index(binding) % len(BINDING_COLOURS)]
            label += f": {'+'.join(binding) or 'no limit binding'}"
        ax.plot(x[pos[1]], y[pos[0]], marker, color=colour, ms=8, mec="white",
                label=None if label in seen else label)  # fmt: skip
        seen.add(label)
    if seen:
        ax.legend(loc="upper left", bbox_to_anchor=(1.25, 1.0), fontsize=7,
                  title="gaps (kind: binding limits)", title_fontsize=7)  # fmt: skip


def _cell_errors(data: LibraryInput, shape, axes) -> np.ndarray | None:
    """The build's largest sampled theta error per cell, (n0 - 1, n1 - 1, ...) (along a
    duration axis n: one per value, the blend stays in one duration; 1 for the drawn
    row of a grid of one axis, ``axes[0]`` None) with NaN for a cell with a gap at a
    corner; None without (a plan file, no blend)."""
    from hopper_fw.compiler.blend import cell_shape

    blend = data.blend
    if not blend or blend.get("cell_errors") is None:
        return None
    values = [np.nan if v is None else v for v in blend["cell_errors"]]
    cells = cell_shape([a for a in axes if a is not None])
    return np.array(values, dtype=float).reshape(cells if axes[0] is not None else (1, *cells))


def _blend_panel(ax, axes, data: LibraryInput, cells, where, titled) -> None:
    """The blend's theta error per cell of the slice (the larger of the cells on either
    side of the slice's values; along a duration axis the slice's own), or why there is
    none.  Cells span grid points; along a duration axis each is centred on its value."""
    from hopper_fw.compiler.blend import DURATION

    if cells is None:
        why = (
            "blend theta error per cell: from a build only\n(hopper-fw plot BUILD_DIR);"
            " this is a plan file"
            if data.blend is None
            else "no blend in this build\n(tables, or int64 coefficients)"
        )
        ax.text(0.5, 0.5, why, ha="center", va="center", transform=ax.transAxes)
        ax.set_title("blend theta error per cell", fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
        return
    block = cells
    for a, j in zip(axes[2:], where, strict=True):
        if a.key == DURATION:
            block = block.take(j, axis=2)
            continue
        n = block.shape[2] + 1
        pair = block.take([max(j - 1, 0), min(j, n - 2)], axis=2)
        block = np.fmax(pair[:, :, 0], pair[:, :, 1])
    x, y = _xy(axes)

    def spans(a, v):  # a cell's edges: grid points, or around each duration value
        if a is None:
            return np.array([-0.5, 0.5])
        return _edges(v) if a.key == DURATION else v

    edges = (spans(axes[1], x[1]), spans(axes[0], y[1]))
    title = titled("blend: largest |theta(T) - blended goal| per cell")
    _heat(ax, edges, (x[0], y[0]), block, title, "inferno", "rad")
    ax.set_xlim(_edges(x[1])[[0, -1]])
    ax.set_ylim(_edges(y[1])[[0, -1]])


def plot_log(report, fmt: str = "png") -> bytes:
    """The positions a bus log's drivers reported against the commanded path (psi, l),
    and the tracking error (bottom), of a :class:`~hopper_fw.canbus.logcheck.LogReport`;
    image bytes in ``fmt``."""
    _formats(fmt)
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    dt = report.dt
    units = {"psi": ("rad", 1.0, "mrad", 1e3), "l": ("m", 1.0, "mm", 1e3)}
    for ax, (name, colour) in zip(axes[:2], (("psi", "C0"), ("l", "C1")), strict=True):
        s = report.series.get(name)
        unit = units[name][0]
        if s is None:
            ax.text(0.5, 0.5, f"no position report of {name}", ha="center", transform=ax.transAxes)
            continue
        t = np.arange(-1, len(s.commanded) - 1) * dt + dt  # the end of each tick (s)
        ax.plot(t, s.commanded, color=colour, lw=1.2, label=f"{name} commanded")
        ax.plot((s.ticks + 1) * dt, s.reported, ".", color="k", ms=3, label=f"{name} reported")
        ax.set_ylabel(f"{name} ({unit})")
        ax.legend(loc="best")
        ax.grid(alpha=0.3)
    for name, colour in (("psi", "C0"), ("l", "C1")):
        s = report.series.get(name)
        if s is not None:
            _u, _one, small, scale = units[name]
            axes[2].plot((s.ticks + 1) * dt, s.error * scale, ".-", color=colour, ms=3, lw=0.8,
                         label=f"{name} reported - commanded ({small})")  # fmt: skip
    axes[2].axhline(0.0, color="k", lw=0.6)
    axes[2].set_xlabel("t since tick 0 (s)")
    axes[2].set_ylabel("tracking error")
    axes[2].legend(loc="best")
    axes[2].grid(alpha=0.3)
    verdict = "all checks passed" if report.ok else "failed: " + ", ".join(report.failed)
    miss = report.figures.get("theta_miss")
    extra = f"; predicted theta(T) - goal {miss:+.3g} rad" if miss is not None else ""
    axes[0].set_title(f"{report.log} ({report.protocol}): {verdict}{extra}", fontsize=9)
    fig.tight_layout()
    return _save(fig, fmt)
