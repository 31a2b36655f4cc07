"""Independent designs on open-loop unstable 3x3 plants with mu(E(0)) > 1 (no integral action allowed).

Test plants (``tests/design/plants/``), each diagonal element with one real RHP pole and the
diagonal keeping all three (so Gtilde is the plain diagonal):

- ``unstable_3x3_first_order.json`` (fieldloop.plant/2): ``G_ii = b_i/(s - p_i)``, slow
  first-order couplings, mu(E(0)) = 1.60;
- ``unstable_3x3_second_order.json`` (fieldloop.plant/1): ``G_ii`` with one RHP and one LHP
  pole, two-lag couplings, mu(E(0)) = 1.47 (1.25 with the blocks (1, 2 | 3)).

Every check here is recomputed from the plant file and the designed controller with numpy,
scipy and cvxpy, not read from the design's own figures.
"""

import numpy as np
import pytest
from scipy.signal import cont2discrete

from design.closed_loop import closed_loop_matrix, schur_stable
from design.discretize import discretize
from design.mu.blocks import LoopBlocks
from design.mu.bounds import mu_bounds
from design.mu.frequency import StateSpace, minimal, unstable_count
from design.mu.independent import design_independent
from design.mu.interaction import paired_system
from design.mu.structure import Structure
from design.plant_model import load_plant_file
from tests.conftest import REPO

PLANTS = REPO / "tests" / "design" / "plants"
NAMES = ("unstable_3x3_first_order", "unstable_3x3_second_order")
TS = 1.0
POINTS = 40  # a coarse grid keeps each design near 1 s; the guarantees do not depend on it
MARGIN = 0.05
LMI_RTOL = 1e-3  # the LMI's bisection stops within 1e-4; ten times that for the comparison
EPS = np.finfo(float).eps
# DC gains are solves with I - A_cl, whose condition number is about 1 / (1 - rho) < 1e3 here:
# their rounding is near 1e-13, so 1e-9 separates rounding from a wrong formula.
DC_TOL = 1e-9


def _plant(name):
    lin = load_plant_file(PLANTS / f"{name}.json")
    return lin, paired_system(lin)


def _design(name, blocks=None):
    lin, G = _plant(name)
    return G, design_independent(G, TS, lin.output_names, margin=MARGIN, points=POINTS, blocks=blocks)


@pytest.fixture(scope="module", params=NAMES)
def siso(request):
    return _design(request.param)


@pytest.fixture(scope="module")
def block_design():
    return _design("unstable_3x3_second_order", LoopBlocks(((0, 1), (2,))))


# --- independent recomputations --------------------------------------------------------------


def _zoh(G):
    Ad, Bd, Cd, Dd, _ = cont2discrete((G.A, G.B, G.C, G.D), TS, method="zoh")
    return StateSpace(Ad, Bd, Cd, Dd, TS)


def _discrete_controller(design):
    """The Tustin controller in the design's ``du = K dy`` convention."""
    c = design.controller
    k = discretize(c["Ak"], c["Bk"], c["Ck"], c["Dk"], TS, "tustin")
    return StateSpace(k.A, k.B, k.C, k.D, TS)


def _radius_with_margin(M):
    """Spectral radius plus the Bauer-Fike bound of rounding the matrix: ``cond(V) n eps ||M||``."""
    ev, V = np.linalg.eig(M)
    return float(np.max(np.abs(ev)) + np.linalg.cond(V) * M.shape[0] * EPS * np.linalg.norm(M, 2))


def _dc(sys):
    return sys.D - sys.C @ np.linalg.solve(sys.A, sys.B)


def _e0(G, groups):
    """E(0) = (G(0) - Gtilde(0)) Gtilde(0)^-1 for the block-diagonal part ``groups``."""
    G0 = _dc(G)
    Gt0 = np.zeros_like(G0)
    for g in groups:
        Gt0[np.ix_(g, g)] = G0[np.ix_(g, g)]
    return (G0 - Gt0) @ np.linalg.inv(Gt0)


def _diag(gt):
    """``(K, p, p)`` diagonal matrices from ``(K, p)`` diagonals."""
    out = np.zeros(gt.shape + (gt.shape[1],), complex)
    idx = np.arange(gt.shape[1])
    out[:, idx, idx] = gt
    return out


