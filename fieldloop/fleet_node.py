"""The processes of a fleet: ``python -m fieldloop.fleet_node SPEC.json`` (fieldloop.fleet_spec).

- **router**: a Zenoh session in router mode on the spec's endpoint (no zenohd binary needed);
  every other process is a client of it.
- **plant**: one :class:`~simplant.node.PlantNode` per boiler of the spec, each on its own
  :class:`~runtime.zenoh_bus.ZenohBus` (keys ``fieldloop/<fleet>-b<n>/...``).
- **runtime**: one :class:`~runtime.runtime.Runtime` per boiler it owns, and a liveliness token
  ``fieldloop/<fleet>-r<r>/runtime/alive`` that the plants watch.

**Why a router.** Every node is a client of one router process (a zenoh-python session in
router mode): each process keeps one connection instead of one per counterpart, a process that
dies is noticed at the router (its liveliness token goes at once), and the layout is the one
that spans several hosts, a router per host (docs/scale.md).

Each process runs all its boilers on one thread: the buses share one condition, so the thread
sleeps until some boiler has news and then serves whichever may go (a thread per boiler spent
more CPU handing the GIL around than integrating the plants: 150 s of CPU for the hour-long
100-boiler run, 40 of them in the kernel).

**Lock-stepped, in plant time.** Each plant is the master of its boiler's timeline: it sends
its frames at ``t_k``, waits for the actuator frame its runtime computes from them, then
integrates to ``t_k+1``; the runtime's cycle starts when the frames of ``t_k`` have arrived
(``input_wait_s``). That is the in-process main job's virtual-time sequence exactly, so a
boiler's figures do not depend on how loaded the host is or how the boilers share its cores,
which wall time on two shared cores could not promise for 300 loops. A plant stops waiting for
a runtime whose token is gone (its process died): that boiler then runs on without commands,
its watchdog trips after ``watchdog_s`` of plant time and its actuators go to their safe
values; the other boilers, lock-stepped with their own runtimes, do not notice.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from fieldloop.fleet_spec import NodeSpec, read_spec
from fieldloop.hil import loop_figures
from fieldloop.nodes import Rendezvous, StopFlag
from protocol import keys
from protocol.coefficients import load_coefficients
from protocol.database import load_database
from runtime.clock import VirtualClock
from runtime.executor import Executor
from runtime.modes import LoopMode
from runtime.runtime import Runtime
from runtime.zenoh_bus import ZenohBus
from runtime.zenoh_link import check_endpoint
from simplant.node import LoadStep, PlantNode, Scenario

ACTUATORS = 0x200  # BoilerActuators: the runtime's answer to a plant's exchange
_POLL_S = 0.05  # longest sleep of a waiting process: bounds how late it sees an answer timeout
_SETUP_S = 120.0  # wall time for every declaration to meet its counterpart


def router_config(endpoint: str) -> zenoh.Config:
    """The fleet's router, listening on ``endpoint`` (``tcp/127.0.0.1:PORT``)."""
    return _config("router", "listen", endpoint)


def client_config(endpoint: str) -> zenoh.Config:
    """A fleet node: a client of the router at ``endpoint``."""
    return _config("client", "connect", endpoint)


def _config(mode: str, side: str, endpoint: str) -> zenoh.Config:
    """Scouting off, one explicit endpoint: the fleet's nodes find each other only through it;
    what a node puts is stamped. A malformed endpoint is refused here (Zenoh would accept it and
    never connect)."""
    check_endpoint(endpoint, listen=side == "listen")
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5(f"{side}/endpoints", json.dumps([endpoint]))
    config.insert_json5("timestamping/enabled", "true")  # as runtime.zenoh_link.peer_config
    return config


def _runtime_token(spec: NodeSpec, runtime: int) -> str:
    """``fieldloop/<fleet>-r<r>/runtime/alive``: the key a single bench's runtime token has,
    which the access control's runtime role may already declare."""
    return keys.alive_key(f"{spec.fleet}-r{runtime}", keys.RUNTIME_NODE)


def _rendezvous(spec: NodeSpec) -> int:
    return Rendezvous(Path(spec.ready), Path(spec.epoch), timeout_s=_SETUP_S).epoch_ns()


def _wait_matched(buses: list[ZenohBus], ready=lambda: True) -> None:
    deadline = time.monotonic() + _SETUP_S
    while not (all(b.matched() for b in buses) and ready()):
        if time.monotonic() > deadline:
            raise TimeoutError(f"the fleet's counterparts did not appear within {_SETUP_S} s")
        time.sleep(0.02)


