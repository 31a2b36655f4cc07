"""Timer floor vs the fieldloop runtime at the same interval (the timing drill's target).

Run ``python -m bench.timer_floor [--rate 100] [--seconds 30] [--rounds 3] [--quick]
[--floor auto|cyclictest|c] [--rows NAME,...] [--json FILE]``.

1. **Timer floor**: how late this machine wakes a thread sleeping to an absolute deadline at
   the drill's interval, measured by ``cyclictest`` (Debian rt-tests: ``cyclictest -m -i <us>
   -l <N> -q -v -N`` with ``--policy=fifo -p 80`` or ``--policy=other -p 0``, and ``--laptop``
   to leave PM QoS alone; ``-v -N`` prints every sample in ns, so the percentiles are computed
   exactly like the drill's) or, when cyclictest is absent, a tiny C loop built here with gcc
   (``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` on absolute deadlines, mlockall, the
   same FIFO choice; PM QoS then held by this process through :func:`runtime.realtime.pm_qos`).
   Four floors: {SCHED_OTHER, SCHED_FIFO 80} x {PM QoS off, PM QoS 0 us}; the best one
   (FIFO + PM QoS, cyclictest's default tuning) is *the* floor.
2. **fieldloop**: ``python -m fieldloop_cli.drill timing --json`` (the real runtime: Executor,
   WallClock, Supervisor, CanIO; the boiler plant in a process of its own on the unix bus, one row
   on a thread of the runtime's process for comparison), one fresh process per
   row, each row one technique on top of "plain" (no spin, SCHED_OTHER, PM QoS off, gc enabled
   in the loop, default 50 us timer slack), then all together, all with the gc left enabled,
   and all with a CPU load on the other core.

Every row's cycles are split into ``--rounds`` runs, interleaved with the other rows' (the
order rotates each round), so a slow change in the machine's load hits every row alike; the
percentiles pool all samples, and the p99 of each round is shown to make the noise visible.
Each row: p50 / p99 / p99.9 / max lateness in us, the ratio of its p50 and p99 to the floor's
(FIFO + PM QoS) and its p99 to the *matched* floor (the floor under the same OS settings:
PM QoS and scheduler), and the share of the CPUs that *other* processes used meanwhile
(/proc/stat minus this benchmark's own processes: the "idle machine" check). A spin can beat
the floor (ratio < 1): it wakes early and polls.

Quick mode (CI): a few hundred cycles per row, and only rows that need no privileges when not
root; a refused setting (SCHED_FIFO without CAP_SYS_NICE, PM QoS without access to
/dev/cpu_dma_latency) is reported in the row's ``refused`` column, never a failure.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from fieldloop.timing_drill import cpu_times, machine_info, machine_load
from runtime.realtime import pm_qos

REPO = Path(__file__).resolve().parents[1]
FIFO_PRIORITY = 80
DEFAULT_SPIN_S = 0.0002

C_LOOP = r"""
#define _GNU_SOURCE
#include <errno.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

