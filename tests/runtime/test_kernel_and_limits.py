"""The LTI kernel, the output limits and the per-loop hold, as the supervisor applies them.

What was tested on the single-controller ``LoopCore`` before the supervisor replaced it,
restated against :class:`LtiKernel` and :class:`Supervisor` (which applies the limits).
"""

import numpy as np
import pytest

from protocol.coefficients import parse_coefficients, seal
from runtime.config import DetectionConfig, SupervisorConfig
from runtime.io_map import RuntimeIo, runtime_io
from runtime.lti import LtiKernel
from runtime.modes import Fault, LoopMode
from runtime.supervisor import Deployment, Supervisor

HEADER_LOAD = 438.5  # kpph, the plant's operating point: an in-range value for the 4th input
PI_QUANTUM = 1e-4  # actuator grid of the one-loop test runtime


def _pi_doc(Kp=2.0, Ti=30.0, Ts=6.0, kaw=True, u_max=10.0, du_max=100.0):
    ki = Kp * Ts / Ti
    d = Kp + ki
    return seal({
        "format": "fieldloop.coeffs/1", "kind": "lti", "Ts": Ts,
        "controller": {"A": [[1.0]], "B": [[1.0]], "C": [[ki]], "D": [[d]],
                       "Kaw": [[1.0 / d if kaw else 0.5 / d]], "declared_stable": False},
        "operating_point": {"u0": [0.0], "y0": [0.0], "setpoints": [1.0]},
        "limits": {"u_min": [-u_max], "u_max": [u_max], "du_max": [du_max]},
        "bindings": {"inputs": [{"name": "y", "signal": "M.Y"}], "outputs": [{"name": "u", "signal": "M.U"}]},
        "metadata": {"plant": "test", "method": "pid", "design": {}, "created": "2026-12-14T00:00:00+00:00",
                     "tool_version": "test"},
    })


def _pi_io() -> RuntimeIo:
    """A one-input, one-output runtime for the PI of :func:`_pi_doc` (no DBC, no feedback)."""
    return RuntimeIo(
        inputs=("M.Y",), outputs=("M.U",), feedback=(None,),
        input_range=np.array([[-100.0, 100.0]]), output_range=np.array([[-100.0, 100.0]]),
        output_grid=(np.array([PI_QUANTUM]), np.array([0.0])),
    )


class Loop:
    """A supervisor with healthy bus flags: ``step(y)`` runs one cycle, ``step(y, valid=...)``
    marks inputs invalid (timed out) for that cycle."""

    def __init__(self, rio: RuntimeIo, coeffs, config: SupervisorConfig = SupervisorConfig()):
        self.rio = rio
        self.sup = Supervisor(rio, {"main": coeffs}, config)
        p, m = len(rio.inputs), len(rio.outputs)
        self.no = np.zeros(p, dtype=bool)
        self.fb, self.fb_valid = np.zeros(m), np.zeros(m, dtype=bool)
        self.k = 0

    def step(self, y, valid=None) -> np.ndarray:
        valid = np.ones(len(y), dtype=bool) if valid is None else valid
        u = self.sup.update(self.k, np.asarray(y, dtype=float), valid, self.no, ~valid, self.fb, self.fb_valid)
        self.k += 1
        return u


def _boiler_loop(db, coeffs) -> Loop:
    return Loop(runtime_io(db), coeffs)


