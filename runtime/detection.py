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

from runtime.config import SupervisorConfig
from runtime.io_map import RuntimeIo
from runtime.modes import Fault

_TIMEOUT, _INTEGRITY, _RANGE = int(Fault.SENSOR_TIMEOUT), int(Fault.INTEGRITY), int(Fault.OUT_OF_RANGE)
_STALE = int(Fault.STALE)
_USABLE_MASK = ~_STALE  # the bits that make a value unusable
# A frozen value this many DBC quanta off its setpoint is suspicious; closer, a tight loop holding
# its measurement within a few quanta while the actuator works looks the same (false alarms on
# the LMI designs at 2 quanta).
STALE_OFFSET_QUANTA = 5  # (STALE is advisory in the supervisor: an alarm, not a fallback)


class FaultDetector:
    """Input fault bits (per runtime input) and actuator mismatch (per output).

    Which inputs drive which outputs is a list of edges (input, output), not a p x m matrix, so
    the per-cycle work is linear in inputs, outputs and edges: :meth:`set_edges` names every
    pair any loaded controller could use, :meth:`set_fed` the pairs the assignment uses now."""

    def __init__(self, io: RuntimeIo, config: SupervisorConfig, u0: np.ndarray):
        p, m = len(io.inputs), len(io.outputs)
        det = config.detection
        lo, hi = io.input_range[:, 0].copy(), io.input_range[:, 1].copy()
        strict = np.ones(p, dtype=bool)  # DBC ends are themselves implausible
        for i, name in enumerate(io.inputs):
            if name in config.plausible:
                lo[i], hi[i] = config.plausible[name]
                strict[i] = False
        self._lo_in = np.where(strict, np.nextafter(lo, np.inf), lo)
        self._hi_in = np.where(strict, np.nextafter(hi, -np.inf), hi)
        self._ring = np.zeros((det.integrity_window, p), dtype=np.int8)
        self._ring_sum = np.zeros(p, dtype=np.int64)
        self._ring_bad = 0  # bad frames in the whole ring (0: every row is zero)
        self._ring_pos = 0
        self._burst = det.integrity_errors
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
        ])
        self._mismatch_cycles = det.mismatch_cycles
        self._count = np.zeros(m, dtype=np.int64)
        # The commands of the last two cycles, as rows of one array (one subtraction compares the
        # feedback with both); row ``_newest`` holds cycle k-1's, the other k-2's.
        self._hist = np.vstack([u0, u0]).astype(float)
        self._rows = (self._hist[0], self._hist[1])
        self._newest = 0
        self._dist = np.zeros((2, m))
        self.mismatch = np.zeros(m, dtype=bool)
        self.any_mismatch = False
        self._d0 = np.zeros(m)
        self._off = np.zeros(m, dtype=bool)
        self.span = span.copy()  # output span the travel is judged against (supervisor: u_max - u_min)
        self._last_y = np.full(p, np.nan)
        self._unchanged = np.zeros(p, dtype=np.int64)
        self._stale_cycles = det.stale_cycles
        self._stale_move = det.stale_output_move
        # Edges (input, output), sorted by input: output travel / span since the input last changed.
        self._edge_in = np.zeros(0, dtype=np.intp)
        self._edge_out = np.zeros(0, dtype=np.intp)
        self._moved = np.zeros(0)
        self._fed = np.zeros(0)  # 1.0 where the assignment uses the edge, else 0.0
        self._moved_fed = np.zeros(0)
        self._edge_keep = np.zeros(0, dtype=bool)
        self._edge_step = np.zeros(0)
        self._starts = np.zeros(0, dtype=np.intp)  # first edge of each input that has edges
        self._with_edges = np.zeros(0, dtype=np.intp)  # those inputs
        self._step = np.zeros(m)
        self._a, self._b = np.zeros(p, dtype=bool), np.zeros(p, dtype=bool)
        self._n = np.zeros(p, dtype=np.int64)
        self._travel = np.zeros(p)
        self._off_sp = np.zeros(p)
        quantum = io.input_quantum if io.input_quantum is not None else np.zeros(p)
        self._min_offset = STALE_OFFSET_QUANTA * quantum
        # The bytes of an all-False (or all-zero int64) vector: comparing a vector's bytes with
        # them is the cheapest "any?" there is (no numpy call); other dtypes just compare unequal.
        self._none_p, self._none_m, self._zero_p = bytes(p), bytes(m), bytes(8 * p)
        self._all_p = b"\x01" * p

    def set_edges(self, edge_in: np.ndarray, edge_out: np.ndarray) -> None:
        """Every (input, output) pair a loaded controller depends on (rare: at start and when the
        loaded set changes). The travel of a pair kept carries over; a new pair starts at 0."""
        order = np.lexsort((edge_out, edge_in))
        edge_in, edge_out = np.asarray(edge_in, dtype=np.intp)[order], np.asarray(edge_out, dtype=np.intp)[order]
        old = dict(zip(zip(self._edge_in.tolist(), self._edge_out.tolist()), self._moved.tolist()))
        self._moved = np.array([old.get(pair, 0.0) for pair in zip(edge_in.tolist(), edge_out.tolist())])
        self._edge_in, self._edge_out = edge_in, edge_out
        n = len(edge_in)
        self._fed = np.zeros(n)
        self._moved_fed, self._edge_keep, self._edge_step = np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n)
        first = np.ones(n, dtype=bool)
        first[1:] = edge_in[1:] != edge_in[:-1]
        self._starts = np.flatnonzero(first)
        self._with_edges = edge_in[self._starts]

    def set_fed(self, fed_in: np.ndarray, fed_out: np.ndarray) -> None:
        """The (input, output) pairs the current assignment uses; each must be an edge."""
        self._fed.fill(0.0)
        if len(fed_in):
            keys = self._edge_in * len(self._step) + self._edge_out
            self._fed[np.searchsorted(keys, np.asarray(fed_in) * len(self._step) + np.asarray(fed_out))] = 1.0

    def inputs(self, y: np.ndarray, valid: np.ndarray, integrity_now: np.ndarray, timeout: np.ndarray,
               setpoints: np.ndarray) -> None:
        """Update the input fault bits from this cycle's read (every step into a buffer)."""
        bits, a, b, n = self.input_bits, self._a, self._b, self._n
        all_valid = valid.tobytes() == self._all_p
        if not all_valid or timeout.tobytes() != self._none_p:
            np.logical_not(valid, out=a)
            np.logical_or(a, timeout, out=a)
            np.multiply(a, _TIMEOUT, out=bits)
        elif self.any_bits:  # every value valid and in time: no timeout bit (already none otherwise)
            bits.fill(0)
        self._integrity(integrity_now)
        # Range: in range means lo_in <= y <= hi_in, the DBC ends themselves excluded where they
        # are the limits (precomputed with nextafter); NaN compares False, so it is out of range
        # too. Only valid values are judged: bad = valid and not in range.
        np.greater_equal(y, self._lo_in, out=a)
        np.less_equal(y, self._hi_in, out=b)
        np.logical_and(a, b, out=a)
        if all_valid:  # the usual cycle: every value is judged, so out of range is just "not in"
            if a.tobytes() != self._all_p:
                np.logical_not(a, out=a)
                np.multiply(a, _RANGE, out=n)
                np.bitwise_or(bits, n, out=bits)
        else:
            np.greater(valid, a, out=a)
            if a.tobytes() != self._none_p:
                np.multiply(a, _RANGE, out=n)
                np.bitwise_or(bits, n, out=bits)
        self._stale(y, valid, all_valid, setpoints)
        # STALE is advisory: a suspected frozen value is still used (no zero-error substitution).
        self.any_bits = bits.tobytes() != self._zero_p
        if self.any_bits:
            np.bitwise_and(bits, _USABLE_MASK, out=n)
            np.not_equal(n, 0, out=self.input_bad)
            self.any_bad = self.input_bad.tobytes() != self._none_p
        elif self.any_bad:
            self.input_bad.fill(False)
            self.any_bad = False

    def _integrity(self, integrity_now: np.ndarray) -> None:
        """Integrity bursts: a ring of the last W cycles' error flags per input; latched from the
        burst until the window holds no bad frame. A ring of zeros is left alone."""
        if self._ring_bad or integrity_now.tobytes() != self._none_p:
            now = np.count_nonzero(integrity_now)
            row = self._ring[self._ring_pos]
            self._ring_bad += now - int(np.count_nonzero(row))
            np.subtract(self._ring_sum, row, out=self._ring_sum)
            np.copyto(row, integrity_now)
            np.add(self._ring_sum, row, out=self._ring_sum)
            a, n = self._b, self._n
            np.greater_equal(self._ring_sum, self._burst, out=a)
            np.logical_or(self._latched, a, out=self._latched)
            np.greater(self._ring_sum, 0, out=a)
            np.logical_and(self._latched, a, out=self._latched)
            np.multiply(self._latched, _INTEGRITY, out=n)
            np.bitwise_or(self.input_bits, n, out=self.input_bits)
        self._ring_pos = (self._ring_pos + 1) % self._ring.shape[0]

    def _stale(self, y: np.ndarray, valid: np.ndarray, all_valid: bool, setpoints: np.ndarray) -> None:
        """Stale: unchanged (bit-identical) while the outputs it drives travelled."""
        a, b = self._a, self._b
        np.equal(y, self._last_y, out=a)
        if not all_valid:
            np.logical_and(a, valid, out=a)
        np.add(self._unchanged, 1, out=self._unchanged)
        np.multiply(self._unchanged, a, out=self._unchanged)
        if len(self._moved):
            a.take(self._edge_in, out=self._edge_keep)
            np.multiply(self._moved, self._edge_keep, out=self._moved)
        np.copyto(self._last_y, y)
        np.greater_equal(self._unchanged, self._stale_cycles - 1, out=a)
        if a.tobytes() == self._none_p or not len(self._moved):
            return  # nothing unchanged long enough (or nothing it could have moved)
        np.multiply(self._moved, self._fed, out=self._moved_fed)
        self._travel.fill(0.0)
        self._travel[self._with_edges] = np.maximum.reduceat(self._moved_fed, self._starts)
        np.greater_equal(self._travel, self._stale_move, out=b)
        np.logical_and(a, b, out=a)
        np.subtract(y, setpoints, out=self._off_sp)
        np.abs(self._off_sp, out=self._off_sp)
        np.greater_equal(self._off_sp, self._min_offset, out=b)  # NaN setpoint (none): False
        np.logical_and(a, b, out=a)
        np.multiply(a, _STALE, out=self._n)
        np.bitwise_or(self.input_bits, self._n, out=self.input_bits)

    def actuators(self, fb: np.ndarray, fb_valid: np.ndarray) -> None:
        """Compare feedback with the last two commands (transport may lag by a cycle)."""
        dist = self._dist
        np.subtract(fb, self._hist, out=dist)  # both rows at once
        np.abs(dist, out=dist)
        np.minimum(dist[0], dist[1], out=self._d0)
        np.greater(self._d0, self._tol, out=self._off)
        np.logical_and(self._off, fb_valid, out=self._off)
        np.add(self._count, 1, out=self._count)
        np.multiply(self._count, self._off, out=self._count)
        np.greater_equal(self._count, self._mismatch_cycles, out=self.mismatch)
        self.any_mismatch = self.mismatch.tobytes() != self._none_m

    def record_applied(self, u: np.ndarray) -> None:
        """The outputs applied this cycle: the history the next feedback is compared with, and
        each edge's travel since its input last changed."""
        newest = self._newest
        np.subtract(u, self._rows[newest], out=self._step)
        np.abs(self._step, out=self._step)
        np.divide(self._step, self.span, out=self._step)
        if len(self._moved):
            self._step.take(self._edge_out, out=self._edge_step)
            np.add(self._moved, self._edge_step, out=self._moved)
        # The older row takes this cycle's commands and becomes the newest: no shift copy.
        self._newest = 1 - newest
        np.copyto(self._rows[self._newest], u)
