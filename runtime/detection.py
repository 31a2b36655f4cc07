"""Per-cycle fault detection on inputs and actuators, allocation-free.

Detection latency, in runtime cycles after the cycle in which the fault first shows on the
bus (tested in tests/runtime/test_detection.py):

============================  ==========================================================
SENSOR_TIMEOUT                ``timeout_cycles`` (the receiver's count of silent cycles)
INTEGRITY                     0: the cycle in which the ``integrity_errors``-th bad frame
                              within ``integrity_window`` cycles arrives; cleared when the
                              window holds no bad frame
OUT_OF_RANGE                  0: the cycle the implausible or non-finite value arrives
ACTUATOR_MISMATCH             ``mismatch_cycles`` after the actuator sticks: its feedback
                              disagrees from the next exchange on, and must go on
                              disagreeing for ``mismatch_cycles`` cycles
NUMERICAL                     0: the cycle the controller output is not finite (supervisor)
STALE                         ``stale_cycles - 1`` after the value stopped changing, at the
                              earliest (the outputs it drives must also have moved by
                              ``stale_output_move`` of their range meanwhile)
============================  ==========================================================

A frozen transmitter passes every integrity check; what gives it away is a measurement that
stays bit-identical, visibly off its setpoint, while the controller it feeds keeps moving the
actuator. At a true steady state both stand still, and a tight loop that holds its
measurement within a quantum of the setpoint while its actuator works is good control, not a
frozen sensor: neither fires the check.
"""

from __future__ import annotations

import numpy as np

from runtime._detect import DetectionPlan
from runtime.config import SupervisorConfig
from runtime.io_map import RuntimeIo
from runtime.modes import Fault

_TIMEOUT, _INTEGRITY, _RANGE = int(Fault.SENSOR_TIMEOUT), int(Fault.INTEGRITY), int(Fault.OUT_OF_RANGE)
_STALE = int(Fault.STALE)
_BITS = (_TIMEOUT, _INTEGRITY, _RANGE, _STALE)  # as the C cycle sets them; every bit but STALE makes a value unusable
# A frozen value this many DBC quanta off its setpoint is suspicious; closer, a tight loop holding
# its measurement within a few quanta while the actuator works looks the same (false alarms on
# the LMI designs at 2 quanta).
STALE_OFFSET_QUANTA = 5  # (STALE is advisory in the supervisor: an alarm, not a fallback)


