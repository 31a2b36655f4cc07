"""The fault detector's compiled cycle (runtime/_detect.c) against the rules written out plainly.

(The compiled cycle replaced a numpy formulation; the two were compared bit for bit on random
streams when it did. The reference here is independent of both.)

The reference below is the detector's documented rules, one value at a time in Python floats:
timeout, integrity bursts in a ring, range, stale (unchanged while the fed outputs travelled,
off its setpoint) and actuator mismatch against the last two commands. Random streams with
NaN, infinities, range ends, invalid and late values, corrupted frames and sticking actuators
must give the same bits, flags and travel, exactly: both do the same IEEE operations.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.database import load_database
from runtime._detect import DetectionPlan
from runtime.config import DetectionConfig, SupervisorConfig
from runtime.detection import STALE_OFFSET_QUANTA, FaultDetector
from runtime.io_map import runtime_io
from runtime.modes import Fault

CONFIG = SupervisorConfig(detection=DetectionConfig(integrity_errors=2, integrity_window=4, mismatch_cycles=2,
                                                    stale_cycles=3, stale_output_move=0.01))


class Reference:
    """The detection rules, value by value."""

    def __init__(self, det: FaultDetector, io, u0: np.ndarray, edges: list[tuple[int, int]], fed: set):
        c = CONFIG.detection
        self.p, self.m, self.c = len(io.inputs), len(io.outputs), c
        self.lo, self.hi = det._lo_in.tolist(), det._hi_in.tolist()
        self.tol, self.span = det._tol.tolist(), det.span.tolist()
        self.min_offset = det._min_offset.tolist()
        self.ring = [[0] * self.p for _ in range(c.integrity_window)]
        self.pos, self.latched = 0, [False] * self.p
        self.last_y, self.unchanged = [math.nan] * self.p, [0] * self.p
        self.edges, self.fed = sorted(edges), fed
        self.moved = {e: 0.0 for e in self.edges}
        self.hist, self.count = [u0.tolist(), u0.tolist()], [0] * self.m  # [k-1, k-2]

    def inputs(self, y, valid, now, timeout, sp) -> list[int]:
        c, bits = self.c, []
        self.ring[self.pos] = [int(f) for f in now]
        self.pos = (self.pos + 1) % c.integrity_window
        for i in range(self.p):
            b = int(Fault.SENSOR_TIMEOUT) if (not valid[i] or timeout[i]) else 0
            total = sum(row[i] for row in self.ring)
            self.latched[i] = (self.latched[i] or total >= c.integrity_errors) and total > 0
            b |= int(Fault.INTEGRITY) if self.latched[i] else 0
            b |= int(Fault.OUT_OF_RANGE) if valid[i] and not (self.lo[i] <= y[i] <= self.hi[i]) else 0
            same = y[i] == self.last_y[i] and valid[i]
            self.unchanged[i] = self.unchanged[i] + 1 if same else 0
            self.last_y[i] = y[i]
            bits.append(b)
        for (i, j) in self.edges:
            self.moved[(i, j)] *= 1.0 if self.unchanged[i] else 0.0
        for i in range(self.p):
            travels = [self.moved[e] * (1.0 if e in self.fed else 0.0) for e in self.edges if e[0] == i]
            travel = 0.0 if not travels else (math.nan if any(map(math.isnan, travels)) else max(travels))
            if (self.unchanged[i] >= c.stale_cycles - 1 and travel >= c.stale_output_move
                    and abs(y[i] - sp[i]) >= self.min_offset[i]):
                bits[i] |= int(Fault.STALE)
        return bits

    def actuators(self, fb, fb_valid) -> list[bool]:
        out = []
        for j in range(self.m):
            d = [abs(fb[j] - row[j]) for row in self.hist]
            dist = math.nan if any(map(math.isnan, d)) else min(d)
            self.count[j] = self.count[j] + 1 if (dist > self.tol[j] and fb_valid[j]) else 0
            out.append(self.count[j] >= self.c.mismatch_cycles)
        return out

    def record_applied(self, u) -> None:
        for (i, j) in self.edges:
            self.moved[(i, j)] += abs(u[j] - self.hist[0][j]) / self.span[j]
        self.hist = [list(u), self.hist[0]]


@pytest.fixture(scope="module")
def io():
    return runtime_io(load_database())


def _values(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Mostly last cycle's values (so values freeze), some moved, some at the range ends or not numbers."""
    y = np.where(rng.random(len(lo)) < 0.5, last, rng.uniform(lo, hi))
    odd = rng.random(len(lo))
    y[odd < 0.05] = np.nan
    y[(odd >= 0.05) & (odd < 0.08)] = np.inf
    y[(odd >= 0.08) & (odd < 0.12)] = lo[(odd >= 0.08) & (odd < 0.12)]
    return y


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_compiled_detector_follows_the_rules_exactly_on_hostile_streams(io, seed):
    rng = np.random.default_rng(seed)
    p, m = len(io.inputs), len(io.outputs)
    u0 = rng.uniform(io.output_range[:, 0], io.output_range[:, 1])
    det = FaultDetector(io, CONFIG, u0)
    edges = sorted({(int(rng.integers(p)), int(rng.integers(m))) for _ in range(2 * p)})
    fed = {e for e in edges if rng.random() < 0.7}
    det.set_edges(np.array([e[0] for e in edges]), np.array([e[1] for e in edges]))
    det.set_fed(np.array([e[0] for e in sorted(fed)], dtype=np.intp), np.array([e[1] for e in sorted(fed)], dtype=np.intp))
    ref = Reference(det, io, u0, edges, fed)
    lo, hi = io.input_range[:, 0], io.input_range[:, 1]
    sp = rng.uniform(lo, hi)
    y, u = sp.copy(), u0.copy()
    strided = np.zeros(2 * p)  # the caller's vectors may be views with a stride
    for cycle in range(60):
        if cycle == 30:  # a deployment changes the edges: the travel of the pairs kept carries over
            edges = sorted(e for e in edges if rng.random() < 0.6)
            fed = {e for e in fed if e in edges}
            det.set_edges(np.array([e[0] for e in edges], dtype=np.intp), np.array([e[1] for e in edges], dtype=np.intp))
            det.set_fed(np.array([e[0] for e in sorted(fed)], dtype=np.intp),
                        np.array([e[1] for e in sorted(fed)], dtype=np.intp))
            ref.edges, ref.fed = edges, fed
            ref.moved = {e: ref.moved[e] for e in edges}
        y = _values(rng, lo, hi, y)
        valid, now, timeout = rng.random(p) < 0.9, rng.random(p) < 0.15, rng.random(p) < 0.05
        fb = u + rng.normal(0, 1, m) * (rng.random(m) < 0.3)
        fb[rng.random(m) < 0.05] = np.nan
        fb_valid = rng.random(m) < 0.9
        strided[::2] = y
        det.inputs(strided[::2], valid, now, timeout, sp)
        det.actuators(fb, fb_valid)
        bits = ref.inputs(y.tolist(), valid.tolist(), now.tolist(), timeout.tolist(), sp.tolist())
        assert det.input_bits.tolist() == bits
        assert det.input_bad.tolist() == [bool(b & ~int(Fault.STALE)) for b in bits]
        assert (det.any_bits, det.any_bad) == (any(bits), any(b & ~int(Fault.STALE) for b in bits))
        mismatch = ref.actuators(fb.tolist(), fb_valid.tolist())
        assert det.mismatch.tolist() == mismatch
        assert det.any_mismatch == any(mismatch)
        u = np.clip(u + rng.normal(0, 0.05, m) * (io.output_range[:, 1] - io.output_range[:, 0]),
                    io.output_range[:, 0], io.output_range[:, 1])
        det.record_applied(u)
        ref.record_applied(u.tolist())
        assert det._moved.tolist() == [ref.moved[e] for e in edges]


