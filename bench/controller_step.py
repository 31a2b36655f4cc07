"""Controller step cost against the obvious numpy and scipy versions.

Run ``python -m bench.controller_step [--quick] [--steps N] [--repeat R]``.

Two controllers:

- ``boiler PI``: the shipped baseline ``examples/boiler_pi.json`` (three decentralized PI
  loops, 3 states, 3 inputs, 3 outputs; block diagonal);
- ``MIMO 11x3x3``: a random stable controller with 11 states, 3 inputs and 3 outputs
  (``numpy.random.default_rng(SEED)``: standard normal ``A`` scaled to spectral radius 0.9,
  standard normal ``B``, ``C``, ``D`` times 0.01, ``Kaw`` from ``design.lti_emit.anti_windup_gain``),
  sealed and loaded through ``protocol.coefficients`` with the boiler's bindings and limits.

Implementations, each run over the same sequence of error (or measurement) vectors:

- ``obvious numpy`` (the baseline of every ratio): ``u = C @ x + D @ e; x = A @ x + B @ e``,
  a new array per operation, as one would first write it;
- ``obvious lfilter`` (boiler PI only): per loop, ``scipy.signal.lfilter(b, a, e[i:i+1], zi=zi)``
  on the loop's transfer function ``D + C / (z - 1)``, i.e. ``b = [D, C - D]``, ``a = [1, -1]``;
- ``numpy, stacked and preallocated``: the best pure-numpy realization (what ``LtiKernel`` ran
  before its step moved to C): one ``[[A, B], [C, D]]`` product and the anti-windup update,
  all with ``out=`` into preallocated buffers, about ten numpy calls per step;
- ``LtiKernel.step (output only)``: fieldloop's kernel without ``commit`` (the stacked
  product in C, ``runtime/_lti_step.c``; the state does not advance, so a lower bound, not a step);
- ``LtiKernel.step + commit``: the same plus the anti-windup state update, with the raw output
  applied (so the state equals the obvious version's, checked below);
- ``Supervisor.update``: the runtime's whole update of one cycle with this controller as its
  only one (``runtime.supervisor.Supervisor`` over ``runtime.io_map.runtime_io`` of the DBC:
  the command queue, fault detection on the 4 sensor inputs and the 3 actuator feedbacks,
  faults mapped onto loops, mode transitions, the controller step with invalid inputs at
  zero error, rate and absolute limits, rounding to the actuator grid, anti-windup commit,
  fault events), i.e. far more work than the obvious versions do. It is fed the measurements
  ``y = setpoint - e`` (the unbound header load at mid-range) and, as actuator feedback, the
  outputs it applied the cycle before (what a healthy actuator echoes).

Timing: ``time.perf_counter`` around a loop of N steps, best and median of R repeats, one
untimed pass first. The per-step figure includes the Python loop (about 0.03 us). The ratio
column is obvious-numpy time / this time (above 1: faster than the obvious version), from the
same run. Before timing, every implementation that computes the same thing is checked against
the obvious numpy version (max abs output difference, printed).

Then, in the same run: ``Supervisor.update`` against its whole job written the obvious numpy
way (:class:`ObviousSupervisor`: new arrays, masks, ``np.where``, for one controller under the
default policies; the same applied outputs, modes and fault bits, checked on the random sequence
and on a script of faults), the cost of single numpy calls on 3-element vectors, and
``Supervisor.update`` split into the steps it calls (each timed alone on a supervisor in the
steady state, times the number of calls per update counted by ``cProfile``).
"""

from __future__ import annotations

import copy
import cProfile
import json
import pstats
import statistics
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import scipy
import scipy.signal
from scipy.sparse.csgraph import connected_components

from bench.machine import command_line, header_lines, timing_args, warm_up
from protocol.coefficients import CoefficientSet, parse_coefficients, seal
from protocol.database import load_database
from runtime.config import SupervisorConfig
from runtime.detection import STALE_OFFSET_QUANTA
from runtime.io_map import RuntimeIo, runtime_io
from runtime.lti import LtiKernel
from runtime.modes import Fault, LoopMode
from runtime.supervisor import Supervisor

REPO = Path(__file__).resolve().parents[1]
BASELINE_FILE = REPO / "examples" / "boiler_pi.json"
SEED = 20261214
MIMO_STATES = 11
DEFAULT_STEPS, DEFAULT_REPEAT = 20_000, 7
QUICK_STEPS, QUICK_REPEAT = 500, 2
# Error scales per loop (drum level m, header MPa, steam degC): the size of a load-step transient.
ERROR_SCALE = np.array((0.01, 0.002, 1.0))
TARGET_RATIO = 10.0
NOISE_NOTE = (
    "Figures are noisy single-machine measurements (a shared 2 vCPU guest): repeated runs moved "
    "per-step times by up to 10 % (kernel) and 2x (Supervisor.update); compare ratios within one run, "
    "not microseconds across machines."
)


# --- the two controllers -------------------------------------------------------------------


def boiler_pi(db) -> CoefficientSet:
    from protocol.coefficients import load_coefficients

    return load_coefficients(BASELINE_FILE, db=db)


