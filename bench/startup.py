"""Start-up: what `fieldloop --help` and `fieldloop hil --no-plot` cost in imports, against the
libraries they cannot do without, in the same run.

Run ``python -m bench.startup [--quick] [--runs N]``.

Each figure is the median over ``runs`` fresh interpreters of the wall time (``perf_counter``
inside the child) of importing, in order, what the command loads before it runs anything:

- ``--help``: ``fieldloop_cli.main`` (the command line: click and the lazy command table);
- ``hil --no-plot``: that, then the main job's modules (the boiler recipe, the HIL bench, its
  output and progress, the coefficient loader, the DBC, the runtime's Zenoh link);
- the baseline: numpy, python-can, cantools and click alone, the floor any fieldloop command
  that touches a bus starts from.

Printed: each median, the main job's ratio to the baseline and what fieldloop adds on top of
it. Target: `hil --no-plot` in well under 0.5 s of imports, `--help` in well under that.
Bytecode: this environment may set ``PYTHONDONTWRITEBYTECODE``, which compiles fieldloop's own
sources at every start; the children run with ``PYTHONPYCACHEPREFIX`` set to a scratch
directory (cached bytecode, as any install that may write it, or a wheel, runs), after one
untimed run that fills it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile

from bench.machine import command_line, header_lines

TARGET_S = 0.5
NOISE_NOTE = ("Figures are noisy single-machine measurements (a shared 2 vCPU guest): compare the ratios "
              "within one run, not seconds across runs.")
CASES = (
    ("baseline: numpy, python-can, cantools, click", ("numpy", "can", "cantools", "click")),
    ("fieldloop --help", ("fieldloop_cli.main",)),
    ("fieldloop hil --no-plot", ("fieldloop_cli.main", "fieldloop.boiler", "fieldloop.hil", "fieldloop_cli.hil_output",
                                 "fieldloop_cli.progress", "protocol.coefficients", "protocol.database",
                                 "runtime.zenoh_link")),
)
_CHILD = ("import importlib, time\nt = time.perf_counter()\nfor m in {modules!r}:\n    importlib.import_module(m)\n"
          "print(time.perf_counter() - t)")


def import_seconds(modules: tuple[str, ...], cache: str) -> float:
    """Wall seconds a fresh interpreter takes to import ``modules`` in order."""
    env = dict(os.environ, PYTHONPYCACHEPREFIX=cache)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    out = subprocess.run([sys.executable, "-c", _CHILD.format(modules=modules)], capture_output=True, text=True,
                         env=env, timeout=120, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def measure(runs: int) -> list[tuple[str, float]]:
    """Median seconds per case, the cases interleaved run by run (so drift hits each alike)."""
    with tempfile.TemporaryDirectory(prefix="fieldloop-pycache-") as cache:
        for _, modules in CASES:
            import_seconds(modules, cache)  # fills the bytecode cache
        times: dict[str, list[float]] = {label: [] for label, _ in CASES}
        for _ in range(runs):
            for label, modules in CASES:
                times[label].append(import_seconds(modules, cache))
    return [(label, statistics.median(times[label])) for label, _ in CASES]


def report(rows: list[tuple[str, float]], runs: int, command: str) -> list[str]:
    lines = header_lines("Start-up: the imports of the command line and the main job", command)
    lines += [NOISE_NOTE, "", f"| imports (median of {runs} fresh interpreters, cached bytecode) | s | / baseline |",
              "|---|---|---|"]
    base = rows[0][1]
    for label, seconds in rows:
        lines.append(f"| {label} | {seconds:.3f} | {seconds / base:.2f} |")
    by = dict(rows)
    hil, helps = by["fieldloop hil --no-plot"], by["fieldloop --help"]
    lines += ["", f"fieldloop's own share of hil --no-plot: {hil - base:.3f} s over the baseline",
              f"target: hil --no-plot in well under {TARGET_S:g} s of imports: {hil:.3f} s: "
              f"{'met' if hil < 0.8 * TARGET_S else 'not met'} (well under: below {0.8 * TARGET_S:g} s)",
              f"target: --help in well under {TARGET_S:g} s: {helps:.3f} s: "
              f"{'met' if helps < 0.8 * TARGET_S else 'not met'}"]
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.startup", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 runs (CI)")
    parser.add_argument("--runs", type=int, help="fresh interpreters per case (default 7)")
    args = parser.parse_args(argv)
    runs = args.runs or (2 if args.quick else 7)
    if runs < 1:
        parser.error("--runs must be >= 1")
    print("\n".join(report(measure(runs), runs, command_line("bench.startup", argv))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