# --- router ---------------------------------------------------------------------------------

def run_router(spec: NodeSpec, stop: threading.Event) -> dict:
    with zenoh.open(router_config(spec.router)):
        _rendezvous(spec)
        stop.wait()
    return {"node": "router"}


# --- plant ----------------------------------------------------------------------------------

class _Tokens:
    """Which runtimes' liveliness tokens are present (Zenoh's threads update it and notify
    ``wakeup``, so a plant waiting for a runtime's answer learns of its death at once)."""

    def __init__(self, session: zenoh.Session, spec: NodeSpec, wakeup: threading.Condition):
        self._alive: set[str] = set()
        self._wakeup = wakeup
        self._wanted = {_runtime_token(spec, r) for _, r in spec.boilers}
        self._subscribers = [session.liveliness().declare_subscriber(token, self._on, history=True)
                             for token in sorted(self._wanted)]

    def _on(self, sample: zenoh.Sample) -> None:
        with self._wakeup:
            (self._alive.add if sample.kind == zenoh.SampleKind.PUT else self._alive.discard)(str(sample.key_expr))
            self._wakeup.notify_all()

    def alive(self, token: str) -> bool:
        with self._wakeup:
            return token in self._alive

    def all_alive(self) -> bool:
        with self._wakeup:
            return self._wanted <= self._alive


class _Boiler:
    """One boiler of a plant process, lock-stepped with its runtime: exchange ``k`` (plant time
    ``k * Ts``) happens once the runtime has answered exchange ``k - 1``, or is gone."""

    def __init__(self, session: zenoh.Session, db, spec: NodeSpec, boiler: int, runtime: int,
                 wakeup: threading.Condition):
        self.boiler, self.runtime, self.spec = boiler, runtime, spec
        self.token = _runtime_token(spec, runtime)
        self.bus = ZenohBus(session, db, spec.bench(boiler), "Plant", wakeup, frozenset((ACTUATORS,)),
                             batch_cycles=True)
        minute, kpph = spec.load_step
        self.plant = PlantNode(self.bus, db, scenario=Scenario((LoadStep(minute * 60.0, kpph),)),
                               watchdog_s=spec.watchdog_s, safe_u=dict(spec.safe_values))
        self.n = int(round(spec.minutes * 60.0 / spec.Ts)) + 1
        self.k = 0  # the next exchange
        self.asked_at: float | None = None  # time.monotonic() of the exchange awaiting its answer
        self.unanswered = 0  # exchanges its runtime did not answer (dead, or slower than the timeout)

    @property
    def done(self) -> bool:
        return self.k >= self.n

    def due_s(self, epoch_ns: int) -> float:
        """Wall seconds until the next exchange may happen by the pace (0: now)."""
        if self.spec.rate_hz is None:
            return 0.0
        return max(0.0, (epoch_ns + self.k * 1e9 / self.spec.rate_hz - time.monotonic_ns()) * 1e-9)

    def may_go(self, epoch_ns: int, tokens: _Tokens) -> bool:
        """Due by the pace, and no exchange awaits an answer, or its answer is here, or none
        will come: the runtime is gone or the timeout has passed."""
        if self.due_s(epoch_ns) > 0.0:
            return False
        if self.asked_at is None or self.bus.holds(ACTUATORS):
            return True
        return not tokens.alive(self.token) or time.monotonic() - self.asked_at >= self.spec.answer_timeout_s

    def exchange(self) -> None:
        """The next exchange; an exchange before it that is still unanswered is counted."""
        if self.asked_at is not None and not self.bus.holds(ACTUATORS):
            self.unanswered += 1
        self.plant.advance_to(self.k * self.spec.Ts)
        self.k += 1
        self.asked_at = time.monotonic() if self.k < self.n else None

    def report(self) -> dict:
        plant, spec = self.plant, self.spec
        t = plant.history_t
        y = np.array(plant.history_y).reshape(len(t), -1)
        wires = {w.signal: w for w in plant.wiring.sensors}
        loops = []
        for loop in spec.loops:
            wire = wires[loop.signal]
            fig = loop_figures(loop.name, loop.setpoint, t, y[:, wire.output] * wire.scale)
            loops.append({"name": fig.name, "setpoint": fig.setpoint, "iae": fig.iae,
                          "max_abs_error": fig.max_abs_error, "final_error": fig.final_error})
        return {"boiler": self.boiler, "runtime": self.runtime, "loops": loops, "exchanges": int(len(t)),
                "plant_time_s": float(plant.t), "watchdog_trips": plant.watchdog_trips,
                "unanswered": self.unanswered, "actuators": [w.name for w in plant.wiring.actuators],
                "final_u": [float(v) for v in plant.u], "integrity_errors": plant.counters().integrity_errors,
                "bad_samples": self.bus.bad_samples}