def _structure(groups):
    return Structure.diagonal(len(groups)) if all(len(g) == 1 for g in groups) else Structure.full_blocks(
        [len(g) for g in groups])


# --- the test plants are what they claim to be -------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_the_plant_is_open_loop_unstable_with_mu_of_e0_above_one_and_a_diagonal_that_keeps_its_rhp_poles(name):
    _, G = _plant(name)
    assert np.sum(np.linalg.eigvals(G.A).real > 0) == 3 == unstable_count(G)
    assert [unstable_count(minimal(G.sub([i], [i]))) for i in range(3)] == [1, 1, 1]
    # The lower bound proves mu > 1: a structured Delta of norm < 1 makes I - E(0) Delta singular.
    assert mu_bounds(_e0(G, [(0,), (1,), (2,)]), Structure.diagonal(3)).lower > 1.0


# --- the SISO design ---------------------------------------------------------------------------


def test_the_bound_forbids_integral_action_and_no_loop_has_an_integrator(siso):
    _, design = siso
    assert not design.integral.allowed and design.integral.mu_E0 > 1.0
    poles = np.linalg.eigvals(design.controller["Ak"])
    assert np.all(np.abs(poles) > 1e-6)  # no pole at s = 0


def test_each_controller_has_an_odd_number_of_real_rhp_poles_as_parity_interlacing_requires(siso):
    # With a stable loop, sign(1 + L(0)) = (-1)^(real RHP poles of gtilde and k): a loop with
    # |htilde(0)| < 1 around an element with one real RHP pole needs an unstable controller.
    _, design = siso
    for loop in design.loops:
        poles = np.linalg.eigvals(loop.controller.A)
        real_rhp = poles[(poles.real > 0) & (np.abs(poles.imag) < 1e-12)]
        assert len(real_rhp) % 2 == 1


def test_the_full_plant_in_closed_loop_with_the_designed_controller_is_stable(siso):
    G, design = siso
    Gd, k = _zoh(G), _discrete_controller(design)
    M = closed_loop_matrix(Gd.A, Gd.B, Gd.C, {"Ak": k.A, "Bk": k.B, "Ck": k.C, "Dk": k.D}, Gd.D)
    assert schur_stable(_radius_with_margin(M))


def test_the_loops_satisfy_the_bound_recomputed_by_the_lmi_at_every_grid_point_with_the_margin(siso):
    G, design = siso
    w = design.certificate.w
    Gr = _zoh(G).response(w)
    gt = np.diagonal(Gr, axis1=1, axis2=2)  # Gtilde is the plain diagonal; ZOH acts per channel
    E = (Gr - _diag(gt)) / gt[:, None, :]  # (G - Gtilde) Gtilde^-1, Gtilde diagonal
    k = _discrete_controller(design).response(w)
    loop = -gt * np.diagonal(k, axis1=1, axis2=2)  # error form K_e = -K
    h = np.abs(loop / (1 + loop)).max(axis=1)
    for Ek, hk in zip(E, h):
        b = mu_bounds(Ek, Structure.diagonal(3), method="lmi")
        assert b.lower <= b.upper * (1 + 1e-9)
        assert hk * b.upper <= (1 - MARGIN) * (1 + LMI_RTOL)


def test_the_reported_offsets_match_closed_loop_dc_gains(siso):
    G, design = siso
    G0 = _dc(G)  # ZOH and Tustin both keep the DC gain
    c = design.controller
    Ke0 = -(c["Dk"] - c["Ck"] @ np.linalg.solve(c["Ak"], c["Bk"]))  # error form
    L0 = G0 @ Ke0
    H0 = L0 @ np.linalg.inv(np.eye(3) + L0)
    gt0 = np.diag(G0)
    l0 = gt0 * np.diag(Ke0)
    reported = design.report(("y1", "y2", "y3"))["steady_state_offsets"]
    for i, row in enumerate(reported):
        assert not row["integral_action"]
        assert row["offset_full_loop"] == pytest.approx(1 - H0[i, i], abs=DC_TOL)
        assert row["offset_design_loop"] == pytest.approx(1 - l0[i] / (1 + l0[i]), abs=DC_TOL)
        # The bound caps htilde(0) below (1 - margin) c_H(0) = (1 - margin) / mu(E(0)).
        assert 0 < 1 - row["offset_design_loop"] <= (1 - MARGIN) / design.integral.mu_E0


