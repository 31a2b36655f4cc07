"""The supervisor: loop modes, controller assignment, fault handling and bumpless switching.

One :meth:`Supervisor.update` per cycle, no I/O: measurements, their validity and the
actuator feedback in, the applied outputs out (``h11`` style: the executor and the bus
adapters stay outside). In order, at each cycle boundary:

1. commands queued since the last cycle (CAN frames, Zenoh, deployments) are applied, each
   through the transition table of :mod:`runtime.transitions`, and answered (after the
   persistent state they changed has been handed to the state sink);
2. faults are detected (:mod:`runtime.detection`) and mapped onto loops through the
   dependency pattern of each loop's controller; a faulty loop in AUTO goes to FALLBACK,
   a FALLBACK loop with automatic recovery returns after its clean interval;
3. every loaded controller steps, active or on standby (invalid measurements replaced by
   their setpoint: zero error); a controller that starts driving a loop this cycle is first
   aligned so that its output equals the output applied last cycle;
4. each loop's output is taken from its source (its controller in AUTO, the operator's
   value in MANUAL, the policy's substitute in FALLBACK, the safe value or a hold in OFF),
   rate- and range-limited, rounded to what the actuator frame carries;
5. every controller is told the applied outputs (standby controllers track them).

Bumpless transfer is therefore kind-agnostic: tracking keeps standby states near the
applied output, and :meth:`~runtime.kernel.ControllerKernel.align` removes what is left at
the switch (docs/supervisor.md says what each kind does when it cannot).

Groups: the outputs of one controller that share an input or a state form a group (a MIMO
controller's loops, one loop each for a decentralized one). Mode requests and faults act on
the whole group of the loop's controller; a selection that would split a group is refused.

Deployments are prepared where they arrive (:meth:`Supervisor.prepare_deployment`: checks,
kernel, dependency pattern, the slot itself); at the boundary the cycle thread only swaps the
prepared slot in and selects it, O(loops). What a restart must take over (the loaded
controllers and the loops they drive, the rollback history, modes, setpoints, manual values)
is :class:`SupervisorState`, handed to the state sink after every cycle that changed it.
Bounded: at most :data:`MAX_SLOTS` loaded controllers, :data:`MAX_HISTORY` deployments to
roll back, :data:`MAX_EVENTS` events kept (the oldest dropped, and counted).
"""

from __future__ import annotations

import concurrent.futures
import itertools
import math
import queue
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping

import numpy as np

from protocol.coefficients import CoefficientSet
from runtime.commands import (
    Acknowledge, Command, Refusal, Result, Rollback, SelectController, SetManualOutput, SetMode,
    SetSetpoint, to_json,
)
from runtime._limits import limit
from runtime.config import Recovery, Substitute, SupervisorConfig
from runtime.detection import FaultDetector
from runtime.io_map import RuntimeIo
from runtime.kernel import ControllerKernel
from runtime.kernels import make_kernel
from runtime.lti import LtiKernel
from runtime.modes import MODES, Fault, LoopMode
from runtime.slots import ControllerSlot
from runtime.transitions import Request, decide

_HOLD, _SAFE, _MANUAL = -1, -2, -3  # loop sources that are not a controller (those are >= 0)
_AUTO_I, _FALLBACK_I = int(LoopMode.AUTO), int(LoopMode.FALLBACK)
# Fault bits that make a loop unhealthy (FALLBACK). SAFE_MOVE and STALE are advisory: shown in
# the status frame and logged, never a mode change. STALE is a heuristic (a value that stops
# changing while its actuator moves), and a slow integrating loop can look exactly like that
# (the drum level held flat while feedwater catches up with a load step); moving a healthy loop
# to FALLBACK on a suspicion would be the worse error.
_BLOCKING = ~(int(Fault.SAFE_MOVE) | int(Fault.STALE))
_NUMERICAL, _MISMATCH, _SAFE_MOVE = int(Fault.NUMERICAL), int(Fault.ACTUATOR_MISMATCH), int(Fault.SAFE_MOVE)

MAX_SLOTS = 16  # loaded controllers: every one steps every cycle, so each costs cycle time
MAX_HISTORY = 32  # deployments that can be rolled back, newest first
MAX_EVENTS = 10_000  # events kept in memory (the event sink sees them all)
# Event kinds that mean the persistent state (SupervisorState) changed.
_PERSISTENT_KINDS = frozenset({"mode", "switch", "deploy", "rollback", "command"})


@dataclass(frozen=True)
class Event:
    """One line of the supervisor's event log."""

    cycle: int
    kind: str  # mode, fault, fault_cleared, command, refused, switch, deploy, rejected, rollback
    loop: str | None
    detail: str

    def as_dict(self) -> dict:
        return {"cycle": self.cycle, "kind": self.kind, "loop": self.loop, "detail": self.detail}


@dataclass(frozen=True)
class Deployment:
    """A validated coefficient set and its kernel, to be prepared by the submitter
    (:meth:`Supervisor.prepare_deployment`). ``document``: the file's bytes, for persistence."""

    name: str
    coeffs: CoefficientSet
    kernel: ControllerKernel = field(compare=False)
    activate: bool = True
    document: bytes | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class PreparedDeployment:
    """A deployment whose slot is built (off the cycle thread); the cycle only swaps it in."""

    name: str
    slot: ControllerSlot = field(compare=False)
    activate: bool = True


@dataclass(frozen=True)
class ControllerRecord:
    """One loaded controller in a :class:`SupervisorState`: its file (by hash) and the loops it
    drives (qualified output signals; none: staged, on standby)."""

    name: str
    sha256: str
    source: str
    drives: tuple[str, ...] = ()
    document: bytes | None = field(default=None, compare=False, repr=False)  # None: given at start


@dataclass(frozen=True)
class HistoryRecord:
    """One deployment that can be rolled back: the controller it replaced (None: it added the
    name, and a rollback unloads it)."""

    name: str
    previous: ControllerRecord | None


@dataclass(frozen=True)
class SupervisorState:
    """What a restarted runtime must take over; loops and inputs by qualified signal name."""

    cycle: int
    controllers: tuple[ControllerRecord, ...]  # in slot order
    modes: tuple[tuple[str, str], ...]  # (loop, LoopMode name), every loop
    manual: tuple[tuple[str, float], ...]  # (loop, the operator's value), the MANUAL loops
    setpoints: tuple[tuple[str, float], ...]  # (input, value), the inputs that have one
    history: tuple[HistoryRecord, ...]  # oldest first


@dataclass(frozen=True)
class StatusQuery:
    """Answered at the next boundary with :meth:`Supervisor.snapshot` (a consistent view)."""


