"""Discretization (ZOH, Tustin, prewarped Tustin, balancing) and the float32 realization check."""

import math

import numpy as np
import pytest
import scipy.linalg

from design.plants.boiler_pi import BASELINE, LOOPS
from design.discretize import DiscreteSystem, DiscretizeError, discretize, float32_check
from design.pid import decentralized_pid

TS = 6.0
# A stable continuous system (poles -2.17, -0.21 +/- 0.53j): 3 states, 2 inputs, 2 outputs.
A = np.array([[-0.1, 1.0, 0.0], [0.0, -0.5, 2.0], [-0.3, 0.0, -2.0]])
B = np.array([[1.0, 0.0], [0.0, 0.5], [0.2, 1.0]])
C = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.0]])
D = np.array([[0.0, 0.1], [0.0, 0.0]])
# The same system in badly scaled state coordinates: x -> diag(1e-4, 1, 1e4) x.
T = np.diag([1e-4, 1.0, 1e4])
A_BAD, B_BAD, C_BAD = np.linalg.solve(T, A @ T), np.linalg.solve(T, B), C @ T


def _hc(s, A=A, B=B, C=C, D=D):
    return C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B) + D


def _hd(z, sys):
    return sys.C @ np.linalg.solve(z * np.eye(sys.A.shape[0]) - sys.A, sys.B) + sys.D


def _unit_circle(Ts, omegas=(1e-3, 1e-2, 0.1, 0.3)):
    return [np.exp(1j * w * Ts) for w in omegas]


def _relative(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def _direct_form(num, den, Ts=TS):
    """Controllable canonical form of a printed z-domain controller ``num(z)/den(z)`` (biproper)."""
    num, den = np.asarray(num, float) / den[0], np.asarray(den, float) / den[0]
    n = den.size - 1
    A = np.zeros((n, n))
    A[0, :] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    C = (num[1:] - num[0] * den[1:]).reshape(1, n)
    return DiscreteSystem(A, np.eye(n)[:, :1], C, np.array([[num[0]]]), Ts, "direct")


def _block_diagonal(*systems):
    return DiscreteSystem(
        *(scipy.linalg.block_diag(*(getattr(s, M) for s in systems)) for M in "ABCD"), systems[0].Ts, "direct"
    )


# The thesis's chapter-4 controllers for the boiler-header plant, Ts = 6 s.
K11 = ([60.64, -41.41, -91.75, 72.96], [1, -1.875, 0.8786, 0])
K22 = ([0.0003238, -0.0009514, 0.0009314, -0.0003039], [1, -2.97, 2.941, -0.9708])
K33 = ([-0.02555, -0.006817, -0.01441, 2.1e-4], [1, -0.008143, 0.001135, 0])

# A narrow-band controller: three pole pairs at |z| = 0.9999 within +/-5 % of 0.2 rad/sample.
NB_RADIUS = 0.9999
NB_ANGLES = 0.2 * (1 + 0.05 * np.array([-1.0, 0.0, 1.0]))


def _narrowband_companion():
    """The deliberately bad realization: the expanded denominator polynomial, companion form."""
    poles = NB_RADIUS * np.exp(1j * np.concatenate((NB_ANGLES, -NB_ANGLES)))
    den = np.real(np.poly(poles))
    return _direct_form(np.concatenate((np.zeros(6), [1.0])), den, Ts=1.0)


def _narrowband_modal():
    """The same poles as three 2 x 2 rotation-scaling blocks (real modal form)."""
    blocks = [NB_RADIUS * np.array([[math.cos(t), math.sin(t)], [-math.sin(t), math.cos(t)]]) for t in NB_ANGLES]
    return DiscreteSystem(
        scipy.linalg.block_diag(*blocks), np.tile([[0.0], [1.0]], (3, 1)), np.tile([[1.0, 0.0]], (1, 3)),
        np.zeros((1, 1)), 1.0, "direct",
    )


# --- discretization ------------------------------------------------------------------------


def test_zoh_is_the_matrix_exponential_of_the_augmented_system():
    sys = discretize(A, B, C, D, TS, "zoh", balance=False)
    M = scipy.linalg.expm(np.block([[A, B], [np.zeros((2, 5))]]) * TS)
    assert np.allclose(sys.A, M[:3, :3], rtol=1e-12, atol=1e-14)
    assert np.allclose(sys.B, M[:3, 3:], rtol=1e-12, atol=1e-14)
    assert np.array_equal(sys.C, C) and np.array_equal(sys.D, D)


def test_tustin_response_is_the_continuous_one_at_the_bilinear_frequency():
    sys = discretize(A, B, C, D, TS, "tustin")
    for z in _unit_circle(TS):
        assert _relative(_hd(z, sys), _hc(2 / TS * (z - 1) / (z + 1))) < 1e-12


def test_prewarped_tustin_is_the_textbook_substitution():
    W = 0.2
    sys = discretize(A, B, C, D, TS, f"tustin-prewarp:{W}")
    k = W / math.tan(W * TS / 2)  # s = k (z - 1)/(z + 1)
    for z in _unit_circle(TS):
        assert _relative(_hd(z, sys), _hc(k * (z - 1) / (z + 1))) < 1e-12


def test_prewarped_tustin_matches_the_continuous_response_exactly_at_W():
    W = 0.4  # rad/s, near the Nyquist frequency pi/6 = 0.52, where plain Tustin is far off
    z = np.exp(1j * W * TS)
    prewarped = discretize(A, B, C, D, TS, f"tustin-prewarp:{W}")
    plain = discretize(A, B, C, D, TS, "tustin")
    assert _relative(_hd(z, prewarped), _hc(1j * W)) < 1e-12
    assert _relative(_hd(z, plain), _hc(1j * W)) > 1e-2


def test_discretized_system_records_Ts_and_method():
    sys = discretize(A, B, C, D, TS, "tustin-prewarp:0.1")
    assert sys.Ts == TS and sys.method == "tustin-prewarp:0.1"


@pytest.mark.parametrize("method", ["zoh", "tustin", "tustin-prewarp:0.3"])
def test_balancing_leaves_the_transfer_function_unchanged(method):
    balanced = discretize(A_BAD, B_BAD, C_BAD, D, TS, method, balance=True)
    raw = discretize(A_BAD, B_BAD, C_BAD, D, TS, method, balance=False)
    for z in _unit_circle(TS, omegas=(1e-4, 1e-3, 1e-2, 0.1, 0.5)):
        assert _relative(_hd(z, balanced), _hd(z, raw)) < 1e-10


def test_balancing_evens_out_a_badly_scaled_realization():
    balanced = discretize(A_BAD, B_BAD, C_BAD, D, TS, "zoh", balance=True)
    raw = discretize(A_BAD, B_BAD, C_BAD, D, TS, "zoh", balance=False)
    assert np.linalg.norm(balanced.A) < 1e-3 * np.linalg.norm(raw.A)
    assert np.linalg.norm(balanced.A) < 10 * np.linalg.norm(scipy.linalg.expm(A * TS))


def test_balancing_keeps_a_block_diagonal_controller_block_diagonal():
    A2 = scipy.linalg.block_diag(A_BAD, [[-0.05]])
    B2 = scipy.linalg.block_diag(B_BAD[:, :1], [[1.0]])
    C2 = scipy.linalg.block_diag(C_BAD[:1], [[2.0]])
    sys = discretize(A2, B2, C2, np.zeros((2, 2)), TS, "tustin", balance=True)
    assert not sys.A[:3, 3].any() and not sys.A[3, :3].any()
    assert not sys.B[3, 0] and not sys.B[:3, 1].any()


def test_static_gain_discretizes_to_itself():
    sys = discretize(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), [[1.0, 2.0]], TS, "zoh")
    assert sys.A.shape == (0, 0) and np.array_equal(sys.D, [[1.0, 2.0]])