def mimo_controller(db, n: int = MIMO_STATES, seed: int = SEED) -> CoefficientSet:
    """The random stable n-state, 3-in, 3-out controller, as a loaded coefficient set."""
    from design.lti_emit import anti_windup_gain

    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 0.9 / float(np.max(np.abs(np.linalg.eigvals(A))))
    B = 0.01 * rng.standard_normal((n, 3))
    C = 0.01 * rng.standard_normal((3, n))
    D = 0.01 * rng.standard_normal((3, 3))
    Kaw, kaw_method = anti_windup_gain(A, B, C, D)
    document = json.loads(BASELINE_FILE.read_text(encoding="utf-8"))
    document = copy.deepcopy(document)
    document.pop("design_plant")  # a random controller, not the one the baseline's plant was designed with
    document["controller"] = {
        "A": A.tolist(), "B": B.tolist(), "C": C.tolist(), "D": D.tolist(), "Kaw": Kaw.tolist(),
        "declared_stable": True,
    }
    document["metadata"] = {
        "plant": "boiler_header",
        "method": "random-stable",
        "design": {"seed": seed, "states": n, "spectral_radius": 0.9, "scale": 0.01, "Kaw": kaw_method},
        "created": "bench.controller_step",
        "tool_version": "bench",
    }
    return parse_coefficients(seal(document), db=db, source=f"<random stable n={n} seed={seed}>")


# --- implementations: each returns (run(sequence) -> None, last output) ---------------------


def obvious_numpy(coeffs: CoefficientSet):
    c = coeffs.controller
    A, B, C, D = (np.array(m) for m in (c.A, c.B, c.C, c.D))
    state = {"x": np.zeros(A.shape[0]), "u": None}

    def run(errors: list[np.ndarray]) -> None:
        x = state["x"]
        for e in errors:
            u = C @ x + D @ e
            x = A @ x + B @ e
        state["x"], state["u"] = x, u

    return run, lambda: state["u"] + np.asarray(coeffs.u0)


def obvious_lfilter(coeffs: CoefficientSet):
    """Per-sample lfilter per SISO loop; only for a diagonal 1-state-per-loop PI."""
    c = coeffs.controller
    m = c.C.shape[0]
    if not (c.A.shape == (m, m) and all(np.count_nonzero(M - np.diag(np.diag(M))) == 0
                                        for M in (c.A, c.B, c.C, c.D))):
        raise ValueError("lfilter baseline needs one first-order section per loop (diagonal A, B, C, D)")
    # u_i = D_i e_i + C_i x_i, x_i+ = A_i x_i + B_i e_i  ->  (D z + (C B - D A)) / (z - A)
    bs = [np.array((c.D[i, i], c.C[i, i] * c.B[i, i] - c.D[i, i] * c.A[i, i])) for i in range(m)]
    As = [np.array((1.0, -c.A[i, i])) for i in range(m)]
    zis = [np.zeros(1) for _ in range(m)]
    out = np.zeros(m)
    lfilter = scipy.signal.lfilter

    def run(errors: list[np.ndarray]) -> None:
        for e in errors:
            for i in range(m):
                y, zis[i] = lfilter(bs[i], As[i], e[i:i + 1], zi=zis[i])
                out[i] = y[0]

    return run, lambda: out + np.asarray(coeffs.u0)


def numpy_stacked(coeffs: CoefficientSet):
    """The stacked product and the anti-windup update in numpy, into preallocated buffers."""
    c = coeffs.controller
    n, p, m = c.A.shape[0], c.B.shape[1], c.C.shape[0]
    M = np.ascontiguousarray(np.block([[c.A, c.B], [c.C, c.D]]))
    Kaw, u0 = np.ascontiguousarray(c.Kaw), np.array(coeffs.u0, dtype=float)
    z, w, u_raw, corr, delta = np.zeros(n + p), np.zeros(n + m), np.zeros(m), np.zeros(n), np.zeros(m)
    finite, not_finite = np.zeros(m, dtype=bool), np.zeros(m, dtype=bool)

    def run(errors: list[np.ndarray]) -> None:
        for e in errors:
            np.copyto(z[n:], e)
            np.dot(M, z, out=w)
            np.add(u0, w[n:], out=u_raw)
            u_applied = u_raw  # the raw output applied, as in the kernel rows
            np.subtract(u_applied, u_raw, out=delta)
            np.isfinite(delta, out=finite)
            np.logical_not(finite, out=not_finite)
            np.copyto(delta, 0.0, where=not_finite)
            np.dot(Kaw, delta, out=corr)
            np.add(w[:n], corr, out=z[:n])

    return run, lambda: u_raw.copy()


def kernel_step(coeffs: CoefficientSet):
    kernel = LtiKernel(coeffs)
    step, zero = kernel.step, np.zeros(kernel.n_inputs)

    def run(errors: list[np.ndarray]) -> None:
        for e in errors:
            step(zero, e)  # y = 0, r = e: the kernel's error is e

    return run, lambda: kernel._u_raw.copy()


def kernel_step_commit(coeffs: CoefficientSet):
    kernel = LtiKernel(coeffs)
    step, commit, zero = kernel.step, kernel.commit, np.zeros(kernel.n_inputs)

    def run(errors: list[np.ndarray]) -> None:
        for e in errors:
            commit(step(zero, e))  # the raw output applied: no anti-windup correction

    return run, lambda: kernel._u_raw.copy()