/* usage: floor INTERVAL_US LOOPS PRIO   (PRIO 0: SCHED_OTHER). One lateness (ns) per line. */
int main(int argc, char **argv) {
    if (argc != 4) { fprintf(stderr, "usage: %s INTERVAL_US LOOPS PRIO\n", argv[0]); return 2; }
    long interval_ns = atol(argv[1]) * 1000L, loops = atol(argv[2]);
    int prio = atoi(argv[3]);
    long *late = calloc((size_t)loops, sizeof(long));
    if (!late) return 3;
    if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) fprintf(stderr, "mlockall: %s\n", strerror(errno));
    if (prio > 0) {
        struct sched_param sp = { .sched_priority = prio };
        if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0)
            fprintf(stderr, "refused: SCHED_FIFO %d: %s\n", prio, strerror(errno));
        else
            fprintf(stderr, "granted: SCHED_FIFO %d\n", prio);
    }
    struct timespec next, now;
    clock_gettime(CLOCK_MONOTONIC, &next);
    for (long i = 0; i < loops; i++) {
        next.tv_nsec += interval_ns;
        while (next.tv_nsec >= 1000000000L) { next.tv_nsec -= 1000000000L; next.tv_sec++; }
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL) == EINTR) {}
        clock_gettime(CLOCK_MONOTONIC, &now);
        late[i] = (now.tv_sec - next.tv_sec) * 1000000000L + (now.tv_nsec - next.tv_nsec);
    }
    for (long i = 0; i < loops; i++) printf("%ld\n", late[i]);
    return 0;
}
"""



@dataclass(frozen=True)
class Chunk:
    """One measurement of one row: the lateness samples and what was in force."""

    late_us: np.ndarray
    tool: str
    settings: str
    pm_qos: bool  # granted
    fifo: bool  # granted
    refused: str = ""
    overruns: int = 0
    compute_p50: float | None = None
    io_p50: float | None = None
    machine: dict | None = None  # busy/own/load/other/steal % of all CPUs


@dataclass(frozen=True)
class Spec:
    name: str
    kind: str  # "floor" or "fieldloop"
    privileged: bool
    run: Callable[[int, Path], Chunk]


def _stats(late_us: np.ndarray) -> dict:
    return {"p50": float(np.percentile(late_us, 50)), "p99": float(np.percentile(late_us, 99)),
            "p99_9": float(np.percentile(late_us, 99.9)), "max": float(late_us.max())}


def _one_line(text: str) -> str:
    return " / ".join(line.strip() for line in text.splitlines() if line.strip())


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


# --- floors -------------------------------------------------------------------------------------


def build_c_loop(workdir: Path) -> Path:
    src, exe = workdir / "floor.c", workdir / "floor"
    src.write_text(C_LOOP, encoding="utf-8")
    subprocess.run(["gcc", "-O2", "-o", str(exe), str(src)], check=True, capture_output=True, text=True)
    return exe


_CT_SAMPLE = re.compile(r"^\s*\d+:\s*\d+:\s*(\d+)\s*$")


def run_cyclictest(interval_us: int, loops: int, fifo: bool, pmqos: bool) -> tuple[np.ndarray, str]:
    cmd = ["cyclictest", "-m", "-i", str(interval_us), "-l", str(loops), "-q", "-v", "-N"]
    # cyclictest's -p switches the policy to SCHED_FIFO whatever --policy says: no -p for OTHER.
    cmd += ["--policy=fifo", "-p", str(FIFO_PRIORITY)] if fifo else ["--policy=other"]
    if not pmqos:
        cmd.append("--laptop")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=loops * interval_us * 1e-6 * 2 + 30)
    samples = [int(m.group(1)) for line in proc.stdout.splitlines() if (m := _CT_SAMPLE.match(line))]
    refused = ""
    if proc.returncode != 0 or not samples:
        refused = (proc.stderr.strip() or proc.stdout.strip())[-200:] or f"exit {proc.returncode}"
    return np.array(samples, dtype=float) / 1000.0, refused


def run_c_loop(exe: Path, interval_us: int, loops: int, fifo: bool, pmqos: bool) -> tuple[np.ndarray, str]:
    with contextlib.ExitStack() as stack:
        refused = []
        if pmqos:
            outcome = stack.enter_context(pm_qos(0))
            if not outcome.granted:
                refused.append(f"pm_qos: {outcome.detail}")
        proc = subprocess.run([str(exe), str(interval_us), str(loops), str(FIFO_PRIORITY if fifo else 0)],
                              capture_output=True, text=True, timeout=loops * interval_us * 1e-6 * 2 + 30)
    refused += [line for line in proc.stderr.splitlines() if line.startswith("refused")]
    samples = [int(v) for v in proc.stdout.split()]
    return np.array(samples, dtype=float) / 1000.0, "; ".join(refused)


class Floors:
    """Builds the C loop at most once, in the benchmark's temporary directory."""

    def __init__(self, workdir: Path, interval_us: int):
        self.workdir, self.interval_us = workdir, interval_us
        self._exe: Path | None = None

    def exe(self) -> Path:
        if self._exe is None:
            self._exe = build_c_loop(self.workdir)
        return self._exe

    def measure(self, tool: str, cycles: int, fifo: bool, pmqos: bool) -> Chunk:
        before, kids0 = cpu_times(), _children_cpu_s()
        refused = ""
        late = np.array([])
        if tool == "cyclictest":
            late, refused = run_cyclictest(self.interval_us, cycles, fifo, pmqos)
            if late.size == 0 and shutil.which("gcc"):
                # cyclictest refuses to run at all without the capabilities it wants; the C
                # loop runs and reports what it was refused.
                tool, refused = "c", f"cyclictest failed ({_one_line(refused)}), C loop instead"
        if tool == "c":
            late, c_refused = run_c_loop(self.exe(), self.interval_us, cycles, fifo, pmqos)
            refused = "; ".join(x for x in (refused, c_refused) if x)
        after, kids1 = cpu_times(), _children_cpu_s()
        fifo_got = fifo and "refused: SCHED_FIFO" not in refused and late.size > 0
        pm_got = pmqos and "pm_qos:" not in refused and late.size > 0
        settings = f"{'SCHED_FIFO 80' if fifo_got else 'SCHED_OTHER'}, PM QoS {'0 us' if pm_got else 'off'}"
        return Chunk(late, tool, settings, pm_got, fifo_got, refused=_one_line(refused) or ("" if late.size else "no samples"),
                     machine=machine_load(before, after, kids1 - kids0))