def test_discrete_system_arrays_are_read_only_copies():
    a = np.eye(1)
    sys = DiscreteSystem(a, np.eye(1), np.eye(1), np.zeros((1, 1)), TS, "direct")
    a[0, 0] = 5.0
    assert sys.A[0, 0] == 1.0 and not sys.A.flags.writeable


BAD_ARGUMENTS = {
    "unknown method": (dict(method="foh"), "$.method"),
    "direct is not a discretization": (dict(method="direct"), "$.method"),
    "prewarp W not a number": (dict(method="tustin-prewarp:fast"), "$.method"),
    "prewarp W zero": (dict(method="tustin-prewarp:0"), "$.method"),
    "prewarp W at Nyquist": (dict(method=f"tustin-prewarp:{math.pi / TS}"), "$.method"),
    "prewarp W negative": (dict(method="tustin-prewarp:-0.1"), "$.method"),
    "Ts zero": (dict(Ts=0.0), "$.Ts"),
    "Ts NaN": (dict(Ts=float("nan")), "$.Ts"),
    "A not square": (dict(A=np.ones((3, 2))), "$.A"),
    "A non-finite": (dict(A=np.full((3, 3), np.inf)), "$.A"),
    "B rows": (dict(B=np.ones((2, 2))), "$.B"),
    "C columns": (dict(C=np.ones((2, 2))), "$.C"),
    "D shape": (dict(D=np.ones((1, 2))), "$.D"),
    "bilinear map singular": (dict(A=np.diag([2 / TS, -1.0, -1.0]), method="tustin"), "$.A"),
}


@pytest.mark.parametrize("change, path", BAD_ARGUMENTS.values(), ids=BAD_ARGUMENTS.keys())
def test_invalid_arguments_are_rejected_naming_them(change, path):
    args = dict(A=A, B=B, C=C, D=D, Ts=TS, method="zoh") | change
    with pytest.raises(DiscretizeError) as err:
        discretize(**args)
    assert err.value.path == path and str(err.value) == f"{path}: {err.value.reason}"
    assert isinstance(err.value, ValueError)


# --- float32 -------------------------------------------------------------------------------


def test_well_conditioned_controller_passes_in_float32():
    report = float32_check(discretize(A, B, C, D, TS, "tustin"))
    assert report.ok and report.reason == ""
    assert report.rho32 == pytest.approx(report.rho64, abs=1e-6) and report.rho32 < 0.999
    assert report.step_deviation < 1e-5