def _at(coeffs, offsets=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The boiler runtime's 4 inputs: the 3 bound measurements at setpoint - offsets, and the load."""
    return np.append(np.array(coeffs.setpoints) - np.asarray(offsets), HEADER_LOAD)


def _installed_kernel(loop: Loop, coeffs) -> LtiKernel:
    """Replace the supervisor's "main" kernel with one the test can reach (a deployment)."""
    kernel = LtiKernel(coeffs)
    loop.sup.submit(Deployment("main", coeffs, kernel))
    return kernel


# --- the kernel --------------------------------------------------------------------------


def test_kernel_step_is_the_state_space_equation(baseline_coeffs):
    k = LtiKernel(baseline_coeffs)
    c = baseline_coeffs.controller
    rng = np.random.default_rng(1)
    x = np.zeros(c.A.shape[0])
    for _ in range(20):
        e = rng.normal(size=3)
        r = rng.normal(size=3)
        u = k.step(r - e, r).copy()  # error r - y = e
        assert u == pytest.approx(baseline_coeffs.u0 + c.C @ x + c.D @ e)
        k.commit(u)  # unclamped: no anti-windup correction
        x = c.A @ x + c.B @ e
        assert k.state == pytest.approx(x)


def test_kernel_step_does_not_advance_the_state(baseline_coeffs):
    k = LtiKernel(baseline_coeffs)
    y, r = np.array([0.9, 6.3, 499.0]), np.array(baseline_coeffs.setpoints)
    first = k.step(y, r).copy()
    assert k.step(y, r) == pytest.approx(first) and not k.state.any()


def test_without_anti_windup_the_integrator_winds_up_and_the_loader_refuses_it():
    # The anti-windup tests below can fail: committing the raw value (no clamp feedback) lets
    # the state grow without bound, and a file with no anti-windup path is refused.
    doc = _pi_doc(u_max=1.0)
    doc["controller"]["Kaw"] = [[0.0]]
    with pytest.raises(ValueError, match="Kaw"):
        parse_coefficients(seal(doc))
    kernel = LtiKernel(parse_coefficients(_pi_doc(u_max=1.0)))
    for _ in range(500):
        kernel.commit(kernel.step(np.array([0.0]), np.array([1.0])).copy())
    assert kernel.step(np.array([1.0]), np.array([1.0]))[0] > 100.0


def test_anti_windup_conditions_the_state_to_the_clamped_output():
    kernel = LtiKernel(parse_coefficients(_pi_doc(u_max=1.0)))
    for _ in range(500):
        raw = kernel.step(np.array([0.0]), np.array([1.0]))
        kernel.commit(np.minimum(raw, 1.0))  # what the limits applied
    # Conditioned state: at zero error the raw output is just u_max, not hundreds.
    assert kernel.step(np.array([1.0]), np.array([1.0]))[0] == pytest.approx(1.0, abs=1e-6)


def test_a_committed_held_output_pulls_the_state_toward_it_at_the_tracking_rate(baseline_coeffs):
    # Standby tracking: committing an output the kernel did not produce conditions the state
    # at the rate of A - Kaw C, Ti / (Ti + Ts) per cycle for a PI (Ti 60 s, Ts 6 s here).
    kernel = LtiKernel(baseline_coeffs)
    sp = np.array(baseline_coeffs.setpoints)
    held = kernel.step(sp - np.array([0.02, 0.002, 2.0]), sp).copy()
    first_gap = abs(kernel.step(sp, sp)[1] - held[1])
    for _ in range(50):
        kernel.step(sp, sp)
        kernel.commit(held)
    gap = abs(kernel.step(sp, sp)[1] - held[1])
    rate = 60.0 / 66.0
    assert gap <= first_gap * rate**50 * 1.01
    assert gap < 0.01 * first_gap


def test_repair_restarts_only_the_poisoned_state_and_names_the_outputs_it_feeds(baseline_coeffs):
    kernel = LtiKernel(baseline_coeffs)
    kernel.reset(np.array([np.inf, 0.25, -0.5]))
    poisoned = np.zeros(3, dtype=bool)
    assert kernel.repair(poisoned)
    assert poisoned.tolist() == [True, False, False]
    assert kernel.state.tolist() == [0.0, 0.25, -0.5]
    assert not kernel.repair(poisoned)  # healthy: nothing to do (poisoned is read only after a repair)


def test_a_state_the_commit_overflows_is_repaired_on_the_next_cycle(baseline_coeffs):
    kernel = LtiKernel(baseline_coeffs)
    sp = np.array(baseline_coeffs.setpoints)
    poisoned = np.zeros(3, dtype=bool)
    kernel.step(sp, sp)
    kernel.commit(np.array(baseline_coeffs.u0))
    assert not kernel.repair(poisoned)  # finite after the commit: nothing to look at
    raw = kernel.step(sp, sp).copy()
    kernel.commit(raw + np.array([0.0, 0.0, 1e307]))  # an anti-windup correction (Kaw 81) that overflows in C
    assert not np.all(np.isfinite(kernel.state))
    assert kernel.repair(poisoned) and poisoned.tolist() == [False, False, True]
    assert np.all(np.isfinite(kernel.state))


def test_a_non_finite_raw_output_adds_no_anti_windup_correction(baseline_coeffs):
    # A NaN times a zero of Kaw would otherwise poison every state through the product.
    kernel = LtiKernel(baseline_coeffs)
    kernel.reset(np.array([0.1, 0.2, 0.3]))
    sp = np.array(baseline_coeffs.setpoints)
    raw = kernel.step(sp, sp).copy()
    applied = raw.copy()
    applied[0] = np.nan
    kernel.commit(applied)
    assert np.all(np.isfinite(kernel.state))
    assert kernel.state == pytest.approx([0.1, 0.2, 0.3])


# --- the limits --------------------------------------------------------------------------


def test_the_supervisor_moves_the_output_by_at_most_du_max_a_cycle():
    loop = Loop(_pi_io(), parse_coefficients(_pi_doc(u_max=10.0, du_max=0.25)))
    u = [loop.step([0.0])[0] for _ in range(6)]  # error 1: raw 2.4 and rising
    assert np.diff([0.0] + u) == pytest.approx([0.25] * 6, abs=1e-12)


def test_the_supervisor_clamps_the_output_to_its_absolute_limits():
    loop = Loop(_pi_io(), parse_coefficients(_pi_doc(u_max=1.0)))
    for _ in range(5):
        u = loop.step([50.0])  # error -49: raw far below the limit
    assert u[0] == -1.0


def test_anti_windup_lets_the_output_leave_the_limit_the_cycle_the_error_reverses():
    # 500 cycles clamped at u_max = 1 with error 1; a wound-up integrator (state ~ 500) would
    # keep the output at the limit for hundreds of cycles. Conditioned, the state gives
    # u_max at zero error, so an error of -0.5 gives 1 - 2.4 * 0.5 = -0.2 at once.
    # A measurement frozen for 500 cycles off its setpoint while its output travels is what
    # STALE flags (and a flagged value is not used); switched off here: a scripted constant,
    # not a failed transmitter.
    no_stale = SupervisorConfig(detection=DetectionConfig(stale_cycles=10_000))
    loop = Loop(_pi_io(), parse_coefficients(_pi_doc(u_max=1.0)), no_stale)
    for _ in range(500):
        u = loop.step([0.0])
    assert u[0] == 1.0
    assert loop.step([1.5])[0] == pytest.approx(-0.2, abs=PI_QUANTUM)


def test_applied_outputs_lie_on_the_actuator_grid(db, baseline_coeffs):
    loop = _boiler_loop(db, baseline_coeffs)
    scale, offset = loop.rio.output_grid
    for _ in range(3):
        u = loop.step(_at(baseline_coeffs, (0.0123, 0.0123, 0.0123)))
        assert np.allclose(np.rint((u - offset) / scale) * scale + offset, u, rtol=0, atol=1e-12)


# --- the per-loop hold on invalid inputs and numerical faults ----------------------------


@pytest.mark.parametrize("i", [0, 1, 2])
def test_an_invalid_input_holds_only_its_own_loop_and_flags_it(db, baseline_coeffs, i):
    # The PI baseline is decentralized: loop j depends on input j alone.
    loop = _boiler_loop(db, baseline_coeffs)
    y = _at(baseline_coeffs, (0.01, 0.001, 1.0))
    held = loop.step(y).copy()
    valid = np.ones(4, dtype=bool)
    valid[i] = False
    u = loop.step(y, valid)
    others = [j for j in range(3) if j != i]
    assert u[i] == held[i]
    assert loop.sup.modes[i] == LoopMode.FALLBACK and loop.sup.faults[i] == Fault.SENSOR_TIMEOUT
    assert all(loop.sup.modes[j] == LoopMode.AUTO and loop.sup.faults[j] == 0 for j in others)


def test_an_invalid_input_no_controller_reads_holds_no_loop(db, baseline_coeffs):
    loop = _boiler_loop(db, baseline_coeffs)
    loop.step(_at(baseline_coeffs))
    loop.step(_at(baseline_coeffs), np.array([True, True, True, False]))  # HeaderLoad timed out
    assert (loop.sup.modes == LoopMode.AUTO).all() and not loop.sup.faults.any()


def test_a_held_loop_returns_to_auto_from_its_held_output(db, baseline_coeffs):
    # Held in FALLBACK, the controller keeps tracking the applied output, and the return is
    # aligned: the first output back in AUTO is the held one (on the grid, to the bit).
    loop = _boiler_loop(db, baseline_coeffs)
    for _ in range(5):
        loop.step(_at(baseline_coeffs, (0.02, 0.002, 2.0)))
    bad = np.array([True, False, True, True])
    held = loop.step(_at(baseline_coeffs), bad)[1]
    for _ in range(3):
        assert loop.step(_at(baseline_coeffs), bad)[1] == held
    back = None
    for _ in range(20):  # recovery after the policy's clean interval
        u = loop.step(_at(baseline_coeffs))
        if loop.sup.modes[1] == LoopMode.AUTO:
            back = u[1]
            break
        assert u[1] == held
    assert back == held


def test_a_non_finite_measurement_holds_its_loop_as_out_of_range(db, baseline_coeffs):
    loop = _boiler_loop(db, baseline_coeffs)
    kernel = _installed_kernel(loop, baseline_coeffs)
    before = loop.step(_at(baseline_coeffs)).copy()
    y = _at(baseline_coeffs)
    y[2] = np.nan
    u = loop.step(y)
    assert np.all(np.isfinite(u)) and u[2] == before[2]
    assert loop.sup.modes[2] == LoopMode.FALLBACK and loop.sup.faults[2] == Fault.OUT_OF_RANGE
    assert loop.sup.modes[0] == LoopMode.AUTO and loop.sup.faults[0] == 0
    assert np.all(np.isfinite(kernel.state))


def test_a_non_finite_controller_output_is_a_numerical_fault_and_is_held(db, baseline_coeffs):
    loop = _boiler_loop(db, baseline_coeffs)
    kernel = _installed_kernel(loop, baseline_coeffs)
    before = loop.step(_at(baseline_coeffs)).copy()
    kernel.reset(np.array([np.inf, 0.0, 0.0]))  # a poisoned state, as an overflow would leave it
    u = loop.step(_at(baseline_coeffs))
    assert u[0] == before[0] and loop.sup.faults[0] == Fault.NUMERICAL
    assert loop.sup.modes[0] == LoopMode.FALLBACK
    assert (loop.sup.modes[1:] == LoopMode.AUTO).all() and not loop.sup.faults[1:].any()
    assert np.all(np.isfinite(kernel.state))  # restarted, not propagated


def test_a_numerical_fault_in_one_loop_leaves_the_other_loops_untouched(db, baseline_coeffs):
    healthy, faulty = _boiler_loop(db, baseline_coeffs), _boiler_loop(db, baseline_coeffs)
    kernels = [_installed_kernel(loop, baseline_coeffs) for loop in (healthy, faulty)]
    y = _at(baseline_coeffs, (0.01, 0.002, 1.0))
    for loop in (healthy, faulty):
        for _ in range(10):
            loop.step(y)
    poisoned = kernels[1].state.copy()
    poisoned[0] = np.inf  # the level loop's integrator overflows
    kernels[1].reset(poisoned)
    for _ in range(5):
        u_h = healthy.step(y).copy()
        u_f = faulty.step(y).copy()
        assert u_f[1:] == pytest.approx(u_h[1:], abs=1e-12)  # pressure and temperature loops
    assert kernels[1].state[1:] == pytest.approx(kernels[0].state[1:])
