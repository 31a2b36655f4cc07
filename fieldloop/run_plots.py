"""The run plot of a HIL run or a drill: what a reviewer needs to read it without the author.

Left column: each measured input with its setpoint (only where a controller regulates it) in
the DBC's unit; right column: each actuator output with the limits of its controller; bottom:
the mode of every loop over time. Events (faults injected and detected, deployments,
controller switches, commands) are vertical lines on every panel, with a legend. PNG for files,
SVG text for the HTML report.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fieldloop.report_model import TimelineEvent
from runtime.modes import LoopMode

MODE_COLORS = {LoopMode.OFF: "#9e9e9e", LoopMode.MANUAL: "#1f77b4", LoopMode.AUTO: "#2ca02c",
               LoopMode.FALLBACK: "#d62728"}
# Event kinds by what a reviewer looks for; a kind not listed is not drawn (its mode change
# shows in the mode panel, its detail in the event table).
EVENT_STYLES = {
    "inject": ("fault injected", "#d62728", "-"),
    "fault": ("fault detected", "#ff7f0e", "--"),
    "deploy": ("deployment", "#9467bd", "-"),
    "switch": ("controller switch", "#9467bd", ":"),
    "rollback": ("rollback", "#8c564b", "-."),
    "rejected": ("deployment refused", "#8c564b", ":"),
    "command": ("operator command", "#17becf", "-."),
    "stall": ("stall (missed deadlines)", "#e377c2", "-"),
}


@dataclass(frozen=True)
class Trace:
    """One signal over time: ``t_s`` plant s; ``values`` in ``unit``; ``setpoint`` per sample
    (None: no controller regulates it); ``limits``: (low, high) of the output's controller."""

    name: str
    unit: str
    t_s: np.ndarray
    values: np.ndarray
    setpoint: np.ndarray | None = None
    limits: tuple[float, float] | None = None
    source: str = ""  # e.g. "plant truth", "as received"


@dataclass(frozen=True)
class RunPlot:
    title: str
    inputs: tuple[Trace, ...]
    outputs: tuple[Trace, ...]
    mode_t_s: np.ndarray  # cycle times, s
    modes: np.ndarray  # cycles x loops, LoopMode values
    loop_names: tuple[str, ...]
    events: tuple[TimelineEvent, ...] = ()


def axis_label(name: str, unit: str) -> str:
    """``"HeaderPressure, MPa"``; a dimensionless signal is labelled ``"..., 1"``."""
    return f"{name}, {unit or '1'}"


def render(plot: RunPlot, fmt: str = "png", dpi: int = 100) -> bytes:
    """The figure as ``fmt`` ("png" or "svg") bytes."""
    import matplotlib.pyplot as plt

    fig = figure(plot)
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt, dpi=dpi)
    plt.close(fig)
    return buffer.getvalue()


def figure(plot: RunPlot):
    """The matplotlib Figure of ``plot`` (the caller closes it)."""
    import matplotlib  # here, not at import: plotting is optional and matplotlib is slow to load

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = max(len(plot.inputs), len(plot.outputs), 1)
    fig = plt.figure(figsize=(12, 2.3 * rows + 1.8), layout="constrained")
    grid = fig.add_gridspec(rows + 1, 2, height_ratios=[1.0] * rows + [0.35 + 0.12 * len(plot.loop_names)])
    axes = []
    for column, traces in ((0, plot.inputs), (1, plot.outputs)):
        for r, trace in enumerate(traces):
            ax = fig.add_subplot(grid[r, column], sharex=axes[0] if axes else None)
            _draw_trace(ax, trace, output=column == 1)
            ax.set_xlabel("plant time, min", fontsize=8)
            axes.append(ax)
    mode_ax = fig.add_subplot(grid[rows, :], sharex=axes[0] if axes else None)
    _draw_modes(mode_ax, plot)
    mode_ax.set_xlabel("plant time, min")
    axes.append(mode_ax)
    handles = _draw_events(axes, plot.events)
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 6), fontsize=8,
                   title="events", title_fontsize=8)
    fig.suptitle(plot.title, fontsize=11)
    return fig


def save(plot: RunPlot, path: str | Path) -> None:
    """Write the plot as PNG (or SVG if ``path`` ends in .svg)."""
    path = Path(path)
    path.write_bytes(render(plot, "svg" if path.suffix == ".svg" else "png"))


def _draw_trace(ax, trace: Trace, output: bool) -> None:
    t = trace.t_s / 60.0
    label = f"{trace.name} ({trace.source})" if trace.source else trace.name
    if output:
        ax.step(t, trace.values, where="post", label=label, lw=1.0)
    else:
        ax.plot(t, trace.values, label=label, lw=1.0)
    if trace.setpoint is not None:
        ax.step(t, trace.setpoint, where="post", color="k", ls="--", lw=0.8, label="setpoint")
    if trace.limits is not None:
        for bound in trace.limits:
            ax.axhline(bound, color="#7f7f7f", ls=":", lw=0.9)
        ax.plot([], [], color="#7f7f7f", ls=":", lw=0.9, label=f"limits [{trace.limits[0]:.4g}, {trace.limits[1]:.4g}]")
    ax.set_ylabel(axis_label(trace.name, trace.unit), fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=7)


def _draw_modes(ax, plot: RunPlot) -> None:
    """One row per loop, coloured by mode over time."""
    t = plot.mode_t_s / 60.0
    end = t[-1] + (t[-1] - t[-2] if t.size > 1 else 1.0) if t.size else 1.0
    for row, name in enumerate(plot.loop_names):
        modes = plot.modes[:, row] if plot.modes.size else np.array([], dtype=int)
        for start, stop, mode in _runs(t, modes, end):
            ax.broken_barh([(start, stop - start)], (row - 0.4, 0.8), color=MODE_COLORS.get(LoopMode(mode), "#cccccc"))
    ax.set_yticks(range(len(plot.loop_names)), plot.loop_names, fontsize=8)
    ax.set_ylim(-0.6, len(plot.loop_names) - 0.4)
    ax.set_ylabel("loop mode", fontsize=9)
    from matplotlib.patches import Patch

    present = sorted({int(m) for m in np.unique(plot.modes)} if plot.modes.size else set())
    handles = [Patch(color=MODE_COLORS.get(LoopMode(m), "#cccccc"), label=LoopMode(m).name) for m in present]
    if handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, title="mode",
                  title_fontsize=7)


def _runs(t: np.ndarray, modes: np.ndarray, end: float):
    """(start, stop, mode) of each stretch of constant mode."""
    if t.size == 0:
        return
    change = np.flatnonzero(np.diff(modes)) + 1
    starts = np.concatenate(([0], change))
    stops = np.concatenate((change, [t.size]))
    for a, b in zip(starts, stops):
        yield float(t[a]), float(t[b]) if b < t.size else end, int(modes[a])


def _draw_events(axes: Sequence, events: Sequence[TimelineEvent]) -> list:
    from matplotlib.lines import Line2D

    seen: dict[str, Line2D] = {}
    for e in events:
        style = EVENT_STYLES.get(e.kind)
        if style is None:
            continue
        label, color, ls = style
        for ax in axes:
            ax.axvline(e.t_s / 60.0, color=color, ls=ls, lw=0.9, alpha=0.8)
        seen.setdefault(label, Line2D([], [], color=color, ls=ls, lw=1.2, label=label))
    return list(seen.values())