class Supervisor:
    """Modes, sources and limits of every loop of one runtime. One cycle thread owns it;
    other threads only :meth:`submit`."""

    def __init__(
        self,
        io: RuntimeIo,
        controllers: dict[str, CoefficientSet],
        config: SupervisorConfig = SupervisorConfig(),
        active: list[str] | None = None,
        initial_mode: LoopMode = LoopMode.AUTO,
        event_sink: Callable[[Event], None] | None = None,
        tracking: bool = True,
    ):
        """``controllers``: name -> validated coefficient set; ``active``: the names driving
        the loops at start, later ones taking the loops they bind (default: the first).
        ``tracking=False`` is the naive switch (standby controllers run on their own output,
        no alignment): only for showing what bumpless transfer prevents."""
        if not controllers:
            raise ValueError("a supervisor needs at least one controller")
        self.io, self.config = io, config
        self._tracking = tracking
        m, p = len(io.outputs), len(io.inputs)
        if len(controllers) > MAX_SLOTS:
            raise ValueError(f"{len(controllers)} controllers: more than the {MAX_SLOTS} a runtime loads")
        self._uids = itertools.count()  # next() is atomic: submitters number their slots themselves
        self._slots: list[ControllerSlot] = []
        # Deployments, for rollback: (name, the slot it replaced or None if it added the name).
        self._history: deque[tuple[str, ControllerSlot | None]] = deque(maxlen=MAX_HISTORY)
        self.setpoints = np.full(p, np.nan)
        self.Ts = None
        for name, coeffs in controllers.items():
            self._check_compatible(name, coeffs)
            self._slots.append(self._new_slot(name, coeffs, make_kernel(coeffs)))
        self.active = np.full(m, -1, dtype=np.intp)  # slot position driving each loop in AUTO
        for name in active or [next(iter(controllers))]:
            s = self._slot_index(name)
            self.active[self._slots[s].out_idx] = s
        self._check_undriven(self.active)
        self.u = np.zeros(m)
        self._initial_outputs()
        self.modes = np.full(m, int(initial_mode), dtype=np.int8)
        self.modes[self.active < 0] = int(LoopMode.OFF)
        self.faults = np.zeros(m, dtype=np.int64)
        self._reported = np.zeros(m, dtype=np.int64)
        self.manual = self.u.copy()
        # Clean cycles of loop j: _maps - _unclean_at[j] (cycles counted by _map_faults since its
        # last blocking fault): a count no usual cycle has to touch.
        self._maps = 0
        self._unclean_at = np.zeros(m, dtype=np.int64)
        self._source = np.full(m, _HOLD, dtype=np.int64)
        self._policies = [config.policy(name) for name in io.outputs]
        self._detector = FaultDetector(io, config, self.u)
        self._u_min, self._u_max, self._du_max = np.zeros(m), np.zeros(m), np.zeros(m)
        # Which input feeds which loop under the current assignment, as (input, loop) pairs:
        # sparse, so mapping input faults onto loops costs the pairs, not inputs x loops.
        self._fed_in, self._fed_out = np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
        self._fed_bits = np.zeros(0, dtype=np.int64)
        self._edge_uids: tuple[int, ...] = ()  # the slots whose pairs the detector has as edges
        self._out_bits = np.zeros(m, dtype=np.int64)
        self._tmp_m = np.zeros(m, dtype=np.int64)
        self._any_faults = False  # some loop has a fault bit (kept by _map_faults)
        self._no_faults = bytes(8 * m)  # the bytes of no faults
        self._sources_dirty = True  # modes or the assignment changed: sources are recomputed
        self._dynamic: list[int] = []  # FALLBACK loops whose substitute is judged every cycle
        self._resuming = False  # restarting from the feedback after a stall
        self._has_fallback = False  # some loop is in FALLBACK (kept by _refresh_sources)
        self._any_manual = self._any_safe = False  # some loop's source is MANUAL / a safe value
        self._solver_written = False  # some loop's solver figures are not zero
        self._ok_m = np.zeros(m, dtype=bool)
        self._need = np.zeros(m, dtype=bool)
        self._in_fallback = np.zeros(m, dtype=bool)
        self._clean_cycles = np.array([p_.clean_cycles for p_ in self._policies])
        self._auto_recovery = np.array([p_.recovery is Recovery.AUTO for p_ in self._policies])
        self._update_limits()
        self._source_now = np.full(m, _HOLD, dtype=np.int64)
        self._refresh_sources()
        np.copyto(self._source, self._source_now)
        self._desired, self._du = np.zeros(m), np.zeros(m)
        # Per loop, this cycle: status, iterations and solve time of the QP of the kernel driving
        # it (0 for kernels without a solver), for the cycle record.
        self.solver_status = np.zeros(m, dtype=np.int16)
        self.solver_iterations = np.zeros(m, dtype=np.int32)
        self.solve_time_s = np.zeros(m)
        self._is_manual, self._is_safe = np.zeros(m, dtype=bool), np.zeros(m, dtype=bool)
        self._safe_values = np.array([np.nan if p_.safe_value is None else p_.safe_value for p_ in self._policies])
        self._gather: list = []
        self._plan_sources = np.full(m, -99, dtype=np.int64)  # forces the first plan
        self._all_by_runs = False  # kept by _plan
        self._quantum, self._offset = io.output_grid
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.events: deque[Event] = deque(maxlen=MAX_EVENTS)  # the newest; the sink sees every one
        self.events_dropped = 0  # the oldest, no longer in ``events``
        self._sink = event_sink
        self._state_sink: Callable[[SupervisorState], None] | None = None
        self._dirty = False  # the persistent state changed since it was last handed over
        self.cycle = 0
        self.safe_moves = 0
        self._started = False
        self._start_wait = 0  # cycles run without any actuator feedback before the start

    # --- construction helpers -------------------------------------------------------------

    def _check_compatible(self, name: str, coeffs: CoefficientSet) -> None:
        if self.Ts is None:
            self.Ts = coeffs.Ts
        self.check_deployable(name, coeffs)

    def check_deployable(self, name: str, coeffs: CoefficientSet) -> None:
        """ValueError unless ``coeffs`` runs at the runtime's period on the runtime's signals.
        Reads only what never changes after construction: safe from any thread."""
        if coeffs.Ts != self.Ts:
            raise ValueError(f"$.Ts: {name}: Ts {coeffs.Ts} s differs from the runtime's {self.Ts} s")
        for where, bindings, index in (("inputs", coeffs.inputs, self.io.input_index),
                                       ("outputs", coeffs.outputs, self.io.output_index)):
            for i, b in enumerate(bindings):
                try:
                    index(b.signal)
                except KeyError as exc:
                    raise ValueError(f"$.bindings.{where}[{i}]: {exc.args[0]}") from None

    def _new_slot(self, name: str, coeffs: CoefficientSet, kernel: ControllerKernel) -> ControllerSlot:
        slot = ControllerSlot(next(self._uids), name, coeffs, kernel, self.io)
        self._adopt_setpoints(slot)
        return slot

    def _adopt_setpoints(self, slot: ControllerSlot) -> None:
        for local, i in enumerate(slot.in_idx):
            if np.isnan(self.setpoints[i]):  # the operator's setpoints persist across files
                self.setpoints[i] = slot.coeffs.setpoints[local]

    def _check_undriven(self, active: np.ndarray) -> None:
        for j in np.flatnonzero(active < 0):
            # A loop nobody drives is OFF; its command must still be something safe.
            if self.io.feedback[j] is None and self.config.policy(self.io.outputs[j]).safe_value is None:
                raise ValueError(f"{self.io.outputs[j]}: no active controller drives it, it has no actuator "
                                 "feedback to start from and no safe_value: the runtime would command it blindly")

    def _initial_outputs(self) -> None:
        """Before a first feedback: each driven loop at its controller's u0, the others at the
        bottom of their range."""
        for j in range(len(self.io.outputs)):
            s = self.active[j]
            if s >= 0:
                slot = self._slots[s]
                self.u[j] = slot.coeffs.u0[slot.row[j]]
            else:
                self.u[j] = self.io.output_range[j, 0]

    def _slot_index(self, name: str | int) -> int:
        if isinstance(name, int) and not isinstance(name, bool):
            if 1 <= name <= len(self._slots):
                return name - 1
            raise KeyError(f"no controller slot {name} (1..{len(self._slots)})")
        for s, slot in enumerate(self._slots):
            if slot.name == name:
                return s
        raise KeyError(f"no controller {name!r}; loaded: {', '.join(s.name for s in self._slots)}")

    @property
    def solver_figures(self) -> bool:
        """Whether this cycle's solver figures (:attr:`solver_status`, :attr:`solver_iterations`,
        :attr:`solve_time_s`) hold anything but zeros."""
        return self._solver_written

    @property
    def controller_names(self) -> list[str]:
        return [s.name for s in self._slots]

    def controller(self, name: str) -> CoefficientSet:
        return self._slots[self._slot_index(name)].coeffs

    def kernel(self, name: str) -> ControllerKernel:
        """The loaded controller's kernel (read its counters between cycles, never drive it)."""
        return self._slots[self._slot_index(name)].kernel

    # --- the cycle --------------------------------------------------------------------------

    def update(self, k: int, y: np.ndarray, valid: np.ndarray, integrity_now: np.ndarray,
               timeout: np.ndarray, fb: np.ndarray, fb_valid: np.ndarray) -> np.ndarray:
        """One cycle; returns the applied outputs (an internal buffer)."""
        self.cycle = k
        if not self._started:
            self._start_from_feedback(fb, fb_valid)
        self._drain_inbox(k)
        det = self._detector
        det.inputs(y, valid, integrity_now, timeout, self.setpoints)
        det.actuators(fb, fb_valid)
        self._map_faults()
        self._report_faults(k)
        self._fault_transitions(k)
        self._refresh_sources()
        switching = self._source_now.tobytes() != self._source.tobytes()  # cheaper than array_equal
        if self._c_steps and not switching:
            # Entering np.errstate costs more than a small cycle's arithmetic. Only C steps run
            # here (no alignment: nothing switches) and the limits below see finite values only
            # (non-finite raw outputs are replaced first), so no floating-point warning can arise.
            refreshed = self._control(k, y, switching)
        else:
            with np.errstate(over="ignore", invalid="ignore"):
                refreshed = self._control(k, y, switching)
        self._report_faults(k)
        if switching or refreshed:  # else what drives each loop is what drove it last cycle
            np.copyto(self._source, self._source_now)
        det.record_applied(self.u)
        self._emit_state()  # what detection changed (modes) this cycle
        return self.u

    def _control(self, k: int, y: np.ndarray, switching: bool) -> bool:
        """Step every controller, judge their outputs, compose the applied outputs; True if a
        numerical fault refreshed what drives the loops (a loop may have switched after all)."""
        self._run_controllers(y, switching)
        refreshed = self._numerical_faults(k)
        if refreshed:
            self._refresh_sources()
            with np.errstate(over="ignore", invalid="ignore"):  # a loop switches: alignment runs in numpy
                self._run_controllers(y, self._source_now.tobytes() != self._source.tobytes(), only_new=True)
        self._compose()
        return refreshed

    def _start_from_feedback(self, fb: np.ndarray, fb_valid: np.ndarray) -> None:
        """Start from where the actuators are (a restarted runtime takes over a running plant
        bumplessly); every controller is then aligned to that output. The first feedback can
        arrive a cycle or two after the runtime's first cycle (the plant answers the first
        commands, or a restarted process wins the race): it is waited for during the
        detection timeout (``timeout_cycles``), after which the runtime runs from its own
        outputs, as it does on a bus whose DBC names no feedback."""
        has = fb_valid & np.isfinite(fb)
        if not has.any():
            self._start_wait += 1
            self._started = self._start_wait >= self.config.detection.timeout_cycles
            return
        self._started = True
        np.copyto(self.u, np.clip(fb, self._u_min, self._u_max), where=has)
        np.copyto(self.manual, self.u, where=has & (self.modes != int(LoopMode.MANUAL)))
        self._source.fill(_HOLD)  # so the first cycle aligns each controller that drives a loop
        self._detector.record_applied(self.u)
        self._detector.record_applied(self.u)
        kind, why = ("resume", "after a stall, ") if self._resuming else ("start", "")
        self._resuming = False
        self._event(self.cycle, kind, None, f"{why}outputs taken from the actuator feedback: "
                    + ", ".join(f"{self.io.loop_label(int(j))} {self.u[j]:.6g}" for j in np.flatnonzero(has)))

    def restart_from_feedback(self) -> None:
        """The runtime was away (a stall: deadlines missed, the plant's watchdog may have moved
        the actuators to their safe values): the next cycles start again from the actuators'
        measured positions, exactly as a start does (outputs set to the feedback, every driving
        controller aligned to it, then at most ``du_max`` a cycle), with a ``resume`` event.
        Called on the cycle thread, between cycles."""
        self._resuming = self._resuming or self._started  # before the first start it is the start
        self._started = False
        self._start_wait = 0

    def _map_faults(self) -> None:
        """Per loop: the input faults its assigned controller depends on (an OR over the fed
        (input, loop) pairs, only when some input has a fault), plus mismatch; NUMERICAL carries
        over from the last cycle (it is re-judged after the controllers step)."""
        det, faults = self._detector, self.faults
        if not (det.any_bits or det.any_mismatch) and faults.tobytes() == self._no_faults:
            self._any_faults = False
            self._maps += 1  # the usual cycle: no fault before, none now
            return
        np.bitwise_and(faults, _NUMERICAL, out=faults)
        if det.any_bits and len(self._fed_in):
            det.input_bits.take(self._fed_in, out=self._fed_bits)
            self._out_bits.fill(0)
            np.bitwise_or.at(self._out_bits, self._fed_out, self._fed_bits)
            np.bitwise_or(faults, self._out_bits, out=faults)
        if det.any_mismatch:
            np.multiply(det.mismatch, _MISMATCH, out=self._tmp_m)
            np.bitwise_or(faults, self._tmp_m, out=faults)
        self._any_faults = faults.tobytes() != self._no_faults
        self._maps += 1
        if self._any_faults:
            np.bitwise_and(faults, _BLOCKING, out=self._tmp_m)
            np.copyto(self._unclean_at, self._maps, where=self._tmp_m != 0)

    def _fault_transitions(self, k: int) -> None:
        # Fast path: nothing to do unless an AUTO loop is faulty or a FALLBACK loop is due.
        if not (self._any_faults or self._has_fallback or self._sources_dirty):
            return
        np.bitwise_and(self.faults, _BLOCKING, out=self._tmp_m)
        np.not_equal(self._tmp_m, 0, out=self._ok_m)
        np.equal(self.modes, _AUTO_I, out=self._need)
        np.logical_and(self._need, self._ok_m, out=self._need)
        np.subtract(self._maps, self._unclean_at, out=self._tmp_m)  # clean cycles per loop
        np.greater_equal(self._tmp_m, self._clean_cycles, out=self._ok_m)
        np.logical_and(self._ok_m, self._auto_recovery, out=self._ok_m)
        np.equal(self.modes, _FALLBACK_I, out=self._in_fallback)
        np.logical_and(self._ok_m, self._in_fallback, out=self._ok_m)
        np.logical_or(self._need, self._ok_m, out=self._need)
        # Only these can act (a request moves its group, whose other members then cannot:
        # a FAULT leaves a group with a blocking fault, a RECOVERED a healthy one).
        for j in np.flatnonzero(self._need).tolist():
            mode = MODES[self.modes[j]]
            if mode is LoopMode.AUTO and self.faults[j] & _BLOCKING:
                self._request(j, Request.FAULT, k, origin="detection")
            elif (mode is LoopMode.FALLBACK and self._policies[j].recovery is Recovery.AUTO
                  and all(self._maps - self._unclean_at[i] >= self._policies[i].clean_cycles
                          for i in self._group(j))):
                # A group comes back only when every member has been clean for its interval.
                self._request(j, Request.RECOVERED, k, origin="detection")

    def _refresh_sources(self) -> None:
        """What drives each loop this cycle, from its mode and policy: every loop after a change
        of modes or assignment, else only the FALLBACK loops whose substitute is a controller
        (whether it may drive depends on this cycle's inputs and outputs)."""
        if not self._sources_dirty:
            for j in self._dynamic:
                self._source_now[j] = self._substitute(j, self._policies[j])
            return
        self._sources_dirty = False
        self._dynamic = []
        modes = self.modes.tolist()
        for j, mode in enumerate(modes):
            policy = self._policies[j]
            if mode == LoopMode.AUTO:
                src = self._slots[self.active[j]].uid if self.active[j] >= 0 else _HOLD
            elif mode == LoopMode.MANUAL:
                src = _MANUAL
            elif mode == LoopMode.FALLBACK:
                src = self._substitute(j, policy)
                if policy.substitute is Substitute.CONTROLLER:
                    self._dynamic.append(j)
            else:  # OFF
                src = _SAFE if policy.safe_value is not None else _HOLD
            self._source_now[j] = src
        self._has_fallback = _FALLBACK_I in modes

    def _substitute(self, j: int, policy) -> int:
        if policy.substitute is Substitute.SAFE:
            return _SAFE
        if policy.substitute is Substitute.CONTROLLER:
            try:
                slot = self._slots[self._slot_index(policy.fallback_controller)]
            except KeyError:
                return _HOLD
            if j in slot.row and not self._slot_inputs_bad(slot, j) and slot.output_ok(j):
                return slot.uid
        return _HOLD

    def _slot_inputs_bad(self, slot: ControllerSlot, j: int) -> bool:
        return bool(np.any(self._detector.input_bad[slot.in_idx][slot.dep[slot.row[j]]]))

    def _run_controllers(self, y: np.ndarray, switching: bool, only_new: bool = False) -> None:
        """Step every slot (``only_new``: only those that start driving a loop this cycle);
        ``switching``: some loop's source differs from last cycle's (slots may need aligning)."""
        bad, any_bad = self._detector.input_bad, self._detector.any_bad
        for slot in self._slots:
            newly = switching and bool(np.any((self._source_now[slot.out_idx] == slot.uid)
                                              & (self._source[slot.out_idx] != slot.uid)))
            if only_new and not newly:
                continue
            if slot.in_run is not None and not any_bad and not newly:  # the usual cycle: views
                ys, rs = y[slot.in_run], self.setpoints[slot.in_run]
            else:
                ys, rs = slot.y, slot.r
                y.take(slot.in_idx, out=ys)
                self.setpoints.take(slot.in_idx, out=rs)
                if any_bad:
                    bad.take(slot.in_idx, out=slot.bad_local)
                    np.copyto(ys, rs, where=slot.bad_local)
            if not only_new:
                slot.repaired = slot.kernel.repair(slot.poisoned)
            if newly and self._tracking:
                self.u.take(slot.out_idx, out=slot.target)
                residual = slot.kernel.align(slot.target, ys, rs)
                if residual > 1e-9 * max(1.0, float(np.max(np.abs(slot.target)))):
                    self._event(self.cycle, "switch", None,
                                f"{slot.name}: alignment leaves {residual:.3g} (rate limit ramps it)")
            slot.raw = slot.kernel.step(ys, rs)
            if slot.kernel.safe_move:
                self.safe_moves += 1

    def _numerical_faults(self, k: int) -> bool:
        """NUMERICAL while a loop's assigned controller gives a non-finite output (active or
        on standby); a loop it drives in AUTO goes to FALLBACK in this same cycle.
        SAFE_MOVE marks the loops whose driving controller fell back to its safe move."""
        for slot in self._slots:
            if slot.kernel.safe_move or not _finite(slot.raw) or (slot.repaired and slot.poisoned.any()):
                break
        else:  # the usual cycle (a loop, not all() over a generator: a tenth of the cost)
            if self._any_faults:
                np.bitwise_and(self.faults, ~np.int64(_NUMERICAL | _SAFE_MOVE), out=self.faults)
            return False
        changed = False
        faults = self.faults
        for j in range(len(faults)):
            s = self.active[j]
            if s < 0:
                faults[j] &= ~_NUMERICAL
                continue
            slot = self._slots[s]
            sourcing = self._source_now[j] == slot.uid
            if sourcing and slot.kernel.safe_move:
                faults[j] |= _SAFE_MOVE
            else:
                faults[j] &= ~_SAFE_MOVE
            if slot.output_ok(j):
                faults[j] &= ~_NUMERICAL
                continue
            faults[j] |= _NUMERICAL
            self._unclean_at[j] = self._maps
            if sourcing:
                if int(self.modes[j]) == LoopMode.AUTO:
                    self._request(j, Request.FAULT, k, origin="detection")
                changed = True
        return changed

    def _compose(self) -> None:
        """Desired output per loop from its source, then rate and range limits, then the
        actuator frame's grid; every controller is told the result."""
        u, desired, du = self.u, self._desired, self._du
        if self._source_now.tobytes() != self._plan_sources.tobytes():
            self._plan()
        if not self._all_by_runs:  # else every loop is overwritten below by its controller's run
            np.copyto(desired, u)  # hold, unless a source below says otherwise
        if self._any_manual:
            np.copyto(desired, self.manual, where=self._is_manual)
        if self._any_safe:
            np.copyto(du, self._du_max)
            np.copyto(desired, self._safe_values, where=self._is_safe)
            np.copyto(du, np.inf, where=self._is_safe)  # a safe value is applied at once: choose one safe to jump to
        else:
            du = self._du_max  # read only below
        if self._solver_written:
            self.solver_status.fill(0)
            self.solver_iterations.fill(0)
            self.solve_time_s.fill(0.0)
            self._solver_written = False
        for slot, local, loops, into in self._gather:
            if into is not None:
                np.copyto(into, slot.raw)  # the slot drives a run of loops, in its own order
            else:
                desired[loops] = slot.raw[local]
            kernel = slot.kernel
            if kernel.solver_status or kernel.solver_iterations or kernel.solve_time_s:
                self.solver_status[loops] = kernel.solver_status  # per loop: its driving kernel's QP
                self.solver_iterations[loops] = kernel.solver_iterations
                self.solve_time_s[loops] = kernel.solve_time_s
                self._solver_written = True
        # A non-finite raw output holds (NUMERICAL); then the rate and range limits, and what the
        # actuator frame can carry, so the applied value is exactly the sent one.
        limit(desired, u, du, self._u_min, self._u_max, self._offset, self._quantum)
        for slot in self._slots:
            if self._tracking and slot.out_run is not None:
                slot.kernel.commit(u[slot.out_run])  # a view, read only by the commit
                continue
            u.take(slot.out_idx, out=slot.target)
            if not self._tracking:  # naive: a standby controller believes its own output
                np.copyto(slot.target, slot.raw, where=self._source_now[slot.out_idx] != slot.uid)
            slot.kernel.commit(slot.target)

    def _plan(self) -> None:
        """Which buffer feeds each loop, for the current sources (rebuilt when they change)."""
        src = self._source_now
        np.equal(src, _MANUAL, out=self._is_manual)
        np.equal(src, _SAFE, out=self._is_safe)
        self._any_manual = bool(np.count_nonzero(self._is_manual))
        self._any_safe = bool(np.count_nonzero(self._is_safe))
        self._gather = []
        covered = 0
        for slot in self._slots:
            loops = np.flatnonzero(src == slot.uid)
            if loops.size:
                local = np.array([slot.row[int(j)] for j in loops])
                whole_run = (len(local) == len(slot.out_idx) and np.array_equal(local, np.arange(len(local)))
                             and np.array_equal(loops, np.arange(loops[0], loops[0] + len(loops))))
                into = self._desired[loops[0]:loops[0] + len(loops)] if whole_run else None
                self._gather.append((slot, local, loops, into))
                covered += len(loops) if whole_run else 0
        # Every loop fed by a whole run of a slot's outputs: nothing holds, nothing else writes.
        self._all_by_runs = covered == len(src)
        np.copyto(self._plan_sources, src)

    def _slot_by_uid(self, uid: int) -> ControllerSlot:
        for slot in self._slots:
            if slot.uid == uid:
                return slot
        raise KeyError(uid)

    def _update_limits(self) -> None:
        """Per loop: the limits of its assigned controller; which inputs feed which loop (the
        (input, loop) pairs of each assigned controller's dependency pattern); and, when the
        loaded controllers changed, every pair any of them has, for the stale check's travel."""
        io, active = self.io, self.active
        np.copyto(self._u_min, io.output_range[:, 0])
        np.copyto(self._u_max, io.output_range[:, 1])
        self._du_max.fill(np.inf)
        fed_in, fed_out = [np.zeros(0, dtype=np.intp)], [np.zeros(0, dtype=np.intp)]
        for s, slot in enumerate(self._slots):
            drives = active[slot.out_idx] == s  # per local output: this slot drives its loop
            if not drives.any():
                continue
            loops, c = slot.out_idx[drives], slot.coeffs
            self._u_min[loops], self._u_max[loops], self._du_max[loops] = c.u_min[drives], c.u_max[drives], c.du_max[drives]
            keep = drives[slot.pair_local]
            fed_in.append(slot.pair_in[keep])
            fed_out.append(slot.pair_out[keep])
        uids = tuple(slot.uid for slot in self._slots)
        if uids != self._edge_uids:
            m = len(io.outputs)
            keys = np.sort(np.concatenate([slot.pair_in * m + slot.pair_out for slot in self._slots]))
            keys = keys[np.diff(keys, prepend=-1) != 0]  # unique (np.unique would load numpy.ma at start-up)
            self._detector.set_edges(keys // m, keys % m)
            self._edge_uids = uids
        self._fed_in, self._fed_out = np.concatenate(fed_in), np.concatenate(fed_out)
        self._fed_bits = np.zeros(len(self._fed_in), dtype=np.int64)
        self._detector.set_fed(self._fed_in, self._fed_out)
        np.subtract(self._u_max, self._u_min, out=self._detector.span)
        self._sources_dirty = True
        self._c_steps = all(type(slot.kernel) is LtiKernel for slot in self._slots)

    def _report_faults(self, k: int) -> None:
        if self.faults.tobytes() == self._reported.tobytes():  # the usual cycle: no numpy call
            return
        np.not_equal(self.faults, self._reported, out=self._ok_m)
        changed = np.flatnonzero(self._ok_m)
        for j in changed:
            new, old = int(self.faults[j]), int(self._reported[j])
            raised, cleared = new & ~old, old & ~new
            label = self.io.loop_label(int(j))
            if raised:
                self._event(k, "fault", label, "+".join(Fault.names(raised)))
            if cleared:
                self._event(k, "fault_cleared", label, "+".join(Fault.names(cleared)))
        np.copyto(self._reported, self.faults)

    # --- requests and commands --------------------------------------------------------------

    def _group(self, j: int) -> list[int]:
        s = self.active[j]
        return self._slots[s].group_of(j) if s >= 0 else [j]

    def _healthy(self, loops: list[int]) -> tuple[bool, str]:
        for j in loops:
            if self.active[j] < 0:
                return False, f"{self.io.loop_label(j)}: no controller assigned"
            if self.faults[j] & _BLOCKING:
                return False, f"{self.io.loop_label(j)}: active faults {'+'.join(Fault.names(int(self.faults[j])))}"
            if self._detector.mismatch[j]:
                return False, f"{self.io.loop_label(j)}: actuator mismatch"
        return True, ""

    def _request(self, j: int, request: Request, k: int, origin: str) -> Result:
        """Apply ``request`` to loop ``j``'s group, atomically."""
        loops = self._group(j)
        healthy, why = self._healthy(loops)
        modes = self.modes.tolist()
        decisions = [decide(MODES[modes[i]], request, healthy, why) for i in loops]
        refused = [d for d in decisions if not d.accepted]
        if refused:
            reason = refused[0].reason
            code = Refusal.GUARD if refused[0].guard_failed else Refusal.NOT_ALLOWED
            self._event(k, "refused", self.io.loop_label(j), f"{request.value} from {origin}: {reason}")
            return Result(False, k, reason, code)
        for i, d in zip(loops, decisions):
            old = MODES[modes[i]]
            if d.next_mode is not old:
                if d.next_mode is LoopMode.MANUAL:
                    self.manual[i] = self.u[i]  # AUTO -> MANUAL starts where the output is
                self.modes[i] = int(d.next_mode)
                self._sources_dirty = True
                self._event(k, "mode", self.io.loop_label(i), f"{old.name} -> {d.next_mode.name} ({request.value}, {origin})")
        return Result(True, k, "", Refusal.NONE, tuple(self.io.loop_label(i) for i in loops))

    def prepare_deployment(self, dep: Deployment) -> PreparedDeployment:
        """Everything costly about a deployment, on the caller's thread (never the cycle's):
        the runtime's checks (ValueError) and the slot with its dependency pattern and groups.
        Reads only what never changes after construction."""
        self.check_deployable(dep.name, dep.coeffs)
        slot = ControllerSlot(next(self._uids), dep.name, dep.coeffs, dep.kernel, self.io, dep.document)
        return PreparedDeployment(dep.name, slot, dep.activate)

    def submit(self, item, origin: str = "zenoh") -> concurrent.futures.Future:
        """Queue a command, a :class:`PreparedDeployment` or a :class:`StatusQuery` from any
        thread; the future resolves at the next cycle boundary. A plain :class:`Deployment` is
        prepared here, on the caller's thread (a refused one resolves at once). A future the
        caller cancels before the boundary takes it is withdrawn: never applied. ``origin`` is
        for the event log."""
        future: concurrent.futures.Future = concurrent.futures.Future()
        if isinstance(item, Deployment):
            try:
                item = self.prepare_deployment(item)
            except ValueError as exc:
                future.set_result(Result(False, self.cycle, str(exc), Refusal.REJECTED_FILE))
                return future
        self._inbox.put((item, origin, future))
        return future

    def pending(self) -> int:
        return self._inbox.qsize()

    def _drain_inbox(self, k: int) -> None:
        if self._inbox.empty():  # the usual cycle: no request (get_nowait would raise queue.Empty)
            self._emit_state()
            return
        answered = None  # allocated only on a cycle with requests
        while True:
            try:
                item, origin, future = self._inbox.get_nowait()
            except queue.Empty:
                break
            if not future.set_running_or_notify_cancel():
                continue  # withdrawn by a submitter that stopped waiting
            if answered is None:
                answered = []
            answered.append((future, self._apply(item, k, origin)))
        # The state sink sees a change before anyone is told about it, so a reply can wait
        # until what it reports is persisted.
        self._emit_state()
        for future, result in answered or ():
            future.set_result(result)

    def _apply(self, item, k: int, origin: str):
        if isinstance(item, StatusQuery):
            return self.snapshot()
        if isinstance(item, PreparedDeployment):
            return self._install(item, k)
        return self.handle(item, k, origin=origin)

    def handle(self, command: Command, k: int, origin: str = "can") -> Result:
        """Apply one operator command now (the cycle thread calls this at a boundary)."""
        try:
            result = self._dispatch(command, k, origin)
        except KeyError as exc:
            result = Result(False, k, str(exc).strip("'\""), Refusal.UNKNOWN_TARGET)
        try:
            text = to_json(command).decode()
        except ValueError:
            text = repr(command)
        if result.accepted:
            self._event(k, "command", None, f"{origin}: {text}")
        elif result.refusal is not Refusal.GUARD and result.refusal is not Refusal.NOT_ALLOWED:
            self._event(k, "refused", None, f"{origin}: {text}: {result.reason}")
        return result

    def malformed(self, error: Exception, k: int, origin: str = "can") -> Result:
        """Answer a command that could not be decoded."""
        self._event(k, "refused", None, f"{origin}: {error}")
        return Result(False, k, str(error), Refusal.MALFORMED)

    def _dispatch(self, command: Command, k: int, origin: str) -> Result:
        if isinstance(command, SetMode):
            request = {LoopMode.OFF: Request.OFF, LoopMode.MANUAL: Request.MANUAL,
                       LoopMode.AUTO: Request.AUTO}.get(command.mode)
            if request is None:
                return Result(False, k, "FALLBACK is entered by detection, not requested", Refusal.NOT_ALLOWED)
            return self._request(self.io.output_index(command.loop), request, k, origin)
        if isinstance(command, Acknowledge):
            return self._request(self.io.output_index(command.loop), Request.ACKNOWLEDGE, k, origin)
        if isinstance(command, SetManualOutput):
            j = self.io.output_index(command.loop)
            if int(self.modes[j]) != LoopMode.MANUAL:
                return Result(False, k, f"{self.io.loop_label(j)} is not in MANUAL", Refusal.NOT_ALLOWED)
            if not (np.isfinite(command.value) and self._u_min[j] <= command.value <= self._u_max[j]):
                return Result(False, k, f"{command.value!r} outside [{self._u_min[j]}, {self._u_max[j]}]",
                              Refusal.OUT_OF_RANGE)
            self.manual[j] = command.value
            return Result(True, k)
        if isinstance(command, SetSetpoint):
            i = self.io.input_index(command.input)
            lo, hi = self.io.input_range[i]
            if not (np.isfinite(command.value) and lo < command.value < hi):
                return Result(False, k, f"setpoint {command.value!r} outside ({lo}, {hi})", Refusal.OUT_OF_RANGE)
            self.setpoints[i] = command.value
            return Result(True, k)
        if isinstance(command, SelectController):
            return self._select(self._slot_index(command.name), k)
        if isinstance(command, Rollback):
            return self._rollback(k)
        return Result(False, k, f"unknown command {command!r}", Refusal.MALFORMED)

    def _select(self, s: int, k: int) -> Result:
        slot = self._slots[s]
        for j in slot.out_idx:
            cur = self.active[j]
            if cur >= 0 and cur != s:
                group = self._slots[cur].group_of(int(j))
                if not set(group) <= set(int(x) for x in slot.out_idx):
                    labels = ", ".join(self.io.loop_label(i) for i in group)
                    return Result(False, k, f"selecting {slot.name} would split the group {{{labels}}} "
                                  f"of {self._slots[cur].name}", Refusal.SPLITS_GROUP)
        for local, j in enumerate(slot.out_idx):
            if int(self.modes[j]) == LoopMode.AUTO and np.any(self._detector.input_bad[slot.in_idx][slot.dep[local]]):
                return Result(False, k, f"{slot.name}: inputs of {self.io.loop_label(int(j))} are faulty",
                              Refusal.GUARD)
        self.active[slot.out_idx] = s
        self._update_limits()
        self._event(k, "switch", None, f"{slot.name} drives {', '.join(self.io.loop_label(int(j)) for j in slot.out_idx)}")
        return Result(True, k, "", Refusal.NONE, tuple(self.io.loop_label(int(j)) for j in slot.out_idx))

    def _install(self, dep: PreparedDeployment, k: int) -> Result:
        """Swap in a prepared slot (O(loops): the costly part was done by the submitter)."""
        slot = dep.slot
        try:
            s = self._slot_index(dep.name)
        except KeyError:
            s = -1
        if s >= 0:
            old = self._slots[s]
            if sorted(old.out_idx.tolist()) != sorted(slot.out_idx.tolist()):
                return self._reject(k, f"{dep.name}: outputs differ from the controller it replaces; "
                                       "deploy it under a new name")
            self._slots[s] = slot
            self._history.append((dep.name, old))
        elif len(self._slots) >= MAX_SLOTS:
            return self._reject(k, f"{dep.name}: {MAX_SLOTS} controllers are loaded, the runtime's limit "
                                   f"(MAX_SLOTS); roll back a deployment, or deploy under a loaded name to "
                                   f"replace it ({', '.join(self.controller_names)})")
        else:
            self._slots.append(slot)
            self._history.append((dep.name, None))
            s = len(self._slots) - 1
        self._adopt_setpoints(slot)
        self._event(k, "deploy", None, f"{dep.name} sha256 {slot.coeffs.sha256[:12]} installed")
        if dep.activate:
            result = self._select(s, k)
            if not result.accepted:  # installed, on standby: a later select can still take it
                return Result(False, k, f"installed on standby, not selected: {result.reason}", result.refusal)
        self._update_limits()
        return Result(True, k, "", Refusal.NONE, (slot.coeffs.sha256,))

    def _reject(self, k: int, reason: str) -> Result:
        self._event(k, "rejected", None, reason)
        return Result(False, k, reason, Refusal.REJECTED_FILE)

    def _rollback(self, k: int) -> Result:
        if not self._history:
            return Result(False, k, "no deployment to roll back", Refusal.NOTHING_TO_ROLL_BACK)
        name, previous = self._history.pop()
        s = self._slot_index(name)
        if previous is None:
            if np.any(self.active == s):
                self._history.append((name, previous))
                return Result(False, k, f"{name} drives loops; select another controller first", Refusal.GUARD)
            del self._slots[s]
            self.active[self.active > s] -= 1
        else:
            self._slots[s] = previous.renumbered(next(self._uids))
        self._update_limits()
        self._event(k, "rollback", None, f"{name} back to {previous.coeffs.sha256[:12] if previous else 'not loaded'}")
        return Result(True, k)

    # --- reporting -------------------------------------------------------------------------

    def set_event_sink(self, sink: Callable[[Event], None] | None) -> None:
        """Also send every event to ``sink`` (e.g. a Zenoh publisher), on the cycle thread."""
        self._sink = sink

    def set_state_sink(self, sink: Callable[[SupervisorState], None] | None) -> None:
        """Hand every change of :meth:`state` to ``sink``, on the cycle thread, once per cycle
        that changed it and before the requests that changed it are answered. The sink must
        not block (queue it; write it elsewhere)."""
        self._state_sink = sink

    def log_event(self, kind: str, detail: str, loop: str | None = None) -> None:
        """Record something the supervisor did not see itself (e.g. a file the loader refused
        before it could be submitted)."""
        self._event(self.cycle, kind, loop, detail)

    def _event(self, k: int, kind: str, loop: str | None, detail: str) -> None:
        event = Event(k, kind, loop, detail)
        if len(self.events) == self.events.maxlen:
            self.events_dropped += 1
        self.events.append(event)
        if kind in _PERSISTENT_KINDS:
            self._dirty = True
        if self._sink is not None:
            self._sink(event)

    def _emit_state(self) -> None:
        if self._dirty:
            self._dirty = False
            if self._state_sink is not None:
                self._state_sink(self.state())

    def snapshot(self) -> dict:
        """Active configuration: controllers with hashes, loop modes, faults, setpoints, the
        rollback history (oldest first) and how many events the ring has dropped."""
        return {
            "cycle": self.cycle,
            "controllers": [{"name": s.name, "sha256": s.coeffs.sha256, "kind": s.coeffs.kind,
                             "source": s.coeffs.source} for s in self._slots],
            "loops": [
                {"loop": self.io.loop_label(j), "mode": LoopMode(int(self.modes[j])).name,
                 "controller": self._slots[self.active[j]].name if self.active[j] >= 0 else None,
                 "faults": Fault.names(int(self.faults[j])), "output": float(self.u[j])}
                for j in range(len(self.modes))
            ],
            "setpoints": {self.io.inputs[i]: float(v) for i, v in enumerate(self.setpoints) if np.isfinite(v)},
            "history": [{"name": name, "previous": previous.coeffs.sha256 if previous is not None else None}
                        for name, previous in self._history],
            "events_dropped": self.events_dropped,
        }

    # --- persistence -----------------------------------------------------------------------

    def state(self) -> SupervisorState:
        """The persistent state now (O(controllers + loops + history); rare: on a change)."""
        io = self.io
        modes = tuple((io.outputs[j], MODES[mode].name) for j, mode in enumerate(self.modes.tolist()))
        return SupervisorState(
            cycle=self.cycle,
            controllers=tuple(_record(slot, tuple(io.outputs[j] for j in np.flatnonzero(self.active == s)))
                              for s, slot in enumerate(self._slots)),
            modes=modes,
            manual=tuple((io.outputs[j], float(self.manual[j]))
                         for j in np.flatnonzero(self.modes == int(LoopMode.MANUAL))),
            setpoints=tuple((io.inputs[i], float(v)) for i, v in enumerate(self.setpoints) if np.isfinite(v)),
            history=tuple(HistoryRecord(name, None if previous is None else _record(previous, ()))
                          for name, previous in self._history),
        )

    def restore(self, state: SupervisorState, files: Mapping[str, CoefficientSet]) -> None:
        """Take over ``state`` before the first cycle. The loaded controllers must already be
        those of ``state``, in order (construct with them); ``files`` holds the coefficient set
        of every history entry by sha256. ValueError, with nothing changed, if the state does
        not fit this runtime."""
        if self._started or self.cycle:
            raise ValueError("a supervisor's state is restored before its first cycle")
        loaded = [(s.name, s.coeffs.sha256) for s in self._slots]
        if loaded != [(c.name, c.sha256) for c in state.controllers]:
            raise ValueError(f"the loaded controllers {loaded} are not the state's")
        try:
            active, modes = self._restored_assignment(state), self._restored_modes(state)
            history = [(h.name, None if h.previous is None else self._restored_slot(h.previous, files))
                       for h in state.history]
            setpoints = [(self.io.input_index(name), value) for name, value in state.setpoints]
            manual = [(self.io.output_index(name), value) for name, value in state.manual]
        except KeyError as exc:  # a loop, input or file this runtime does not have
            raise ValueError(str(exc).strip("'\"")) from None
        self._check_undriven(active)
        self._check_restored_values(active, modes, manual, setpoints)
        np.copyto(self.active, active)
        self._initial_outputs()
        self.modes[:] = modes
        np.copyto(self.manual, self.u)
        for j, value in manual:
            self.manual[j] = value  # the operator's value: a restart does not move a MANUAL loop
        for i, value in setpoints:
            self.setpoints[i] = value
        self._history.clear()
        self._history.extend(history)
        self._restart_bookkeeping()

    def _check_restored_values(self, active: np.ndarray, modes: np.ndarray, manual, setpoints) -> None:
        """A state file is checked as the commands it stands for would be: values finite and in
        their signal's range, and no loop in AUTO or FALLBACK without a controller driving it
        (the file's digest has no key: whoever can write the directory can write it)."""
        for j, value in manual:
            lo, hi = self.io.output_range[j]
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{self.io.outputs[j]}: manual value {value!r} outside its range [{lo}, {hi}]")
        for i, value in setpoints:
            lo, hi = self.io.input_range[i]
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{self.io.inputs[i]}: setpoint {value!r} outside its range [{lo}, {hi}]")
        for j in np.flatnonzero(active < 0):
            if modes[j] in (int(LoopMode.AUTO), int(LoopMode.FALLBACK)):
                raise ValueError(f"{self.io.outputs[j]}: {LoopMode(int(modes[j])).name} but no controller drives it")

    def _restart_bookkeeping(self) -> None:
        """Detection, limits and sources for the assignment just restored."""
        self._detector = FaultDetector(self.io, self.config, self.u)
        self._edge_uids = ()
        self._update_limits()
        self._refresh_sources()
        np.copyto(self._source, self._source_now)
        self._plan_sources.fill(-99)  # forces the next plan

    def _restored_assignment(self, state: SupervisorState) -> np.ndarray:
        active = np.full(len(self.io.outputs), -1, dtype=np.intp)
        for s, record in enumerate(state.controllers):
            for loop in record.drives:
                j = self.io.output_index(loop)
                if j not in self._slots[s].row or active[j] >= 0:
                    raise ValueError(f"{record.name} cannot drive {loop}: it does not bind it, or another does")
                active[j] = s
        return active

    def _restored_modes(self, state: SupervisorState) -> np.ndarray:
        modes = self.modes.copy()
        for loop, name in state.modes:
            if name not in LoopMode.__members__:
                raise ValueError(f"{loop}: unknown mode {name!r}")
            modes[self.io.output_index(loop)] = int(LoopMode[name])
        return modes

    def _restored_slot(self, record: ControllerRecord, files: Mapping[str, CoefficientSet]) -> ControllerSlot:
        coeffs = with_source(files[record.sha256], record.source)
        self.check_deployable(record.name, coeffs)
        return ControllerSlot(next(self._uids), record.name, coeffs, make_kernel(coeffs), self.io)


def _finite(a: np.ndarray) -> bool:
    """Every value finite (for a few, a finite Python sum says so; numpy's sum could warn on
    inf - inf outside np.errstate, its isfinite never does)."""
    return math.isfinite(sum(a.tolist())) if len(a) <= 16 else bool(np.isfinite(a).all())


def with_source(coeffs: CoefficientSet, source: str) -> CoefficientSet:
    """``coeffs`` as loaded from ``source`` (one file deployed under two names has two)."""
    return coeffs if coeffs.source == source else replace(coeffs, source=source)


def _record(slot: ControllerSlot, drives: tuple[str, ...]) -> ControllerRecord:
    return ControllerRecord(slot.name, slot.coeffs.sha256, slot.coeffs.source, drives, slot.document)