# --- fieldloop rows ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Technique:
    name: str
    args: tuple[str, ...]
    privileged: bool  # needs root / CAP_SYS_NICE / write access to /dev/cpu_dma_latency


def techniques(spin_s: float, affinity_cpu: int) -> list[Technique]:
    plain = ("--gc-in-loop",)
    spin = ("--spin", f"{spin_s:g}")
    fifo = ("--fifo", str(FIFO_PRIORITY))
    allset = spin + ("--pm-qos",) + fifo + ("--affinity", str(affinity_cpu))
    return [
        Technique("plain", plain, False),
        Technique("+ final spin", plain + spin, False),
        Technique("+ PM QoS", plain + ("--pm-qos",), True),
        Technique("+ SCHED_FIFO", plain + fifo, True),
        Technique("+ gc disabled", (), False),
        Technique("+ affinity", plain + ("--affinity", str(affinity_cpu)), False),
        Technique("+ timer slack 1 ns", plain + ("--timer-slack", "1"), False),
        Technique("all", allset, True),
        Technique("all but spin", allset[2:], True),
        Technique("all but spin + plant thread", allset[2:] + ("--plant-thread",), True),
        Technique("all, gc enabled", allset + ("--gc-in-loop",), True),
        Technique("all + load", allset + ("--load",), True),
    ]