def supervisor_update(coeffs: CoefficientSet, rio: RuntimeIo):
    """The runtime's whole cycle update with ``coeffs`` as its only controller."""
    sup = Supervisor(rio, {"main": coeffs})
    p, m = len(rio.inputs), len(rio.outputs)
    valid, no_flags, fb_valid = np.ones(p, dtype=bool), np.zeros(p, dtype=bool), np.ones(m, dtype=bool)
    update, applied = sup.update, sup.u  # the applied-output buffer doubles as the feedback

    def run(measurements: list[np.ndarray]) -> None:
        for k, y in enumerate(measurements):
            update(k, y, valid, no_flags, no_flags, applied, fb_valid)

    return run, lambda: sup.u.copy()


_TIMEOUT, _INTEGRITY, _RANGE = int(Fault.SENSOR_TIMEOUT), int(Fault.INTEGRITY), int(Fault.OUT_OF_RANGE)
_MISMATCH, _NUMERICAL, _STALE = int(Fault.ACTUATOR_MISMATCH), int(Fault.NUMERICAL), int(Fault.STALE)
_AUTO, _FALLBACK = int(LoopMode.AUTO), int(LoopMode.FALLBACK)


class ObviousSupervisor:
    """``Supervisor.update``'s job for one LTI controller, written the obvious numpy way.

    New arrays every cycle, boolean masks and ``np.where``; the same rules as
    ``runtime.supervisor`` and ``runtime.detection`` under the default configuration: every
    runtime output bound by the controller, no operator commands, FALLBACK holds the output
    and recovers automatically after the clean interval, DBC range ends implausible, STALE an
    advisory bit (no fallback, but the value is not used), the first cycle starts from the
    actuator feedback. A
    benchmark baseline, checked against the real supervisor by :func:`check_whole_update`.
    """

    def __init__(self, coeffs: CoefficientSet, rio: RuntimeIo, config: SupervisorConfig = SupervisorConfig()):
        c = coeffs.controller
        self.A, self.B, self.C, self.D, self.Kaw = (np.array(M) for M in (c.A, c.B, c.C, c.D, c.Kaw))
        self.in_idx = np.array([rio.input_index(b.signal) for b in coeffs.inputs])
        out_idx = np.array([rio.output_index(b.signal) for b in coeffs.outputs])
        if sorted(out_idx.tolist()) != list(range(len(rio.outputs))):
            raise ValueError("the obvious supervisor needs the controller to bind every runtime output")
        order = np.argsort(out_idx)  # controller outputs in runtime order
        self.C, self.D, self.Kaw = self.C[order], self.D[order], self.Kaw[:, order]
        self.u0, self.u_min, self.u_max, self.du = (np.array(v)[order] for v in
                                                    (coeffs.u0, coeffs.u_min, coeffs.u_max, coeffs.du_max))
        self.sp = np.array(coeffs.setpoints)
        self.sp_all = np.full(len(rio.inputs), np.nan)  # per runtime input; NaN: no controller reads it
        self.sp_all[self.in_idx] = self.sp
        quantum = rio.input_quantum if rio.input_quantum is not None else np.zeros(len(rio.inputs))
        self.stale_offset = STALE_OFFSET_QUANTA * quantum
        self.C_pinv = np.linalg.pinv(self.C)
        self.dep = self._dependency()[order]  # m x p_c
        p = len(rio.inputs)
        self.feeds = np.zeros((p, len(out_idx)), dtype=bool)  # runtime input i drives loop j
        self.feeds[self.in_idx] = self.dep.T
        shares_input = self.dep.astype(int) @ self.dep.T.astype(int) > 0
        feeds_state = (np.abs(self.C) > 0).astype(int)
        shares_state = feeds_state @ feeds_state.T > 0
        _, labels = connected_components(shares_input | shares_state, directed=False)  # the groups
        self.same_group = labels[:, None] == labels[None, :]
        self.lo, self.hi = rio.input_range[:, 0], rio.input_range[:, 1]
        span = rio.output_range[:, 1] - rio.output_range[:, 0]
        self.tol = 0.01 * span
        self.has_fb = np.array([f is not None for f in rio.feedback])
        self.span = self.u_max - self.u_min
        self.q, self.off = rio.output_grid
        self.det = config.detection
        self.clean_cycles = config.policy(rio.outputs[0]).clean_cycles
        m = len(out_idx)
        self.x = np.zeros(self.A.shape[0])
        self.u = self.u0.copy()
        self.hist = [self.u.copy(), self.u.copy()]
        self.ring = np.zeros((self.det.integrity_window, p), dtype=bool)
        self.latched = np.zeros(p, dtype=bool)
        self.last_y = np.full(p, np.nan)
        self.unchanged = np.zeros(p, dtype=int)
        self.moved = np.zeros((p, m))
        self.count = np.zeros(m, dtype=int)
        self.modes = np.full(m, _AUTO)
        self.was_auto = np.ones(m, dtype=bool)
        self.faults = np.zeros(m, dtype=int)
        self.reported = np.zeros(m, dtype=int)
        self.clean = np.zeros(m, dtype=int)
        self.events: list[str] = []
        self.started = False

    def _dependency(self) -> np.ndarray:
        """Output j depends on input i: through D, or through a state that input reaches."""
        n = self.A.shape[0]
        reach = np.abs(self.B) > 0
        for _ in range(n):
            reach = reach | ((np.abs(self.A) > 0).astype(int) @ reach.astype(int) > 0)
        through = ((np.abs(self.C) > 0).astype(int) @ reach.astype(int) > 0) if n else np.zeros(self.D.shape, bool)
        return (np.abs(self.D) > 0) | through

    def update(self, k, y, valid, integrity, timeout, fb, fb_valid) -> np.ndarray:
        if not self.started:  # start from where the actuators are, aligned to it
            self.started = True
            has = fb_valid & np.isfinite(fb)
            if has.any():
                self.u = np.where(has, np.clip(fb, self.u_min, self.u_max), self.u)
                self.was_auto = np.zeros_like(self.was_auto)
                self.moved = self.moved + np.abs(self.u - self.hist[0]) / self.span
                self.hist = [self.u.copy(), self.u.copy()]
        # Detection on the inputs: timeout, integrity burst, range, stale.
        bits = np.where(timeout | ~valid, _TIMEOUT, 0)
        self.ring = np.roll(self.ring, 1, axis=0)
        self.ring[0] = integrity
        window = self.ring.sum(axis=0)
        self.latched = (self.latched | (window >= self.det.integrity_errors)) & (window > 0)
        bits = bits | np.where(self.latched, _INTEGRITY, 0)
        with np.errstate(invalid="ignore"):
            bad_value = (~np.isfinite(y) | (y <= self.lo) | (y >= self.hi)) & valid
        bits = bits | np.where(bad_value, _RANGE, 0)
        same = (y == self.last_y) & valid
        self.unchanged = np.where(same, self.unchanged + 1, 0)
        self.moved = np.where(same[:, None], self.moved, 0.0)
        self.last_y = y.copy()
        travel = np.where(self.feeds, self.moved, 0.0).max(axis=1)
        with np.errstate(invalid="ignore"):
            off_setpoint = np.abs(y - self.sp_all) >= self.stale_offset  # NaN setpoint: False
        stale = (self.unchanged >= self.det.stale_cycles - 1) & (travel >= self.det.stale_output_move) & off_setpoint
        bits = bits | np.where(stale, _STALE, 0)
        input_bad = (bits & ~_STALE) != 0  # STALE is advisory: the value is still used
        # Detection on the actuators: feedback against the last two commands.
        off = np.minimum(np.abs(fb - self.hist[0]), np.abs(fb - self.hist[1])) > self.tol
        self.count = np.where(off & fb_valid & self.has_fb, self.count + 1, 0)
        mismatch = self.count >= self.det.mismatch_cycles
        # Faults per loop, through the controller's dependency pattern.
        loop_bits = np.bitwise_or.reduce(np.where(self.dep, bits[self.in_idx], 0), axis=1)
        faults = (self.faults & _NUMERICAL) | loop_bits | np.where(mismatch, _MISMATCH, 0)
        blocking = (faults & ~(int(Fault.SAFE_MOVE) | _STALE)) != 0  # SAFE_MOVE and STALE are advisory
        self.clean = np.where(blocking, 0, self.clean + 1)
        self.faults = faults
        self._report(k)
        # Mode transitions, group-wise: a fault in AUTO falls back, a clean group recovers.
        group_fault = (self.same_group & (blocking & (self.modes == _AUTO))[None, :]).any(axis=1)
        self.modes = np.where(group_fault & (self.modes == _AUTO), _FALLBACK, self.modes)
        # As runtime.supervisor does it: a group comes back when every member has been clean for
        # the interval and the group is healthy now.
        group_ok = ~(self.same_group & (blocking | mismatch)[None, :]).any(axis=1)
        not_clean = self.clean < self.clean_cycles
        all_clean = ~(self.same_group & not_clean[None, :]).any(axis=1)
        recover = all_clean & group_ok & (self.modes == _FALLBACK)
        self.modes = np.where(recover, _AUTO, self.modes)
        # The controller: invalid inputs at zero error, a poisoned state restarted.
        e = np.where(input_bad[self.in_idx], 0.0, self.sp - y[self.in_idx])
        bad_x = ~np.isfinite(self.x)
        poisoned = (np.abs(self.C[:, bad_x]) > 0).any(axis=1)
        self.x = np.where(bad_x, 0.0, self.x)
        with np.errstate(over="ignore", invalid="ignore"):
            auto = self.modes == _AUTO
            if (auto & ~self.was_auto).any():  # back in AUTO: start from the applied output
                self.x = self.x + self.C_pinv @ (self.u - (self.u0 + self.C @ self.x + self.D @ e))
            raw = self.u0 + self.C @ self.x + self.D @ e
            numerical = ~np.isfinite(raw) | poisoned
            self.faults = np.where(numerical, self.faults | _NUMERICAL, self.faults & ~_NUMERICAL)
            self.clean = np.where(numerical, 0, self.clean)
            group_num = (self.same_group & (numerical & auto)[None, :]).any(axis=1)
            self.modes = np.where(group_num & auto, _FALLBACK, self.modes)
            # The applied output: the controller's in AUTO, else held; limited, on the grid.
            auto = self.modes == _AUTO
            desired = np.where(auto & np.isfinite(raw), raw, self.u)
            desired = np.clip(np.clip(desired, self.u - self.du, self.u + self.du), self.u_min, self.u_max)
            u = np.rint((desired - self.off) / self.q) * self.q + self.off
            delta = u - raw
            self.x = self.A @ self.x + self.B @ e + self.Kaw @ np.where(np.isfinite(delta), delta, 0.0)
        self._report(k)
        self.moved = self.moved + np.abs(u - self.hist[0]) / self.span
        self.hist = [u, self.hist[0]]
        self.was_auto = auto
        self.u = u
        return u

    def _report(self, k: int) -> None:
        for j in np.flatnonzero(self.faults != self.reported):
            self.events.append(f"{k}: loop {j} faults {'+'.join(Fault.names(int(self.faults[j])))}")
        self.reported = self.faults.copy()