class FaultDetector:
    """Input fault bits (per runtime input) and actuator mismatch (per output).

    Which inputs drive which outputs is a list of edges (input, output), not a p x m matrix, so
    the per-cycle work is linear in inputs, outputs and edges: :meth:`set_edges` names every
    pair any loaded controller could use, :meth:`set_fed` the pairs the assignment uses now.
    The per-cycle arithmetic runs in C (``runtime/_detect.c``) on the arrays held here; the
    vectors a cycle passes in must be 1-D numpy arrays of their exact length, float64 values
    and bool flags (strided views are fine): anything else is a ValueError, not a conversion."""

    def __init__(self, io: RuntimeIo, config: SupervisorConfig, u0: np.ndarray):
        p, m = len(io.inputs), len(io.outputs)
        det = config.detection
        lo, hi = io.input_range[:, 0].copy(), io.input_range[:, 1].copy()
        strict = np.ones(p, dtype=bool)  # DBC ends are themselves implausible
        for i, name in enumerate(io.inputs):
            if name in config.plausible:
                lo[i], hi[i] = config.plausible[name]
                strict[i] = False
        self._p, self._m = p, m
        self._config = det
        self._lo_in = np.where(strict, np.nextafter(lo, np.inf), lo)
        self._hi_in = np.where(strict, np.nextafter(hi, -np.inf), hi)
        self._ring = np.zeros((det.integrity_window, p), dtype=np.int8)
        self._ring_sum = np.zeros(p, dtype=np.int64)
        self._latched = np.zeros(p, dtype=bool)
        self.input_bits = np.zeros(p, dtype=np.int64)  # Fault bits per input this cycle
        self.input_bad = np.zeros(p, dtype=bool)  # the value must not be used this cycle
        self.any_bits = False  # some input has a fault bit this cycle
        self.any_bad = False  # some input is bad this cycle
        span = io.output_range[:, 1] - io.output_range[:, 0]
        # An output without feedback never mismatches: an infinite tolerance says so in the
        # comparison itself (NaN feedback compares False either way).
        self._tol = np.array([
            (config.policy(name).mismatch_tolerance or 0.01 * span[j]) if io.feedback[j] is not None else np.inf
            for j, name in enumerate(io.outputs)
        ], dtype=float).reshape(m)
        self._count = np.zeros(m, dtype=np.int64)
        # The commands of the last two cycles, as rows of one array; row ``state[1]`` holds
        # cycle k-1's, the other k-2's.
        self._hist = np.vstack([u0, u0]).astype(float).reshape(2, m)
        self.mismatch = np.zeros(m, dtype=bool)
        self.any_mismatch = False
        self.span = span.copy()  # output span the travel is judged against (supervisor: u_max - u_min)
        self._last_y = np.full(p, np.nan)
        self._unchanged = np.zeros(p, dtype=np.int64)
        self._travel = np.zeros(p)
        quantum = io.input_quantum if io.input_quantum is not None else np.zeros(p)
        self._min_offset = (STALE_OFFSET_QUANTA * quantum).astype(float)
        self._state = np.zeros(2, dtype=np.int64)  # ring position, newest row of the commands
        # Edges (input, output), sorted by input: output travel / span since the input last changed.
        self._edge_in = np.zeros(0, dtype=np.intp)
        self._edge_out = np.zeros(0, dtype=np.intp)
        self._moved = np.zeros(0)
        self._fed = np.zeros(0)  # 1.0 where the assignment uses the edge, else 0.0
        self._starts = np.zeros(0, dtype=np.intp)  # first edge of each input that has edges
        self._with_edges = np.zeros(0, dtype=np.intp)  # those inputs
        self._plan = self._new_plan()

    def _new_plan(self) -> DetectionPlan:
        """The C cycle bound to this detector's arrays (again whenever an array is replaced)."""
        det = self._config
        arrays = {"lo_in": self._lo_in, "hi_in": self._hi_in, "ring": self._ring, "ring_sum": self._ring_sum,
                  "latched": self._latched, "input_bits": self.input_bits, "input_bad": self.input_bad,
                  "last_y": self._last_y, "unchanged": self._unchanged, "min_offset": self._min_offset,
                  "travel": self._travel, "edge_in": self._edge_in, "edge_out": self._edge_out,
                  "moved": self._moved, "fed": self._fed, "starts": self._starts, "with_edges": self._with_edges,
                  "tol": self._tol, "count": self._count, "hist": self._hist, "mismatch": self.mismatch,
                  "span": self.span, "state": self._state}
        return DetectionPlan(self._p, self._m, det.integrity_window, det.integrity_errors, det.stale_cycles,
                             float(det.stale_output_move), det.mismatch_cycles, _BITS, arrays)

    def set_edges(self, edge_in: np.ndarray, edge_out: np.ndarray) -> None:
        """Every (input, output) pair a loaded controller depends on (rare: at start and when the
        loaded set changes). The travel of a pair kept carries over; a new pair starts at 0."""
        edge_in, edge_out = np.asarray(edge_in, dtype=np.intp), np.asarray(edge_out, dtype=np.intp)
        if edge_in.shape != edge_out.shape or edge_in.ndim != 1:
            raise ValueError(f"edges: {edge_in.shape} inputs against {edge_out.shape} outputs")
        if len(edge_in) and not (0 <= edge_in.min() and edge_in.max() < self._p
                                 and 0 <= edge_out.min() and edge_out.max() < self._m):
            raise ValueError(f"edges: an input outside 0..{self._p - 1} or an output outside 0..{self._m - 1}")
        order = np.lexsort((edge_out, edge_in))
        edge_in, edge_out = edge_in[order], edge_out[order]
        old = dict(zip(zip(self._edge_in.tolist(), self._edge_out.tolist()), self._moved.tolist()))
        self._moved = np.array([old.get(pair, 0.0) for pair in zip(edge_in.tolist(), edge_out.tolist())],
                               dtype=float).reshape(len(edge_in))
        self._edge_in, self._edge_out = np.ascontiguousarray(edge_in), np.ascontiguousarray(edge_out)
        n = len(edge_in)
        self._fed = np.zeros(n)
        first = np.ones(n, dtype=bool)
        first[1:] = edge_in[1:] != edge_in[:-1]
        self._starts = np.flatnonzero(first).astype(np.intp)
        self._with_edges = np.ascontiguousarray(edge_in[self._starts])
        self._plan = self._new_plan()

    def set_fed(self, fed_in: np.ndarray, fed_out: np.ndarray) -> None:
        """The (input, output) pairs the current assignment uses; each must be an edge."""
        self._fed.fill(0.0)
        if len(fed_in):
            keys = self._edge_in * self._m + self._edge_out
            self._fed[np.searchsorted(keys, np.asarray(fed_in) * self._m + np.asarray(fed_out))] = 1.0

    def inputs(self, y: np.ndarray, valid: np.ndarray, integrity_now: np.ndarray, timeout: np.ndarray,
               setpoints: np.ndarray) -> None:
        """Update the input fault bits from this cycle's read: timeout (invalid or timed out),
        integrity bursts (latched from the ``integrity_errors``-th bad frame in
        ``integrity_window`` cycles until the window holds none), range (a valid value outside
        the plausible range, the DBC ends excluded, or NaN) and stale (bit-identical for
        ``stale_cycles`` while the outputs it drives travelled ``stale_output_move`` of their
        span, and at least :data:`STALE_OFFSET_QUANTA` quanta off its setpoint). STALE is
        advisory: a suspected frozen value is still used (no zero-error substitution)."""
        flags = self._plan.inputs(y, valid, integrity_now, timeout, setpoints)
        self.any_bits, self.any_bad = bool(flags & 1), bool(flags & 2)

    def actuators(self, fb: np.ndarray, fb_valid: np.ndarray) -> None:
        """Compare feedback with the last two commands (transport may lag by a cycle): a valid
        feedback further than its tolerance from both, ``mismatch_cycles`` cycles in a row."""
        self.any_mismatch = bool(self._plan.actuators(fb, fb_valid))

    def record_applied(self, u: np.ndarray) -> None:
        """The outputs applied this cycle: the history the next feedback is compared with, and
        each edge's travel since its input last changed."""
        self._plan.record_applied(u)