def run_plants(spec: NodeSpec, stop: threading.Event) -> dict:
    """Every boiler of the spec on this one thread: whichever may exchange does."""
    db = load_database()
    wakeup = threading.Condition()
    with zenoh.open(client_config(spec.router)) as session:
        tokens = _Tokens(session, spec, wakeup)
        boilers: list[_Boiler] = []
        try:
            for boiler, runtime in spec.boilers:
                boilers.append(_Boiler(session, db, spec, boiler, runtime, wakeup))
            _wait_matched([b.bus for b in boilers], tokens.all_alive)
            epoch = _rendezvous(spec)
            running = list(boilers)
            while running and not stop.is_set():
                ready = [b for b in running if b.may_go(epoch, tokens)]
                for b in ready:
                    b.exchange()
                running = [b for b in running if not b.done]
                if not ready and running:
                    paced = [d for d in (b.due_s(epoch) for b in running) if d > 0.0]
                    with wakeup:  # a frame or a token's change wakes it; the poll bounds the answer timeout
                        wakeup.wait_for(lambda: any(b.may_go(epoch, tokens) for b in running),
                                        min(paced + [_POLL_S]))
            return {"node": "plant", "index": spec.index, "boilers": [b.report() for b in boilers]}
        finally:
            for b in boilers:
                b.bus.shutdown()


# --- runtime --------------------------------------------------------------------------------

def _paced_by_the_plant(t: float) -> None:
    """The runtime's clock does nothing: each cycle starts when its plant's frames arrive."""


SENSOR_FRAMES = (0x100, 0x101)  # BoilerSensors, BoilerActuatorFeedback: one plant exchange


def run_runtimes(spec: NodeSpec, stop: threading.Event) -> dict:
    """Every boiler of the spec on this one thread: a cycle of a boiler's runtime runs once its
    plant's exchange has arrived."""
    db = load_database()
    coeffs = load_coefficients(spec.coefficients, db=db)
    n = int(round(spec.minutes * 60.0 / spec.Ts)) + 1
    wakeup = threading.Condition()
    with zenoh.open(client_config(spec.router)) as session:
        buses: list[ZenohBus] = []
        try:
            for boiler, _ in spec.boilers:
                buses.append(ZenohBus(session, db, spec.bench(boiler), "Runtime", wakeup, frozenset(SENSOR_FRAMES),
                                      batch_cycles=True))
            runtimes = [Runtime(bus, db, {str(coeffs.metadata["method"]): coeffs}, n) for bus in buses]
            executors = [Executor(rt.supervisor, rt.io, VirtualClock(_paced_by_the_plant), rt.log) for rt in runtimes]
            token = session.liveliness().declare_token(_runtime_token(spec, spec.index))
            _wait_matched(buses)
            _rendezvous(spec)
            running = list(range(len(runtimes)))
            while running and not stop.is_set():
                with wakeup:
                    wakeup.wait_for(lambda: any(buses[i].holds(*SENSOR_FRAMES) for i in running), _POLL_S)
                for i in [i for i in running if buses[i].holds(*SENSOR_FRAMES)]:
                    executors[i].run(1)
                running = [i for i in running if executors[i].k < n]
            token.undeclare()
            return {"node": "runtime", "index": spec.index,
                    "boilers": [_runtime_row(boiler, rt) for (boiler, _), rt in zip(spec.boilers, runtimes)]}
        finally:
            for bus in buses:
                bus.shutdown()


def _runtime_row(boiler: int, rt: Runtime) -> dict:
    counters = rt.io.counters()
    fallback = int(np.any(rt.log.view("mode") == LoopMode.FALLBACK, axis=1).sum())
    return {"boiler": boiler, "cycles": rt.log.rows, "integrity_errors": counters.integrity_errors,
            "timeouts": counters.timeouts, "fallback_cycles": fallback}


PROGRAMS = {"router": run_router, "plant": run_plants, "runtime": run_runtimes}


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m fieldloop.fleet_node SPEC.json", file=sys.stderr)
        return 2
    spec = read_spec(argv[0])
    stop = StopFlag().event
    report = PROGRAMS[spec.role](spec, stop)
    with open(spec.report, "w") as out:
        json.dump(report, out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