def obvious_numpy_update(coeffs: CoefficientSet, rio: RuntimeIo):
    """:class:`ObviousSupervisor` fed like :func:`supervisor_update`."""
    sup = ObviousSupervisor(coeffs, rio)
    p, m = len(rio.inputs), len(rio.outputs)
    valid, no_flags, fb_valid = np.ones(p, dtype=bool), np.zeros(p, dtype=bool), np.ones(m, dtype=bool)

    def run(measurements: list[np.ndarray]) -> None:
        for k, y in enumerate(measurements):
            sup.update(k, y, valid, no_flags, no_flags, sup.u, fb_valid)

    return run, lambda: sup.u.copy()


def measurements_for(coeffs: CoefficientSet, rio: RuntimeIo, errors: list[np.ndarray]) -> list[np.ndarray]:
    """What Supervisor.update takes: every runtime input, the bound ones at y = setpoint - e,
    the others (the header load) at mid-range (made before the timing)."""
    base = rio.input_range.mean(axis=1)
    idx = [rio.input_index(b.signal) for b in coeffs.inputs]
    setpoints = np.array(coeffs.setpoints)
    out = []
    for e in errors:
        y = base.copy()
        y[idx] = setpoints - e
        out.append(y)
    return out


def fault_script(coeffs: CoefficientSet, rio: RuntimeIo, cycles: int = 120) -> list[tuple]:
    """Cycle inputs (y, valid, integrity, timeout, stuck) that walk the fault paths: a
    timeout, a non-finite value, an integrity burst, a stuck actuator and a recovery after
    each, then a transmitter frozen off its setpoint (STALE); the feedback echoes the applied output, except the first actuator's while ``stuck``
    (then it reads zero). NUMERICAL needs a poisoned controller state and is not scripted."""
    errors = error_sequence(cycles, len(coeffs.inputs), seed=SEED + 3)
    ys = measurements_for(coeffs, rio, errors)
    p = len(rio.inputs)
    script = []
    for k, y in enumerate(ys):
        valid, integrity = np.ones(p, dtype=bool), np.zeros(p, dtype=bool)
        if 5 <= k < 9:
            valid[0] = False  # the first input times out for 4 cycles
        if k == 25:
            y[1] = np.nan  # a failed transmitter
        if k in (40, 41, 43):
            integrity[2] = True  # three bad frames within the window
        stuck = 60 <= k < 66  # the first actuator ignores its commands
        if 80 <= k < 110:
            y[0] = coeffs.setpoints[0] - 0.05  # the first transmitter frozen off its setpoint: STALE
        script.append((y, valid, integrity, ~valid, stuck))
    return script


