"""A soak drill: hours of plant time on the boiler in virtual time, with random load steps,
faults, controller switches and deployments drawn from a seed.

The timeline is generated as a drill document and goes through the same schema and checks as
a drill file (fieldloop.drill_file), then runs as one drill. The soak passes when nothing
raised, every injected fault was detected as its kind on its loop within
:data:`DETECTION_CYCLES` of its start, and the Python heap grew by less than
:data:`HEAP_BYTES_PER_CYCLE` per cycle over the second half of the run (measured with
tracemalloc, so allocator noise does not count; the preallocated cycle log and the plant's
truth record grow by a few values a cycle, a leak by an object or more).

Only the faults the supervisor detects by construction are drawn: a failed transmitter
(OUT_OF_RANGE), a lost or frozen sensor frame (SENSOR_TIMEOUT, INTEGRITY), every frame corrupted
(INTEGRITY), an actuator stuck away from its command (ACTUATOR_MISMATCH). A frozen transmitter
or output is found by a heuristic that needs the loop to move (docs/supervisor.md), so it is
left to the shipped drills that arrange that.
"""

from __future__ import annotations

import tracemalloc
from dataclasses import dataclass

import numpy as np

from fieldloop.drill_file import parse_drill
from fieldloop.drills import DrillReport, report, run_drill
from fieldloop.hil import BusConfig
from fieldloop.shipped import shipped
from simplant.faults import FaultWindow

DETECTION_CYCLES = 10
HEAP_BYTES_PER_CYCLE = 256
SLOT_MIN = 20.0  # one action per slot of plant minutes; a fault gets the slot to itself
SENSORS = {"DrumLevel": "FeedwaterFlow", "HeaderPressure": "FiringRate", "SteamTemp": "SprayFlow"}
STUCK_AT = {"FeedwaterFlow": 40.0, "FiringRate": 0.6, "SprayFlow": 4.0}  # well off any operating point
LOAD_RANGE_KPPH = (400.0, 500.0)  # the header load the steps keep to (the boiler runs at 439 kpph)


@dataclass(frozen=True)
class FaultCheck:
    kind: str
    target: str | None
    start_min: float
    expected: str  # the Fault name the supervisor must raise
    loop: str | None  # where (None: any loop)
    detected_after_cycles: int | None  # None: not within the bound

    @property
    def passed(self) -> bool:
        return self.detected_after_cycles is not None


@dataclass(frozen=True)
class SoakReport:
    seed: int
    plant_hours: float
    cycles: int
    actions: dict[str, int]  # count by kind
    faults: tuple[FaultCheck, ...]
    heap_growth_bytes_per_cycle: float  # second half of the run
    drill: DrillReport

    @property
    def passed(self) -> bool:
        return (all(f.passed for f in self.faults) and self.heap_growth_bytes_per_cycle < HEAP_BYTES_PER_CYCLE
                and self.drill.passed)


def soak_document(plant_hours: float, seed: int) -> dict:
    """The soak's drill document: one random action per :data:`SLOT_MIN` slot."""
    rng = np.random.default_rng(seed)
    load, events = 439.0, []
    slots = int(plant_hours * 60.0 // SLOT_MIN)
    for s in range(1, slots):
        at = s * SLOT_MIN + float(rng.uniform(0.0, 2.0))
        action = rng.choice(["load", "fault", "switch", "deploy"], p=[0.4, 0.35, 0.15, 0.1])
        if action == "load":
            step = float(rng.choice([-1.0, 1.0]) * rng.uniform(10.0, 30.0))
            step = -step if not LOAD_RANGE_KPPH[0] <= load + step <= LOAD_RANGE_KPPH[1] else step
            load += step
            events.append({"at_min": at, "load_step_kpph": round(step, 1)})
        elif action == "fault":
            events.append(_fault(rng, at))
        elif action == "switch":
            events.append({"at_min": at, "command": {"op": "select_controller",
                                                     "name": str(rng.choice(["pi", "high"]))}})
        else:
            events.append({"at_min": at, "deploy": str(shipped("examples/boiler_pi.json")), "name": "pi"})
    return {
        "name": f"soak: {plant_hours:g} plant hours, seed {seed}", "minutes": plant_hours * 60.0, "seed": seed,
        "controllers": {"pi": str(shipped("examples/boiler_pi.json")),
                        "high": str(shipped("examples/boiler_pi_high_load.json")), "active": ["pi"]},
        "events": events,
        # The drum must stay inside its trip band whatever happens (the boiler's own bound).
        "expect": {"max_deviation": {"DrumLevel": 0.5}},
    }


def _fault(rng: np.random.Generator, at: float) -> dict:
    kind = str(rng.choice(["sensor_fail", "frame_loss", "frame_frozen", "corrupt", "actuator_stuck"]))
    event = {"at_min": at, "fault": kind, "until_min": at + float(rng.uniform(2.0, 6.0))}
    if kind == "sensor_fail":
        event["target"] = str(rng.choice(list(SENSORS)))
    elif kind == "actuator_stuck":
        event["target"] = str(rng.choice(list(STUCK_AT)))
        event["position"] = STUCK_AT[event["target"]]
    elif kind == "corrupt":
        event["rate"] = 1.0
    return event


def expected_detection(window: FaultWindow) -> tuple[str, str | None]:
    """The Fault name and loop (None: any) the supervisor raises for ``window``."""
    if window.kind == "sensor_fail":
        return "OUT_OF_RANGE", SENSORS[window.target]
    if window.kind == "actuator_stuck":
        return "ACTUATOR_MISMATCH", window.target
    return ("SENSOR_TIMEOUT" if window.kind == "frame_loss" else "INTEGRITY"), None


def run_soak(plant_hours: float, seed: int, db, bus: BusConfig | None = None) -> SoakReport:
    """Generate, check and run the soak; measure the heap over its second half."""
    drill = parse_drill(soak_document(plant_hours, seed), source=f"soak seed {seed}")
    n_cycles = int(round(drill.minutes * 60.0 / next(iter(drill.coefficients.values())).Ts)) + 1
    samples: list[tuple[int, int]] = []

    def sample(k: int) -> None:
        if k in (n_cycles // 2, n_cycles - 1):
            samples.append((k, tracemalloc.get_traced_memory()[0]))

    tracemalloc.start()
    try:
        run = run_drill(drill, db, bus, on_cycle=sample)
    finally:
        tracemalloc.stop()
    (k0, m0), (k1, m1) = samples
    rep = report(run)
    faults = tuple(_check(w, run, rep) for w in drill.faults.windows)
    actions = {"load step": len(drill.load_steps), "fault": len(drill.faults.windows),
               "switch": sum(a.kind == "command" for a in drill.actions),
               "deployment": sum(a.kind == "deploy" for a in drill.actions)}
    return SoakReport(seed, plant_hours, rep.cycles, actions, faults, (m1 - m0) / max(k1 - k0, 1), rep)


def _check(window: FaultWindow, run, rep: DrillReport) -> FaultCheck:
    want, loop = expected_detection(window)
    k0 = int(np.ceil(window.start_s / rep.Ts - 1e-9))
    hit = next((e for e in run.supervisor.events if e.kind == "fault" and k0 <= e.cycle <= k0 + DETECTION_CYCLES
                and want in e.detail.split("+") and (loop is None or e.loop == loop)), None)
    return FaultCheck(window.kind, window.target, window.start_s / 60.0, want, loop,
                      None if hit is None else hit.cycle - k0)
