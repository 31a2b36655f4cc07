"""``fieldloop drill timing``: the timing drill's command (fieldloop/timing_drill.py holds the
drill; this parses, calls and prints)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from fieldloop.shipped import find_file

from runtime.realtime import RealtimeSettings
from fieldloop.timing_drill import (
    DEFAULT_COEFFS, DrillConfig, QUICK_CYCLES, plot_lateness, run_drill,
)


@click.group()
def drill() -> None:
    """Drills of the runtime on this machine (timing)."""


@drill.command("timing")
@click.option("--coeffs", "coeffs_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help=f"Coefficient file [default: {DEFAULT_COEFFS}].")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=0, min_open=True, max=10000), default=100.0,
              show_default=True, help="Cycles per wall second (one controller period Ts maps to 1/rate s).")
@click.option("--seconds", type=click.FloatRange(min=0, min_open=True, max=3600), default=30.0, show_default=True,
              help="Wall seconds to run (cycles = rate x seconds).")
@click.option("--spin", "spin_s", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Final busy-wait before each deadline, s (e.g. 0.0002).")
@click.option("--fifo", "fifo_priority", type=click.IntRange(1, 99), default=None,
              help="Run the runtime thread under SCHED_FIFO at this priority (refusal is reported).")
@click.option("--pm-qos/--no-pm-qos", default=False, show_default=True,
              help="Hold /dev/cpu_dma_latency at 0 us for the run (no deep idle states).")
@click.option("--affinity", "affinity_cpu", type=click.IntRange(min=0), default=None,
              help="Pin the runtime thread to this CPU.")
@click.option("--timer-slack", "timer_slack_ns", type=click.IntRange(min=1), default=None,
              help="Timer slack of the runtime thread, ns (default 50000; ignored under SCHED_FIFO).")
@click.option("--gc-in-loop", is_flag=True,
              help="Leave the garbage collector enabled inside the loop (default: collected before, "
                   "disabled during, as the runtime does in wall time).")
@click.option("--plant-process/--plant-thread", "plant_process", default=True, show_default=True,
              help="Run the plant in a child process over a unix datagram bus (the runtime's interpreter runs "
                   "nothing else), or on a thread of the runtime's process over python-can virtual (to compare).")
@click.option("--plant-step", "plant_step_s", type=click.FloatRange(min=0, min_open=True, max=60), default=None,
              help="The plant's RK4 step, plant s (12 steps per 6 s exchange at 0.5) [default: 0.5; 2 from "
                   "500 Hz up, so the plant's exchange fits the half period it is given].")
@click.option("--load", is_flag=True,
              help="Busy-loop subprocess pinned to the other CPU for the run (+2 s, then killed).")
@click.option("--overrun", "overrun_policy", type=click.Choice(["skip", "late"]), default="skip",
              show_default=True, help="What a cycle that misses the next deadline does.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("drill-out"),
              show_default=True, help="Directory for drill.json, lateness.png and cycles.csv.")
@click.option("--json", "as_json", is_flag=True, help="Print the JSON report instead of the table.")
@click.option("--quick", is_flag=True, help=f"{QUICK_CYCLES} cycles whatever --seconds says (CI).")
@click.option("--bench", "bench_file", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
              help="Run the bench file's processes (CAN server, plant, runtime) instead, at --rate for --seconds, "
                   "and report the runtime process's lateness (the real-time options apply to the in-process drill).")
def timing(coeffs_path, rate_hz, seconds, spin_s, fifo_priority, pm_qos, affinity_cpu, timer_slack_ns,
           gc_in_loop, plant_process, plant_step_s, load, overrun_policy, out_dir, as_json, quick, bench_file) -> None:
    """Run the real runtime in wall time and report its cycle lateness.

    Lateness distribution (p50, p99, p99.9, max), overruns and what the overrun policy did,
    compute and I/O time per cycle, the real-time settings actually granted, a PNG histogram
    and a JSON report. Techniques: absolute deadlines (always), --spin, --pm-qos, --fifo,
    --affinity, --timer-slack, garbage-collector control (--gc-in-loop to switch it off).
    The plant runs in a process of its own (--plant-thread: on a thread of the runtime's).

    With `--bench bench.toml` the drill runs that bench's separate processes instead and reports
    the runtime process's own cycle records.
    """
    if bench_file is not None:
        cycles = QUICK_CYCLES if quick else max(1, int(round(rate_hz * seconds)))
        _bench_timing(bench_file, rate_hz, cycles, out_dir, as_json)
        return
    from protocol.coefficients import CoefficientError, load_coefficients
    from protocol.database import load_database

    db = load_database()
    path = coeffs_path or find_file(DEFAULT_COEFFS)
    try:
        coeffs = load_coefficients(path, db=db)
    except CoefficientError as exc:
        raise click.ClickException(f"{path}: {exc}") from exc
    if spin_s * rate_hz >= 1.0:
        raise click.BadParameter(f"a spin of {spin_s:g} s is a whole period at {rate_hz:g} Hz", param_hint="--spin")
    cycles = QUICK_CYCLES if quick else max(1, int(round(rate_hz * seconds)))
    settings = RealtimeSettings(
        pm_qos_us=0 if pm_qos else None, fifo_priority=fifo_priority,
        affinity=(affinity_cpu,) if affinity_cpu is not None else None, timer_slack_ns=timer_slack_ns,
    )
    config = DrillConfig(rate_hz=rate_hz, cycles=cycles, spin_s=spin_s, overrun_policy=overrun_policy,
                         gc_in_loop=gc_in_loop, load=load, plant_process=plant_process,
                         plant_step_s=plant_step_s, realtime=settings)
    result = run_drill(coeffs, db, config)
    report = result.report
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"report_json": str(out_dir / "drill.json"), "histogram_png": str(out_dir / "lateness.png"),
             "cycles_csv": str(out_dir / "cycles.csv")}
    report["files"] = files
    result.log.write_csv(files["cycles_csv"])
    plot_lateness(result.log, files["histogram_png"], _title(report))
    Path(files["report_json"]).write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    for line in report["realtime"]["refusals"]:
        click.echo(f"warning: not granted: {line}", err=True)
    for line in report["runtime"]["plant_errors"]:
        click.echo(f"warning: plant ({report['plant']['where']}) failed: {line}", err=True)
    if as_json:
        click.echo(json.dumps(report))
    else:
        _print_report(report)


def _bench_timing(bench_file: Path, rate_hz: float, cycles: int, out_dir: Path, as_json: bool) -> None:
    """The timing drill on a process bench: the runtime's lateness from its own cycles.csv."""
    import dataclasses
    import csv

    import numpy as np

    from fieldloop.bench_file import load_bench_file
    from fieldloop.process_bench import run_process_bench

    try:
        spec = load_bench_file(bench_file)
    except (OSError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    spec = dataclasses.replace(spec, rate_hz=rate_hz, minutes=(cycles - 1) * spec.Ts / 60.0)
    report = run_process_bench(spec, out_dir)
    with open(out_dir / "cycles.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise click.ClickException(f"the runtime wrote no cycles; see {out_dir}/runtime.log")
    columns = {name: np.array([float(r[key]) for r in rows]) * 1e6
               for name, key in (("lateness_us", "lateness_s"), ("compute_us", "compute_s"), ("io_us", "io_s"))}
    summary = {
        "bench": str(bench_file), "rate_hz": rate_hz, "cycles": len(rows), "overruns": report.get("overruns"),
        "skipped_deadlines": report.get("skipped_deadlines"), "cleanup": report["cleanup"],
        **{name: {q: float(np.percentile(v, p)) for q, p in (("p50", 50), ("p99", 99), ("p99_9", 99.9))}
           | {"max": float(v.max())} for name, v in columns.items()},
    }
    (out_dir / "drill.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    if as_json:
        click.echo(json.dumps(summary))
        return
    click.echo(f"timing drill on the process bench {bench_file} at {rate_hz:g} Hz: {len(rows)} cycles, "
               f"{summary['overruns']} overruns ({summary['skipped_deadlines']} deadlines skipped)")
    for name in ("lateness_us", "compute_us", "io_us"):
        d = summary[name]
        click.echo(f"  {name[:-3]:<9} p50 {d['p50']:8.0f} us  p99 {d['p99']:8.0f} us  p99.9 {d['p99_9']:8.0f} us  "
                   f"max {d['max']:8.0f} us")
    click.echo(f"  cleanup: {summary['cleanup']}; wrote {out_dir / 'drill.json'}")


def _settings_text(report: dict) -> str:
    rt = report["realtime"]
    parts = [f"spin {report['spin_us']:g} us"]
    for key in ("pm_qos", "scheduler", "affinity", "timer_slack"):
        o = rt[key]
        if o["requested"] is None:
            continue
        parts.append(f"{key} {o['value']}" + ("" if o["granted"] else " (REFUSED)"))
    parts.append("gc enabled in loop" if report["gc_in_loop"] else "gc disabled in loop")
    parts.append(f"plant in a {report['plant']['where']}")
    if report["load"]["enabled"]:
        parts.append(f"load on CPU {report['load']['cpu']}")
    return ", ".join(parts)


def _plant_text(plant: dict) -> str:
    where = (f"process pid {plant['pid']} (runtime pid {plant['runtime_pid']})" if plant["where"] == "process"
             else f"thread of the runtime's process (pid {plant['pid']})")
    return (f"{where}, {plant['interface']} bus {plant['channel']}, RK4 step {plant['step_s']:g} s: "
            f"{plant['exchanges']} exchanges, frames tx {plant['frames_tx']} rx {plant['frames_rx']}")


def _title(report: dict) -> str:
    return (f"fieldloop drill timing: {report['rate_hz']:g} Hz, {report['cycles']} cycles\n"
            f"{_settings_text(report)}")


def _print_report(report: dict) -> None:
    L, c, i, t = report["lateness_us"], report["compute_us"], report["io_us"], report["cycle_us"]
    op = report["overrun_policy"]
    click.echo(f"drill timing: {report['rate_hz']:g} Hz (period {report['period_us']:g} us), "
               f"{report['cycles']} of {report['cycles_planned']} cycles, wall {report['wall_time_s']:.2f} s")
    click.echo(f"settings: {_settings_text(report)}")
    for key, o in report["realtime"].items():
        if key != "refusals" and o["requested"] is not None:
            click.echo(f"  {key:<12} {'granted' if o['granted'] else 'NOT granted'}: {o['detail']}")
    if report["load"]["enabled"]:
        click.echo(f"  load         {report['load']['detail']}")
    click.echo(f"  plant        {_plant_text(report['plant'])}")
    click.echo("")
    click.echo(f"{'us':<10} {'p50':>9} {'p99':>9} {'p99.9':>9} {'max':>9}")
    click.echo(f"{'lateness':<10} {L['p50']:>9.1f} {L['p99']:>9.1f} {L['p99_9']:>9.1f} {L['max']:>9.1f}")
    for name, d in (("compute", c), ("io", i), ("cycle", t)):
        click.echo(f"{name:<10} {d['p50']:>9.1f} {d['p99']:>9.1f} {'':>9} {d['max']:>9.1f}")
    click.echo("")
    action = (f"ran {op['ran_late']} late at once, skipped ahead {op['skipped_after']} times"
              if op["policy"] == "late" else f"skipped ahead {op['skipped_after']} times")
    click.echo(f"overruns {op['overruns']} (policy {op['policy']}: {action}, "
               f"{op['skipped_deadlines']} deadlines skipped)")
    for row in report["overruns"]:
        click.echo(f"  cycle {row['k']}: ended {row['finished_us']:.0f} us after its deadline "
                   f"(late {row['lateness_us']:.0f}, compute {row['compute_us']:.0f}, io {row['io_us']:.0f}): "
                   f"{row.get('cause', '?')}")
    w = report["warm_up"]
    first = w["first_cycle_us"]
    click.echo(f"warm-up {w['executed']} of {w['cycles']} cycles apart (not in the figures above), "
               f"{w['overruns']} overruns; the first cycle (the start from feedback) "
               + (f"{first['compute']:.0f} us compute" if first["compute"] is not None else "none"))
    r = report["runtime"]
    click.echo(f"fallback cycles {r['fallback_cycles']}   integrity errors {r['integrity_errors']}   "
               f"frames tx {r['frames_tx']} rx {r['frames_rx']}")
    f = report["files"]
    click.echo(f"wrote {f['report_json']}, {f['histogram_png']} and {f['cycles_csv']}")


if __name__ == "__main__":  # python -m fieldloop_cli.drill timing ... (before it is registered)
    drill(prog_name="fieldloop drill")