def check_whole_update(coeffs: CoefficientSet, rio: RuntimeIo) -> dict:
    """The obvious supervisor against the real one: largest applied-output difference, and
    whether modes and fault bits agree on every cycle, on the random sequence and the script."""
    check = measurements_for(coeffs, rio, error_sequence(200, len(coeffs.inputs), seed=SEED + 2))
    p, m = len(rio.inputs), len(rio.outputs)
    ok, no, fb_ok = np.ones(p, dtype=bool), np.zeros(p, dtype=bool), np.ones(m, dtype=bool)
    script = [(y, ok, no, no, False) for y in check] + fault_script(coeffs, rio)
    real, obvious = Supervisor(rio, {"main": coeffs}), ObviousSupervisor(coeffs, rio)
    diff, same_status, seen = 0.0, True, 0
    for k, (y, valid, integrity, timeout, stuck) in enumerate(script):
        outs = []
        for sup in (real, obvious):
            fb = sup.u.copy()
            if stuck:
                fb[0] = 0.0
            outs.append(sup.update(k, y, valid, integrity, timeout, fb, fb_ok).copy())
        diff = max(diff, float(np.max(np.abs(outs[0] - outs[1]))))
        same_status &= bool(np.array_equal(real.modes, obvious.modes) and np.array_equal(real.faults, obvious.faults))
        seen |= int(np.bitwise_or.reduce(real.faults))
    return {"max_abs_diff": diff, "same_modes_and_faults": same_status, "fault_bits_seen": seen}


# --- measurement ----------------------------------------------------------------------------


def error_sequence(steps: int, p: int, seed: int = SEED + 1) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    scale = ERROR_SCALE[:p] if p <= ERROR_SCALE.size else np.ones(p)
    return [np.ascontiguousarray(row) for row in rng.standard_normal((steps, p)) * scale]


def time_per_step(run: Callable[[list], None], errors: list[np.ndarray], repeat: int) -> tuple[float, float]:
    """(best, median) seconds per step over ``repeat`` timed passes, after one untimed pass."""
    run(errors)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        run(errors)
        times.append((time.perf_counter() - t0) / len(errors))
    return min(times), statistics.median(times)


def check_against_obvious(coeffs: CoefficientSet, factory, steps: int = 200) -> float:
    """Max abs difference of the outputs after ``steps`` steps from zero state."""
    errors = error_sequence(steps, len(coeffs.inputs), seed=SEED + 2)
    ref_run, ref_u = obvious_numpy(coeffs)
    ref_run(errors)
    run, u = factory(coeffs)
    run(errors)
    return float(np.max(np.abs(u() - ref_u())))