def test_digest_K11_passes_in_float32():
    report = float32_check(_direct_form(*K11))
    assert report.ok and report.rho64 == pytest.approx(0.955, abs=1e-3)


def test_digest_K22_is_unstable_already_in_float64_and_fails():
    report = float32_check(_direct_form(*K22))
    assert not report.ok
    assert report.rho64 == pytest.approx(1.018, abs=1e-3)
    assert report.rho32 == pytest.approx(report.rho64, abs=1e-5)  # float32 is not what broke it
    assert "in float64" in report.reason


def test_decentralized_report_names_the_failing_loop():
    controller = _block_diagonal(_direct_form(*K11), _direct_form(*K22), _direct_form(*K33))
    report = float32_check(controller, blocks=[(0, 3), (3, 6), (6, 9)])
    assert not report.ok and report.failing_blocks == (1,)
    assert [b.states for b in report.blocks] == [(0, 3), (3, 6), (6, 9)]
    assert report.blocks[1].rho64 == pytest.approx(1.018, abs=1e-3)


def test_integrators_on_the_unit_circle_pass_when_float32_keeps_them_there():
    c = decentralized_pid([BASELINE[loop] for loop in LOOPS], TS)  # the PI baseline: A = I
    report = float32_check(DiscreteSystem(c.A, c.B, c.C, c.D, TS, "direct"), blocks=[(0, 1), (1, 2), (2, 3)])
    assert report.ok and report.integrators == 3 and report.rho32 == 1.0
    assert report.failing_blocks == ()


def test_integrator_pushed_outside_by_an_ill_conditioned_realization_fails():
    # (z - 1)(z - 0.99)^2 in companion form: float32 moves the integrator to |z| = 1.0005.
    sys = _direct_form([0.0, 0.0, 0.0, 1.0], np.real(np.poly([1.0, 0.99, 0.99])), Ts=1.0)
    report = float32_check(sys, margin=1e-6)
    assert not report.ok and report.integrators == 1 and report.rho32 > 1.0001
    assert "integrator" in report.reason


def test_narrowband_poles_at_0_9999_leave_the_unit_circle_in_companion_form():
    report = float32_check(_narrowband_companion(), margin=1e-5)
    assert report.rho64 == pytest.approx(NB_RADIUS, abs=1e-9)  # float64 still holds them
    assert report.rho32 > 1.01 and not report.ok  # float32 coefficients: unstable
    assert report.max_eig_shift > 0.01  # about 3e5 times the float32 rounding of the entries
    assert report.step_deviation > 1.0  # the float32 response diverges from the float64 one


def test_the_same_narrowband_poles_in_modal_form_move_by_rounding_only():
    report = float32_check(_narrowband_modal(), margin=1e-5, blocks=[(0, 2), (2, 4), (4, 6)])
    assert report.ok and report.failing_blocks == ()
    assert report.max_eig_shift < 1e-7
    # The 1/(1 - 0.9999) = 1e4 resonance gain amplifies float32 arithmetic error to about 2e-5.
    assert report.step_deviation < 1e-4


def test_balancing_does_not_rescue_a_companion_form():
    sys = _narrowband_companion()
    Ab, (scale, _) = scipy.linalg.matrix_balance(sys.A, permute=False, separate=True)
    balanced = DiscreteSystem(Ab, sys.B / scale[:, None], sys.C * scale, sys.D, sys.Ts, "direct")
    assert float32_check(balanced, margin=1e-5).rho32 > 1.01


def test_poles_inside_the_circle_but_within_the_margin_fail():
    sys = DiscreteSystem([[0.9995]], [[1.0]], [[1.0]], [[0.0]], TS, "direct")
    assert not float32_check(sys).ok  # default margin 1e-3
    assert float32_check(sys, margin=1e-4).ok


BAD_BLOCKS = {
    "overlap": ([(0, 3), (2, 6)], "$.blocks[1]"),
    "out of range": ([(3, 7)], "$.blocks[0]"),
    "empty": ([(3, 3)], "$.blocks[0]"),
    "not a pair": ([(0, 3, 6)], "$.blocks[0]"),
    "not integers": ([(0.0, 3.0)], "$.blocks[0]"),
    "coupled to other states": ([(0, 3), (3, 5)], "$.blocks[1]"),
}


@pytest.mark.parametrize("blocks, path", BAD_BLOCKS.values(), ids=BAD_BLOCKS.keys())
def test_invalid_blocks_are_rejected_naming_them(blocks, path):
    two_loops = _block_diagonal(_direct_form(*K11), _direct_form(*K33))  # states 0..2 and 3..5
    with pytest.raises(DiscretizeError) as err:
        float32_check(two_loops, blocks=blocks)
    assert err.value.path == path


def test_invalid_margin_is_rejected():
    with pytest.raises(DiscretizeError) as err:
        float32_check(discretize(A, B, C, D, TS, "zoh"), margin=1.0)
    assert err.value.path == "$.margin"