def run_drill(t: Technique, rate: float, cycles: int, outdir: Path) -> Chunk:
    cmd = [sys.executable, "-m", "fieldloop_cli.drill", "timing", "--rate", f"{rate:g}",
           "--seconds", f"{cycles / rate:.6f}", "--json", "--out", str(outdir), *t.args]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=cycles / rate * 2 + 120)
    if proc.returncode != 0:
        raise RuntimeError(f"drill row {t.name!r} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    with open(report["files"]["cycles_csv"], encoding="utf-8") as fh:
        column = fh.readline().strip().split(",").index("lateness_s")
        # The log starts with the drill's warm-up cycles, which its figures leave out: so does this.
        late = np.loadtxt(fh, delimiter=",", usecols=column, ndmin=1,
                          skiprows=report["warm_up"]["executed"]) * 1e6
    rt = report["realtime"]
    return Chunk(
        late, "drill", _row_settings(report), rt["pm_qos"]["granted"], rt["scheduler"]["granted"],
        refused=_one_line("; ".join(rt["refusals"])), overruns=report["overrun_policy"]["overruns"],
        compute_p50=report["compute_us"]["p50"], io_p50=report["io_us"]["p50"], machine=report["machine"],
    )


def _row_settings(report: dict) -> str:
    rt = report["realtime"]
    parts = []
    if report["spin_us"]:
        parts.append(f"spin {report['spin_us']:g} us")
    if rt["pm_qos"]["granted"]:
        parts.append("PM QoS 0")
    parts.append(rt["scheduler"]["value"].replace(" 0", "") if rt["scheduler"]["granted"] else "SCHED_OTHER")
    if rt["affinity"]["granted"]:
        parts.append(f"CPU {','.join(map(str, rt['affinity']['value']))}")
    if rt["timer_slack"]["requested"] is not None:
        parts.append(f"slack {rt['timer_slack']['value']} ns")
    parts.append("gc on" if report["gc_in_loop"] else "gc off")
    if report["load"]["enabled"]:
        parts.append(f"load CPU {report['load']['cpu']}")
    return ", ".join(parts)


# --- the benchmark -------------------------------------------------------------------------------


def specs(tool: str, floors: Floors, rate: float, spin_s: float, affinity_cpu: int, full: bool) -> list[Spec]:
    out = []
    for name, fifo, pmq in (("floor", True, True), ("floor, SCHED_OTHER + PM QoS", False, True),
                            ("floor, SCHED_FIFO, no PM QoS", True, False), ("floor, plain", False, False)):
        out.append(Spec(name, "floor", fifo or pmq,
                        lambda n, _d, fifo=fifo, pmq=pmq: floors.measure(tool, n, fifo, pmq)))
    if full and tool == "cyclictest" and shutil.which("gcc"):
        out.append(Spec("floor (C loop)", "floor", True, lambda n, _d: floors.measure("c", n, True, True)))
    for t in techniques(spin_s, affinity_cpu):
        out.append(Spec(t.name, "fieldloop", t.privileged, lambda n, d, t=t: run_drill(t, rate, n, d)))
    return out


def merge(name: str, kind: str, chunks: list[Chunk]) -> dict:
    """One table row from the chunks of all rounds: percentiles over all samples pooled."""
    got = [c for c in chunks if c.late_us.size]
    first = got[0] if got else chunks[0]
    late = np.concatenate([c.late_us for c in got]) if got else np.array([])
    stats = _stats(late) if late.size else {k: float("nan") for k in ("p50", "p99", "p99_9", "max")}
    def mean(key):
        vals = [c.machine[key] for c in chunks if c.machine and c.machine.get(key) is not None]
        return round(float(np.mean(vals)), 1) if vals else None
    return {
        "name": name, "kind": kind, "tool": first.tool, "settings": first.settings,
        "pm_qos": first.pm_qos, "fifo": first.fifo, "cycles": int(late.size),
        "p50_us": stats["p50"], "p99_us": stats["p99"], "p99_9_us": stats["p99_9"], "max_us": stats["max"],
        "p99_per_round_us": [round(float(np.percentile(c.late_us, 99)), 1) for c in got],
        "overruns": sum(c.overruns for c in chunks),
        "compute_p50_us": first.compute_p50, "io_p50_us": first.io_p50,
        "other_cpu_pct": mean("other_pct"), "max_other_cpu_pct": max(
            (c.machine["other_pct"] for c in chunks if c.machine and c.machine.get("other_pct") is not None), default=None),
        "steal_pct": mean("steal_pct"),
        "refused": "; ".join(sorted({c.refused for c in chunks if c.refused})),
    }


def _ratio(a: float, b: float) -> float | None:
    return a / b if b and b > 0 and np.isfinite(a) and np.isfinite(b) else None


def main(argv: list[str] | None = None, out=None) -> dict:
    out = out or sys.stdout
    ap = argparse.ArgumentParser(prog="python -m bench.timer_floor", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, default=100.0, help="cycles per second [100]")
    ap.add_argument("--seconds", type=float, default=30.0, help="per row, all rounds together [30]")
    ap.add_argument("--rounds", type=int, default=None,
                    help="split each row into this many interleaved runs, so a slow change of the "
                         "machine's load hits every row alike [3; quick: 1]")
    ap.add_argument("--quick", action="store_true", help="a few hundred cycles per row, one round (CI)")
    ap.add_argument("--cycles", type=int, default=None, help="per row; overrides --seconds")
    ap.add_argument("--floor", choices=["auto", "cyclictest", "c"], default="auto")
    ap.add_argument("--spin", type=float, default=DEFAULT_SPIN_S, help="final spin of the spin rows, s [0.0002]")
    ap.add_argument("--rows", default=None, help="comma-separated fieldloop row names to run (default: all)")
    ap.add_argument("--json", dest="json_path", default=None, help="also write the results here")
    ap.add_argument("--max-other", type=float, default=None,
                    help="re-run a row's round once when other processes used more than this %% of the "
                         "CPUs meanwhile (the idle-machine condition; at most --max-retries in all) [off]")
    ap.add_argument("--max-retries", type=int, default=8)
    args = ap.parse_args(argv)

    cycles = args.cycles or (300 if args.quick else int(round(args.rate * args.seconds)))
    rounds = max(1, args.rounds or (1 if args.quick else 3))
    per_round = max(1, cycles // rounds)
    interval_us = int(round(1e6 / args.rate))
    root = os.geteuid() == 0
    tool = args.floor
    if tool == "auto":
        tool = "cyclictest" if shutil.which("cyclictest") else "c"
    if tool == "cyclictest" and not shutil.which("cyclictest"):
        raise SystemExit("cyclictest not found (apt-get install rt-tests), or use --floor c")
    affinity_cpu = sorted(os.sched_getaffinity(0))[0]
    wanted = None if args.rows is None else {r.strip() for r in args.rows.split(",")}

    m = machine_info()
    started = _dt.datetime.now().astimezone()
    command = "python -m bench.timer_floor " + " ".join(argv if argv is not None else sys.argv[1:])
    print(f"timer floor vs fieldloop at {args.rate:g} Hz (interval {interval_us} us), {per_round * rounds} cycles "
          f"per row in {rounds} interleaved round(s)", file=out)
    print(f"date: {started:%Y-%m-%d %H:%M %Z}; machine: {m['cpu_model']}, {m['cpus']} logical CPUs, "
          f"kernel {m['kernel']}, Python {m['python']}; floor tool: {tool}; root: {root}; "
          f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}", file=out)

    with tempfile.TemporaryDirectory(prefix="timer-floor-") as tmp:
        tmpdir = Path(tmp)
        floors = Floors(tmpdir, interval_us)
        todo = [s for s in specs(tool, floors, args.rate, args.spin, affinity_cpu, not args.quick)
                if not (s.privileged and args.quick and not root)
                and (s.kind == "floor" or wanted is None or s.name in wanted)]
        chunks: dict[str, list[Chunk]] = {s.name: [] for s in todo}
        retried: dict[str, int] = {s.name: 0 for s in todo}
        retries_left = args.max_retries
        for r in range(rounds):
            # Rotate the order each round: no row always runs first or right after a heavy one.
            order = todo[r % len(todo):] + todo[: r % len(todo)] if todo else []
            for i, s in enumerate(order):
                chunk = s.run(per_round, tmpdir / f"r{r}-{i}")
                other = (chunk.machine or {}).get("other_pct")
                _round_line(out, r, rounds, s.name, chunk)
                if (args.max_other is not None and other is not None and other > args.max_other
                        and retries_left > 0):
                    retries_left -= 1
                    retried[s.name] += 1
                    print(f"    other processes above {args.max_other:g} %: measuring this round again", file=out)
                    chunk = s.run(per_round, tmpdir / f"r{r}-{i}-again")
                    _round_line(out, r, rounds, s.name, chunk)
                chunks[s.name].append(chunk)
        rows = [dict(merge(s.name, s.kind, chunks[s.name]), retried_rounds=retried[s.name]) for s in todo]

    result = _table(rows, out)
    result.update(date=started.isoformat(timespec="minutes"), machine=m, rate_hz=args.rate, rounds=rounds,
                  cycles_per_row=per_round * rounds, floor_tool=tool, root=root, command=command)
    if args.json_path:
        Path(args.json_path).write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    return result


def _round_line(out, r: int, rounds: int, name: str, chunk: Chunk) -> None:
    p99 = np.percentile(chunk.late_us, 99) if chunk.late_us.size else float("nan")
    other = (chunk.machine or {}).get("other_pct")
    print(f"  round {r + 1}/{rounds} {name}: p99 {p99:.1f} us, other processes {other} % of the CPUs"
          + (f" (refused: {chunk.refused})" if chunk.refused else ""), file=out, flush=True)


def _table(rows: list[dict], out) -> dict:
    floors: dict[tuple[bool, bool], dict] = {}  # (fifo, pm_qos) granted -> the floor under them
    for r in rows:
        if r["kind"] == "floor" and (r["fifo"], r["pm_qos"]) not in floors and r["cycles"] > 0:
            floors[(r["fifo"], r["pm_qos"])] = r
    best = floors.get((True, True)) or next(iter(floors.values()), None)
    for r in rows:
        matched = floors.get((r["fifo"], r["pm_qos"]))
        r["p50_ratio"] = _ratio(r["p50_us"], best["p50_us"]) if best else None
        r["p99_ratio"] = _ratio(r["p99_us"], best["p99_us"]) if best else None
        r["matched_floor"] = matched["name"] if matched else None
        r["p99_matched_ratio"] = _ratio(r["p99_us"], matched["p99_us"]) if matched else None
    print("", file=out)
    print(f"the floor: {best['name']} ({best['tool']}, {best['settings']}): p50 {best['p50_us']:.1f} us, "
          f"p99 {best['p99_us']:.1f} us" if best else "no floor measured", file=out)
    header = ("| row | tool | settings | cycles | p50 us | p99 us | p99.9 us | max us | p50 / floor p50 "
              "| p99 / floor p99 | p99 / matched floor p99 | p99 per round us | overruns | other CPU % | refused |")
    print(header, file=out)
    print("|---" * (header.count("|") - 1) + "|", file=out)
    f2 = lambda v: "n/a" if v is None else f"{v:.2f}"  # noqa: E731
    f1 = lambda v: "n/a" if v is None else f"{v:.1f}"  # noqa: E731
    for r in rows:
        print(f"| {r['name']} | {r['tool']} | {r['settings']} | {r['cycles']} | {r['p50_us']:.1f} | {r['p99_us']:.1f} | "
              f"{r['p99_9_us']:.1f} | {r['max_us']:.0f} | {f2(r['p50_ratio'])} | {f2(r['p99_ratio'])} | "
              f"{f2(r['p99_matched_ratio'])} | {' / '.join(f'{v:.0f}' for v in r['p99_per_round_us'])} | "
              f"{r['overruns'] if r['kind'] == 'fieldloop' else ''} | {f1(r['other_cpu_pct'])} | {r['refused']} |",
              file=out)
    for name in ("all", "all but spin"):
        target = next((r for r in rows if r["name"] == name), None)
        if target and target["p99_ratio"] is not None:
            verdict = "within" if target["p99_ratio"] <= 3.0 else "NOT within"
            print(f"target (p99 lateness within 3x of the timer floor): '{name}' is {target['p99_ratio']:.2f}x, "
                  f"{verdict}", file=out)
    again = {r["name"]: r["retried_rounds"] for r in rows if r.get("retried_rounds")}
    if again:
        print("rounds measured again (other processes busy): "
              + ", ".join(f"{k} x{v}" for k, v in again.items()), file=out)
    busy = [r["max_other_cpu_pct"] for r in rows if r["max_other_cpu_pct"] is not None]
    if busy and max(busy) > 5.0:
        print(f"warning: other processes used up to {max(busy):.0f} % of the CPUs during some runs: "
              "not an idle machine", file=out)
    print("noisy single-machine measurements (a VM guest: the host stalls it at random); compare within one run",
          file=out)
    return {"rows": rows, "floor": best["name"] if best else None}


if __name__ == "__main__":
    main()