def measure(db, steps: int, repeat: int) -> list[dict]:
    cases = [("boiler PI", boiler_pi(db)), (f"MIMO {MIMO_STATES}x3x3", mimo_controller(db))]
    rows = []
    rio = runtime_io(db)
    for name, coeffs in cases:
        errors = error_sequence(steps, len(coeffs.inputs))
        ys = measurements_for(coeffs, rio, errors)
        impls: list[tuple[str, Callable, list]] = [("obvious numpy", obvious_numpy, errors)]
        if name == "boiler PI":
            impls.append(("obvious lfilter", obvious_lfilter, errors))
        impls += [
            ("numpy, stacked and preallocated", numpy_stacked, errors),
            ("LtiKernel.step (output only)", kernel_step, errors),
            ("LtiKernel.step + commit", kernel_step_commit, errors),
            ("Supervisor.update", lambda c: supervisor_update(c, rio), ys),
        ]
        case_rows = []
        for label, factory, sequence in impls:
            comparable = sequence is errors and factory is not kernel_step  # step alone never advances x
            diff = check_against_obvious(coeffs, factory) if comparable else None
            run, _ = factory(coeffs)
            best, median = time_per_step(run, sequence, repeat)
            case_rows.append({
                "controller": name,
                "states": coeffs.controller.n_states,
                "implementation": label,
                "us_best": best * 1e6,
                "us_median": median * 1e6,
                "max_abs_diff": diff,
            })
        base = case_rows[0]["us_best"]
        lf = next((r["us_best"] for r in case_rows if r["implementation"] == "obvious lfilter"), None)
        for r in case_rows:
            r["ratio_numpy"] = base / r["us_best"]
            r["ratio_lfilter"] = lf / r["us_best"] if lf is not None else None
        rows += case_rows
    return rows


# --- why: the cost of one numpy call, and where Supervisor.update spends its time -------------


def _per_call_us(fn: Callable[[], object], number: int, repeat: int = 5) -> float:
    fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best * 1e6


def call_costs(number: int) -> list[tuple[str, float]]:
    """Best-of-5 cost of single calls on 3-element vectors (what a small controller is made of)."""
    from runtime.modes import Fault

    a, b, o = np.array([0.1, 0.2, 0.3]), np.array([1.0, 2.0, 3.0]), np.zeros(3)
    M, z = np.ones((3, 6)), np.ones(6)
    mask, flags = np.zeros(3, dtype=bool), np.zeros(3, dtype=np.int16)
    dep, hit = np.eye(3, dtype=bool), np.zeros((3, 3), dtype=bool)
    fa, fb = 0.1, 1.0

    def errstate():
        with np.errstate(over="ignore", invalid="ignore"):
            pass

    cases = [
        ("Python floats: a * b + a (for scale)", lambda: fa * fb + fa),
        ("np.add(a, b, out=o)", lambda: np.add(a, b, out=o)),
        ("a + b (allocates)", lambda: a + b),
        ("M @ z, 3x6 (allocates)", lambda: M @ z),
        ("np.dot(M, z, out=o), 3x6", lambda: np.dot(M, z, out=o)),
        ("np.isfinite(a, out=mask)", lambda: np.isfinite(a, out=mask)),
        ("np.copyto(o, 0.0, where=mask)", lambda: np.copyto(o, 0.0, where=mask)),
        ("np.maximum(a, b, out=o)", lambda: np.maximum(a, b, out=o)),
        ("np.clip(a, b, b, out=o)", lambda: np.clip(a, b, b, out=o)),
        ("mask.all()", lambda: mask.all()),
        ("with np.errstate(...): pass", errstate),
        ("np.logical_and(dep, mask) + np.any(axis=1)",
         lambda: (np.logical_and(dep, mask, out=hit), np.any(hit, axis=1, out=mask))),
        ("np.matmul(dep, mask, out=mask2) (bool)", lambda: np.matmul(dep, mask, out=hit[0])),
        ("np.bitwise_or(f, 2, out=f, where=mask)", lambda: np.bitwise_or(flags, 2, out=flags, where=mask)),
        ("np.bitwise_or(f, Fault.INTEGRITY, ...) (IntFlag)",
         lambda: np.bitwise_or(flags, Fault.INTEGRITY, out=flags, where=mask)),
    ]
    return [(label, _per_call_us(fn, number)) for label, fn in cases]


def _steady_supervisor(db):
    """The boiler PI supervisor after 50 healthy cycles, and the arguments of one more."""
    coeffs = boiler_pi(db)
    rio = runtime_io(db)
    sup = Supervisor(rio, {"main": coeffs})
    (y,) = measurements_for(coeffs, rio, [np.zeros(len(coeffs.inputs))])
    p, m = len(rio.inputs), len(rio.outputs)
    args = (y, np.ones(p, dtype=bool), np.zeros(p, dtype=bool), np.zeros(p, dtype=bool), sup.u, np.ones(m, dtype=bool))
    for k in range(50):
        sup.update(k, *args)
    return sup, args


def _calls_per_update(sup, args, cycles: int = 200) -> dict[str, float]:
    """Function name -> calls made directly by Supervisor.update per update (cProfile counts)."""
    profiler = cProfile.Profile()
    profiler.enable()
    for k in range(cycles):
        sup.update(k, *args)
    profiler.disable()
    code = Supervisor.update.__code__
    key = (code.co_filename, code.co_firstlineno, code.co_name)
    counts: dict[str, float] = {}
    for (_, _, name), (_, _, _, _, callers) in pstats.Stats(profiler).stats.items():
        if key in callers:
            counts[name] = counts.get(name, 0.0) + callers[key][1] / cycles
    return counts


