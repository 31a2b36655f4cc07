"""What every benchmark report starts with: the machine, the software, the command, the date."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import sys
import time

import numpy as np
import scipy

def machine() -> dict:
    """CPU model, core counts, software versions and OPENBLAS_CORETYPE (as set, or unset)."""
    model, physical = None, set()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            phys_id = None
            for line in fh:
                key, _, value = line.partition(":")
                key, value = key.strip(), value.strip()
                if key == "model name" and model is None:
                    model = value
                elif key == "physical id":
                    phys_id = value
                elif key == "core id":
                    physical.add((phys_id, value))
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "cpu": model or platform.processor() or "unknown",
        "logical_cpus": os.cpu_count(),
        "physical_cores": len(physical) or None,
        "usable_cpus": usable,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE"),
    }


def header_lines(title: str, command: str, extra_software: str = "") -> list[str]:
    """The lines every bench report starts with: what, how, when, where."""
    info = machine()
    cores = f"{info['physical_cores']} physical core(s), " if info["physical_cores"] else ""
    coretype = info["openblas_coretype"]
    software = f"Python {info['python']}, numpy {info['numpy']}, scipy {info['scipy']}"
    if extra_software:
        software += ", " + extra_software
    return [
        title,
        f"command: {command}",
        f"date: {_dt.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"machine: {info['cpu']}, {cores}{info['logical_cpus']} logical CPU(s) ({info['usable_cpus']} usable)",
        f"software: {software}",
        f"OPENBLAS_CORETYPE: {coretype if coretype is not None else '(unset)'}",
    ]


def warm_up(seconds: float) -> None:
    """Busy-wait so the first timed row does not pay for an idle vCPU's wake-up and clock ramp."""
    end = time.perf_counter() + seconds
    x = 0
    while time.perf_counter() < end:
        x += 1


def command_line(module: str, argv: list[str] | None) -> str:
    args = sys.argv[1:] if argv is None else list(argv)
    return " ".join([f"python -m {module}"] + args)


def timing_args(prog: str, description: str, unit: str, quick: tuple[int, int], full: tuple[int, int],
                argv=None):
    """``--quick``, ``--<unit> N`` (per timed pass) and ``--repeat R`` for a timing loop;
    ``quick``/``full`` are the (N, R) defaults of each mode."""
    import argparse

    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--quick", action="store_true", help=f"{quick[0]} {unit}, repeat {quick[1]} (CI)")
    parser.add_argument(f"--{unit}", type=int, help=f"{unit} per timed pass (default {full[0]})")
    parser.add_argument("--repeat", type=int, help=f"timed passes, best and median kept (default {full[1]})")
    args = parser.parse_args(argv)
    mode = quick if args.quick else full
    setattr(args, unit, getattr(args, unit) or mode[0])
    args.repeat = args.repeat or mode[1]
    if getattr(args, unit) < 1 or args.repeat < 1:
        parser.error(f"--{unit} and --repeat must be >= 1")
    return args
