"""Figures of a plan, as the paper's Figures 2 and 3 (needs the ``plot`` extra: matplotlib)."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hopper_fw.errors import InputError  # noqa: E402


def plot_plan(plan, fmt: str = "png", samples: int = 501) -> bytes:
    """Configuration q(t) with the goal marked (top) and the controls u(t) (bottom) of a
    single plan (a :class:`~hopper_fw.planner.planfile.PlanSet` of one); image bytes."""
    formats = plt.figure().canvas.get_supported_filetypes()
    plt.close("all")
    if fmt not in formats:
        raise InputError(
            f"cannot draw a .{fmt} file: the output's suffix names the format, one of"
            f" {', '.join(sorted(formats))}"
        )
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
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=100, metadata={"Software": None} if fmt == "png" else None)
    plt.close(fig)
    return buf.getvalue()