def update_split(db, number: int) -> list[dict]:
    """Supervisor.update on the boiler PI split into the steps it calls, each timed alone.

    The steps are private methods of the supervisor, its detector and its kernel, timed while
    they exist under these names; a callee of ``update`` not listed here is reported untimed,
    and what the timed steps do not cover is the ``rest`` row."""
    sup, args = _steady_supervisor(db)
    y, ok, no, _, fb, fb_ok = args
    det = getattr(sup, "_detector", None)
    slots = getattr(sup, "_slots", None)
    kernel = slots[0].kernel if slots else None

    def errstate():
        with np.errstate(over="ignore", invalid="ignore"):
            pass

    # (label, callee names as cProfile sees them, the step alone or None, nested under the previous)
    steps = [
        ("command queue (_drain_inbox)", ("_drain_inbox",), lambda: sup._drain_inbox(0), False),
        ("detection: inputs (timeout, integrity window, range, stale)", ("inputs",),
         lambda: det.inputs(y, ok, no, no, sup.setpoints), False),
        ("detection: actuator feedback (mismatch)", ("actuators",), lambda: det.actuators(fb, fb_ok), False),
        ("input faults -> loops (_map_faults)", ("_map_faults",), sup._map_faults, False),
        ("fault events (_report_faults)", ("_report_faults",), lambda: sup._report_faults(0), False),
        ("mode transitions (_fault_transitions)", ("_fault_transitions",), lambda: sup._fault_transitions(0), False),
        ("loop sources (_refresh_sources)", ("_refresh_sources",), sup._refresh_sources, False),
        ("np.errstate (enter + exit)", ("__enter__",), errstate, False),
        ("controllers, their faults, the outputs (_control)", ("_control",), lambda: sup._control(0, y, False), False),
        ("controllers (_run_controllers)", (), lambda: sup._run_controllers(y, False), True),
        ("  of which kernel.repair (finite-state check)", (), lambda: kernel.repair(slots[0].poisoned), True),
        ("  of which kernel.step (stacked product, + u0)", (), lambda: kernel.step(slots[0].y, slots[0].r), True),
        ("numerical faults (_numerical_faults)", (), lambda: sup._numerical_faults(0), True),
        ("outputs: sources, limits, grid, commit (_compose)", (), sup._compose, True),
        ("  of which kernel.commit (anti-windup correction)", (), lambda: kernel.commit(sup.u), True),
        ("np.copyto of the sources", ("copyto",), lambda: np.copyto(sup._source, sup._source_now), False),
        ("detection: record the applied output (record_applied)", ("record_applied",), lambda: det.record_applied(sup.u), False),
    ]
    calls = _calls_per_update(sup, args)
    whole = _per_call_us(lambda: sup.update(0, *args), number)
    rows = [{"part": "Supervisor.update, whole", "calls": 1.0, "us_per_call": whole, "us_per_update": whole}]
    covered, timed = 0.0, set()
    for label, names, fn, nested in steps:
        n = 1.0 if nested else sum(calls.get(name, 0.0) for name in names)
        if n == 0.0:
            continue  # not called by this version of update
        try:
            per = _per_call_us(fn, number)
        except (AttributeError, TypeError, IndexError):  # a private name that no longer exists
            continue
        timed.update(names)
        rows.append({"part": label, "calls": None if nested else n, "us_per_call": per, "us_per_update": per * n})
        if not nested:
            covered += per * n
    for name, n in sorted(calls.items()):
        if name not in timed and name not in ("__init__", "__exit__"):  # errstate's are in its row
            rows.append({"part": f"not timed alone: {name}", "calls": n, "us_per_call": None, "us_per_update": None})
    whole = min(whole, _per_call_us(lambda: sup.update(0, *args), number))  # before and after the parts
    rows[0].update(us_per_call=whole, us_per_update=whole)
    rows.append({"part": "rest: call glue, attribute look-ups, interleaving", "calls": None, "us_per_call": None,
                 "us_per_update": whole - covered})
    return rows


def whole_update(db, steps: int, repeat: int) -> list[dict]:
    """Supervisor.update against the same job written the obvious numpy way, same inputs."""
    rows = []
    rio = runtime_io(db)
    for name, coeffs in (("boiler PI", boiler_pi(db)), (f"MIMO {MIMO_STATES}x3x3", mimo_controller(db))):
        ys = measurements_for(coeffs, rio, error_sequence(steps, len(coeffs.inputs)))
        check = check_whole_update(coeffs, rio)
        if not check["same_modes_and_faults"] or check["max_abs_diff"] > 0.0:
            # Not the same job: a comparison of times would mean nothing.
            raise RuntimeError(f"{name}: ObviousSupervisor disagrees with Supervisor.update ({check}); "
                               "update it to the supervisor's current rules")
        times = [time_per_step(factory(coeffs, rio)[0], ys, repeat) for factory in (obvious_numpy_update, supervisor_update)]
        (base, base_med), (best, med) = times
        rows.append({"controller": name, "obvious_us": base * 1e6, "obvious_median_us": base_med * 1e6,
                     "supervisor_us": best * 1e6, "supervisor_median_us": med * 1e6, "ratio": base / best, **check})
    return rows


