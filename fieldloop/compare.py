"""The main job for several coefficient files on the same scenario, side by side: figures per
loop (keyed by the DBC signal each file binds, so files that name their loops differently
still line up) and one overlay plot of every loop for all files."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from fieldloop.boiler import HilConfig, run_hil
from fieldloop.hil import BusConfig, HilReport, LoopFigures
from protocol.coefficients import CoefficientSet
from protocol.database import resolve_signal
from runtime.io_map import runtime_io
from runtime.record import CycleLog


@dataclass(frozen=True)
class ComparedRun:
    label: str  # the file name, or its path where two files share a name
    method: str
    report: HilReport
    log: CycleLog
    loops: dict[str, LoopFigures]  # by bound signal (Message.Signal)


def labels(paths: Sequence[Path]) -> list[str]:
    """File names, or paths relative to the files' common folder where names collide."""
    names = [p.name for p in paths]
    if len(set(names)) == len(names):
        return names
    resolved = [p.resolve() for p in paths]
    root = Path(os.path.commonpath(resolved)) if len(resolved) > 1 else resolved[0].parent
    return [str(p.relative_to(root)) if p != root else str(p) for p in resolved]


def compare(files: Sequence[tuple[Path, CoefficientSet]], db, config: HilConfig) -> list[ComparedRun]:
    """Run the boiler main job of ``config`` for each ``(path, coefficients)``."""
    runs = []
    for k, ((path, coeffs), label) in enumerate(zip(files, labels([p for p, _ in files]))):
        report, log = run_hil(coeffs, db, BusConfig("virtual", f"compare-{k}-{id(files)}"), config)
        loops = {b.signal: fig for b, fig in zip(coeffs.inputs, report.loops)}
        runs.append(ComparedRun(label, str(coeffs.metadata.get("method", "?")), report, log, loops))
    return runs


def loop_signals(runs: Sequence[ComparedRun]) -> list[str]:
    """Every bound signal, in the order of first appearance."""
    return list(dict.fromkeys(s for r in runs for s in r.loops))


def markdown(runs: Sequence[ComparedRun], db) -> str:
    """A Markdown table per loop (IAE, max |e|, final e in the signal's unit) and one of
    fallback cycles."""
    out = []
    for signal in loop_signals(runs):
        unit = resolve_signal(db, signal).unit or "1"
        out += [f"### {signal.split('.', 1)[1]} ({unit})", "", f"| file | method | IAE ({unit} s) | max abs e | final e |",
                "|---|---|---|---|---|"]
        for r in runs:
            fig = r.loops.get(signal)
            cells = "not bound | | " if fig is None else f"{fig.iae:.4g} | {fig.max_abs_error:.4g} | {fig.final_error:.3g}"
            out.append(f"| {r.label} | {r.method} | {cells} |")
        out.append("")
    out += ["### supervision", "", "| file | fallback cycles | integrity errors |", "|---|---|---|"]
    out += [f"| {r.label} | {r.report.fallback_cycles} | {r.report.integrity_errors} |" for r in runs]
    return "\n".join(out)


def overlay(runs: Sequence[ComparedRun], db, path: str | Path, title: str) -> None:
    """One panel per measured input and per output, every file's trace on it (PNG)."""
    import matplotlib  # here, not at import: the plot is optional and matplotlib is slow to load

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    io = runtime_io(db)
    regulated = set(loop_signals(runs))
    panels = [("y", i, s) for i, s in enumerate(io.inputs)] + [("u", j, s) for j, s in enumerate(io.outputs)]
    fig, axes = plt.subplots(len(panels), 1, figsize=(11, 2.2 * len(panels)), sharex=True, squeeze=False,
                             layout="constrained")
    for ax, (column, index, signal) in zip(axes[:, 0], panels):
        for r in runs:
            t = r.log.view("t") / 60.0
            (line,) = ax.plot(t, r.log.view(column)[:, index], lw=1.0, label=r.label)
            if column == "y" and signal in r.loops:
                ax.step(t, r.log.view("setpoint")[:, index], where="post", ls="--", lw=0.7, color=line.get_color())
        ax.set_ylabel(f"{signal.split('.', 1)[1]}, {resolve_signal(db, signal).unit or '1'}", fontsize=9)
        ax.grid(True, alpha=0.3)
        if column == "y" and signal in regulated:
            ax.plot([], [], "k--", lw=0.7, label="setpoint (as held)")
        ax.legend(loc="best", fontsize=7)
    axes[-1, 0].set_xlabel("plant time, min")
    fig.suptitle(title, fontsize=11)
    fig.savefig(path, dpi=100)
    plt.close(fig)