def test_a_frozen_value_off_its_setpoint_while_its_output_travels_is_stale(io):
    p, m = len(io.inputs), len(io.outputs)
    u0 = (io.output_range[:, 0] + io.output_range[:, 1]) / 2
    det = FaultDetector(io, CONFIG, u0)
    det.set_edges(np.arange(min(p, m)), np.arange(min(p, m)))
    det.set_fed(np.arange(min(p, m)), np.arange(min(p, m)))
    sp = (io.input_range[:, 0] + io.input_range[:, 1]) / 2
    y = sp + 10 * STALE_OFFSET_QUANTA * io.input_quantum
    ok, none = np.ones(p, dtype=bool), np.zeros(p, dtype=bool)
    u = u0.copy()
    for _ in range(CONFIG.detection.stale_cycles):
        det.inputs(y, ok, none, none, sp)
        u = u + 0.02 * det.span  # 2 % of the span a cycle
        det.record_applied(u)
    assert all(b == int(Fault.STALE) for b in det.input_bits[:min(p, m)].tolist())
    assert det.any_bits and not det.any_bad  # advisory: still used


def test_the_plan_refuses_arrays_of_the_wrong_kind_naming_them(io):
    det = FaultDetector(io, CONFIG, np.zeros(len(io.outputs)))
    arrays = {name: getattr(det, attr) for name, attr in (("lo_in", "_lo_in"),)}
    with pytest.raises(ValueError, match="no array"):
        DetectionPlan(len(io.inputs), len(io.outputs), 4, 2, 3, 0.01, 2, (1, 2, 4, 64),
                      dict(arrays, edge_in=det._edge_in, starts=det._starts))
    det._lo_in = det._lo_in.astype(np.float32)
    with pytest.raises(ValueError, match="lo_in"):
        det._new_plan()


def test_the_plan_refuses_edges_out_of_range(io):
    det = FaultDetector(io, CONFIG, np.zeros(len(io.outputs)))
    with pytest.raises(ValueError, match="edges"):
        det.set_edges(np.array([0]), np.array([len(io.outputs)]))