def format_table(rows: list[dict]) -> str:
    lines = [
        "| controller | states | implementation | us/step best | us/step median | obvious numpy / this "
        "| obvious lfilter / this | max abs diff vs numpy |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lf = f"{r['ratio_lfilter']:.2f}" if r["ratio_lfilter"] is not None else "n/a"
        diff = "baseline" if r["implementation"] == "obvious numpy" else (
            f"{r['max_abs_diff']:.1e}" if r["max_abs_diff"] is not None else "n/a")
        ratio = "1 (baseline)" if r["implementation"] == "obvious numpy" else f"{r['ratio_numpy']:.2f}"
        lines.append(
            f"| {r['controller']} | {r['states']} | {r['implementation']} | {r['us_best']:.2f} | "
            f"{r['us_median']:.2f} | {ratio} | {lf} | {diff} |"
        )
    return "\n".join(lines)


def parse_args(argv=None):
    return timing_args("python -m bench.controller_step", __doc__.splitlines()[0], "steps",
                       (QUICK_STEPS, QUICK_REPEAT), (DEFAULT_STEPS, DEFAULT_REPEAT), argv)


def main(argv=None, out=None) -> tuple[list[dict], list[dict], list[dict]]:
    """Run the benchmark, print the report, return (per-step rows, whole-update rows, split rows)."""
    out = out or sys.stdout
    args = parse_args(argv)
    for line in header_lines("Controller step: fieldloop against the obvious numpy / lfilter versions",
                             command_line("bench.controller_step", argv)):
        print(line, file=out)
    print(f"{args.steps} steps per pass, best and median of {args.repeat} passes after one untimed pass; "
          f"random stable controller seed {SEED}", file=out)
    db = load_database()
    warm_up(0.1 if args.quick else 0.5)
    rows = measure(db, args.steps, args.repeat)
    print(file=out)
    print(format_table(rows), file=out)
    print(file=out)
    print("us/step: wall time per step (Python loop included); obvious numpy / this: the baseline's best "
          "time over this row's best time, same run (above 1 = faster than the obvious version); "
          "max abs diff: outputs after 200 steps from zero state against the obvious numpy version (n/a: "
          "step alone does not advance the state; Supervisor.update also detects, limits and rounds).", file=out)
    for name in dict.fromkeys(r["controller"] for r in rows):
        step = next(r for r in rows if r["controller"] == name and r["implementation"] == "LtiKernel.step + commit")
        verdict = "meets" if step["ratio_numpy"] >= TARGET_RATIO else "misses"
        print(f"target: {name}: LtiKernel.step + commit runs at {step['ratio_numpy']:.2f}x the speed of "
              f"the obvious numpy version; {verdict} the {TARGET_RATIO:g}x target", file=out)
    print(file=out)
    print("The whole update: Supervisor.update against its job (command queue, input and actuator fault "
          "detection, faults per loop, mode transitions, controller step, limits, holds, rounding, anti-windup, "
          "fault events) written the obvious numpy way (ObviousSupervisor); checked first on 200 random cycles "
          "and a 120-cycle fault script (timeout, non-finite value, integrity burst, stuck actuator, recoveries, "
          "frozen transmitter):", file=out)
    print(file=out)
    print("| controller | obvious numpy whole update us best | median | Supervisor.update us best | median | "
          "obvious / Supervisor | max abs u diff (320 cycles) | same modes and fault bits |", file=out)
    print("|---|---|---|---|---|---|---|---|", file=out)
    whole = whole_update(db, args.steps, args.repeat)
    for r in whole:
        print(f"| {r['controller']} | {r['obvious_us']:.2f} | {r['obvious_median_us']:.2f} | {r['supervisor_us']:.2f} | "
              f"{r['supervisor_median_us']:.2f} | {r['ratio']:.2f} | {r['max_abs_diff']:.1e} | "
              f"{'yes' if r['same_modes_and_faults'] else 'NO'} (fault bits seen: "
              f"{'+'.join(Fault.names(r['fault_bits_seen'])) or 'none'}) |", file=out)
    number = 2000 if args.quick else 20000
    print(file=out)
    print("Why: single calls on 3-element vectors (best of 5 x "
          f"{number}; each figure includes a lambda call, about the 'Python floats' row), and "
          "Supervisor.update (boiler PI, steady state) split into the steps it calls, each timed alone, times "
          "its calls per update (counted by cProfile):", file=out)
    print(file=out)
    print("| call | us |", file=out)
    print("|---|---|", file=out)
    for label, us in call_costs(number):
        print(f"| {label} | {us:.3f} |", file=out)
    print(file=out)
    split = update_split(db, number)
    whole_us = split[0]["us_per_update"]
    print("| Supervisor.update step (boiler PI) | calls per update | us per call | us per update | share |", file=out)
    print("|---|---|---|---|---|", file=out)
    for r in split:
        calls = "" if r["calls"] is None else f"{r['calls']:g}"
        per = "" if r["us_per_call"] is None else f"{r['us_per_call']:.2f}"
        total = "" if r["us_per_update"] is None else f"{r['us_per_update']:.2f}"
        share = "" if r["us_per_update"] is None else f"{100 * r['us_per_update'] / whole_us:.0f} %"
        print(f"| {r['part']} | {calls} | {per} | {total} | {share} |", file=out)
    print(file=out)
    print(NOISE_NOTE, file=out)
    return rows, whole, split


if __name__ == "__main__":
    main()