def test_gamma_is_the_peak_of_sigma_max_of_e_and_the_fit_error_is_reported_apart(siso):
    G, design = siso
    report = design.report(("y1", "y2", "y3"))["approximation"]
    w = np.logspace(-5, 2, 400)
    Gr = G.response(w)
    gt = np.diagonal(Gr, axis1=1, axis2=2)
    dense = max(np.linalg.norm((Gk - np.diag(g)) / g[None, :], 2) for Gk, g in zip(Gr, gt))
    at_dc = np.linalg.norm(_e0(G, [(0,), (1,), (2,)]), 2)
    assert report["gamma"] >= max(dense, at_dc) * (1 - 1e-9)
    assert report["gamma"] == pytest.approx(max(dense, at_dc), rel=1e-3)
    assert report["antistable_fit_error"] == [0.0, 0.0, 0.0]  # the plain diagonal: nothing fitted


# --- the block design --------------------------------------------------------------------------


def test_a_block_and_a_siso_loop_stabilize_the_full_plant_without_integral_action(block_design):
    G, design = block_design
    assert not design.integral.allowed
    assert design.integral.mu_E0 == pytest.approx(
        mu_bounds(_e0(G, [(0, 1), (2,)]), Structure.full_blocks((2, 1))).upper, rel=1e-6)
    k = _discrete_controller(design)
    assert np.all(k.D[np.ix_([0, 1], [2])] == 0) and np.all(k.D[np.ix_([2], [0, 1])] == 0)
    assert abs(k.response(np.array([0.1]))[0][0, 1]) > 0  # the 2x2 block is multivariable
    Gd = _zoh(G)
    M = closed_loop_matrix(Gd.A, Gd.B, Gd.C, {"Ak": k.A, "Bk": k.B, "Ck": k.C, "Dk": k.D}, Gd.D)
    assert schur_stable(_radius_with_margin(M))


def test_the_block_loops_satisfy_the_block_structured_bound_recomputed_by_the_lmi(block_design):
    G, design = block_design
    groups = [(0, 1), (2,)]
    w = design.certificate.w
    Gr = _zoh(G).response(w)
    Gt = np.zeros_like(Gr)
    for g in groups:
        Gt[:, np.array(g)[:, None], np.array(g)[None, :]] = Gr[:, np.array(g)[:, None], np.array(g)[None, :]]
    E = (Gr - Gt) @ np.linalg.inv(Gt)
    K = -_discrete_controller(design).response(w)  # error form
    L = Gt @ K  # block diagonal
    H = L @ np.linalg.inv(np.eye(3) + L)
    h = np.array([max(np.linalg.norm(Hk[np.ix_(g, g)], 2) for g in groups) for Hk in H])
    for Ek, hk in zip(E, h):
        b = mu_bounds(Ek, _structure(groups), method="lmi")
        assert hk * b.upper <= (1 - MARGIN) * (1 + LMI_RTOL)


def test_the_block_structure_restores_integral_action_when_it_brings_mu_of_e0_below_one():
    # First-order plant: mu(E(0)) = 1.60 for three SISO loops, 0.86 with the blocks (1, 2 | 3).
    G, design = _design("unstable_3x3_first_order", LoopBlocks(((0, 1), (2,))))
    assert design.integral.allowed and design.integral.mu_E0 < 1 - MARGIN
    assert all(row["integral_action"] and abs(row["offset_full_loop"]) < DC_TOL
               for row in design.report(("y1", "y2", "y3"))["steady_state_offsets"])
    Gd, k = _zoh(G), _discrete_controller(design)
    M = closed_loop_matrix(Gd.A, Gd.B, Gd.C, {"Ak": k.A, "Bk": k.B, "Ck": k.C, "Dk": k.D}, Gd.D)
    assert schur_stable(_radius_with_margin(M))
