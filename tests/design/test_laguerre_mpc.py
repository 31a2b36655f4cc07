"""design.laguerre: prediction, cost, constraints, estimator and the checks of a Laguerre MPC design."""

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from click.testing import CliRunner
from scipy.signal import cont2discrete

from design.laguerre import (
    LaguerreNetwork, MpcCheckError, MpcDesignError, MpcPlantError, MpcTuning, design_laguerre_mpc,
)
from design.plants.boiler_mpc import CVS, MVS, boiler_mpc_plant
from design.laguerre.checks import plant_loop
from design.laguerre.constraints import constraint_matrices
from design.laguerre.estimator import EstimatorError, NoiseModel, kalman_gain
from design.laguerre.plant import select_plant
from design.laguerre.prediction import AugmentedModel, augment, prediction_matrices, unconstrained_gain
from design.linearize import linearize
from fieldloop_cli.main import cli
from protocol.coefficients import load_coefficients
from protocol.database import load_database
from simplant.boiler_header import BoilerHeader
from tests.conftest import REPO
from tests.numerics import assert_mpc_controller_reproduced

TS = 6.0


def _random_plant(seed: int, n: int = 4, m: int = 2, q: int = 2):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.normal(size=(n, m)), rng.normal(size=(q, n))


def _discrete(name, A, B, C, Ts=1.0):
    n, m, q = A.shape[0], B.shape[1], C.shape[0]
    return select_plant(name, A, B, C, np.zeros((q, m)), [f"x{i}" for i in range(n)], [f"u{j}" for j in range(m)],
                        [f"y{i}" for i in range(q)], [f"u{j}" for j in range(m)], [f"y{i}" for i in range(q)], Ts,
                        time="discrete")


def _brute_force_cost_matrices(model: AugmentedModel, networks, Np, Q, RL):
    """Omega and Psi from forward simulations of the augmented model, one per basis vector."""
    n_eta = sum(net.N for net in networks)
    na = model.n_states
    moves = []  # per basis vector: the input sequence du(0..Np-1)
    for e in np.eye(n_eta):
        du, start = np.zeros((Np, model.n_inputs)), 0
        for j, net in enumerate(networks):
            du[:, j] = net.functions(Np) @ e[start:start + net.N]
            start += net.N
        moves.append(du)
    forced = np.zeros((Np, na, n_eta))  # x(m) from x(0) = 0 for each basis vector
    for i, du in enumerate(moves):
        x = np.zeros(na)
        for m in range(Np):
            x = model.A @ x + model.B @ du[m]
            forced[m, :, i] = x
    free = np.zeros((Np, na, na))  # x(m) from x(0) = unit vector, no move
    for i, x0 in enumerate(np.eye(na)):
        x = x0
        for m in range(Np):
            x = model.A @ x
            free[m, :, i] = x
    omega = sum(forced[m].T @ Q @ forced[m] for m in range(Np)) + RL
    psi = sum(forced[m].T @ Q @ free[m] for m in range(Np))
    return omega, psi


def _weights(model, networks, w, r):
    Q = model.C.T @ np.diag(w) @ model.C
    RL = np.diag(np.concatenate([np.full(net.N, rj) for net, rj in zip(networks, r)]))
    return Q, RL


@pytest.mark.parametrize("seed, nets", [(1, [(0.7, 6), (0.3, 4)]), (2, [(0.0, 3), (0.9, 5)]), (3, [(0.5, 1), (0.5, 8)])])
def test_omega_and_psi_equal_a_brute_force_construction_by_simulation(seed, nets):
    model = augment(*_random_plant(seed))
    networks = [LaguerreNetwork(a, N) for a, N in nets]
    Q, RL = _weights(model, networks, [1.0, 2.5], [0.3, 0.1])
    omega, psi = prediction_matrices(model, networks, 40, Q, RL)
    omega_bf, psi_bf = _brute_force_cost_matrices(model, networks, 40, Q, RL)
    assert np.allclose(omega, omega_bf, rtol=1e-10, atol=1e-10 * np.max(np.abs(omega_bf)))
    assert np.allclose(psi, psi_bf, rtol=1e-10, atol=1e-10 * np.max(np.abs(psi_bf)))


def test_the_unconstrained_eta_minimizes_the_simulated_cost():
    model = augment(*_random_plant(4))
    networks = [LaguerreNetwork(0.6, 4), LaguerreNetwork(0.6, 4)]
    Q, RL = _weights(model, networks, [1.0, 1.0], [0.2, 0.2])
    Np = 30
    omega, psi = prediction_matrices(model, networks, Np, Q, RL)
    rng = np.random.default_rng(0)
    x0 = rng.normal(size=model.n_states)

    def cost(eta):
        x, J = x0, eta @ RL @ eta
        L = [net.functions(Np) for net in networks]
        for m in range(Np):
            du = np.array([L[0][m] @ eta[:4], L[1][m] @ eta[4:]])
            x = model.A @ x + model.B @ du
            J += x @ Q @ x
        return J

    best = -np.linalg.solve(omega, psi @ x0)
    for _ in range(20):
        assert cost(best) <= cost(best + 1e-3 * rng.normal(size=8))
    K = unconstrained_gain(omega, psi, networks)
    assert np.allclose(-K @ x0, [networks[0].L0 @ best[:4], networks[1].L0 @ best[4:]])


def test_the_augmented_model_integrates_the_output():
    A, B, C = _random_plant(5)
    aug = augment(A, B, C)
    rng = np.random.default_rng(1)
    x_prev, u_prev, du = rng.normal(size=4), rng.normal(size=2), rng.normal(size=2)
    x = A @ x_prev + B @ u_prev
    x_next = A @ x + B @ (u_prev + du)
    xa = np.concatenate([x - x_prev, C @ x])
    assert np.allclose(aug.A @ xa + aug.B @ du, np.concatenate([x_next - x, C @ x_next]))
    assert np.allclose(aug.C @ xa, C @ x)


def test_constraint_rows_give_the_planned_moves_and_inputs():
    networks = [LaguerreNetwork(0.7, 3), LaguerreNetwork(0.2, 2)]
    instants = (0, 1, 4, 9)
    M_du, M_u = constraint_matrices(networks, instants)
    eta = np.random.default_rng(2).normal(size=5)
    du = np.column_stack([networks[0].functions(10) @ eta[:3], networks[1].functions(10) @ eta[3:]])
    u = np.cumsum(du, axis=0)
    for k, t in enumerate(instants):
        assert np.allclose(M_du[2 * k: 2 * k + 2] @ eta, du[t])
        assert np.allclose(M_u[2 * k: 2 * k + 2] @ eta, u[t])


def _markov(A, B, C, steps=60):
    out, X = [], B
    for _ in range(steps):
        out.append(C @ X)
        X = A @ X
    return np.array(out)


@pytest.mark.parametrize("mvs, cvs, dropped", [
    (["firing_rate"], ["header_pressure"], {"x4", "x7", "x8", "x9", "x10", "x11"}),
    (["feedwater_flow", "firing_rate"], ["drum_level", "header_pressure"], {"x4", "x8", "x9", "x10", "x11"}),
])
def test_structural_reduction_keeps_the_transfer_function_from_mvs_to_cvs(mvs, cvs, dropped):
    model = BoilerHeader()
    lin = linearize(model)
    iu = [MVS.index(n) for n in mvs]
    iy = [CVS.index(n) for n in cvs]
    Ad, Bd, Cd, _, _ = cont2discrete((lin.A, lin.B[:, iu], lin.C[iy], lin.D[np.ix_(iy, iu)]), TS, method="zoh")
    plant = boiler_mpc_plant(mvs, cvs, TS, model)
    assert set(plant.dropped_states) == dropped
    full, reduced = _markov(Ad, Bd, Cd), _markov(plant.A, plant.B, plant.C)
    assert np.allclose(reduced, full, rtol=1e-8, atol=1e-10 * np.max(np.abs(full)))


def test_the_boiler_design_passes_and_records_its_checks():
    d = design_laguerre_mpc(boiler_mpc_plant(["firing_rate"], ["header_pressure"], TS),
                            MpcTuning(a=(0.7,), N=(6,), Np=100, R=(0.3,)))
    c = d.checks
    assert c["laguerre"][0]["orthonormality_residual"] < 1e-12
    assert 1 < c["omega_condition_number"] < 1e4
    assert c["closed_loop_spectral_radius"] < 1 and c["estimator_spectral_radius"] < 1
    assert c["plant_loop_spectral_radius"] < 1 and c["plant_loop_dc_gain_error"] < 1e-9
    assert d.Omega.shape == (6, 6) and d.Psi.shape == (6, 6) and d.K.shape == (1, 6)
    assert d.M_du.shape == (10, 6) and np.allclose(d.Q, d.model.C.T @ d.model.C)


def test_the_plant_loop_check_sees_an_unstabilizing_gain():
    d = design_laguerre_mpc(boiler_mpc_plant(["firing_rate"], ["header_pressure"], TS),
                            MpcTuning(a=(0.7,), N=(6,), Np=100, R=(0.3,)))
    Acl, _, _ = plant_loop(d.plant, -d.K, d.Kf, d.model.C, d.model.A, d.model.B)  # the sign flipped
    assert np.max(np.abs(np.linalg.eigvals(Acl))) > 1


def _nmp_plant():
    """Discrete y(z)/u(z) = (z - 2) / ((z - 0.5)(z - 0.6)): a zero outside the unit circle."""
    A = np.array([[1.1, -0.3], [1.0, 0.0]])
    return _discrete("nmp", A, np.array([[1.0], [0.0]]), np.array([[1.0, -2.0]]))


def test_a_design_whose_closed_loop_is_unstable_is_refused():
    with pytest.raises(MpcCheckError, match=r"spectral radius (2|1\.9999).*stability margin") as info:
        design_laguerre_mpc(_nmp_plant(), MpcTuning(a=(0.0,), N=(1,), Np=1, R=(1e-8,), instants=(0,)))
    assert info.value.checks["closed_loop_spectral_radius"] > 1


def test_the_same_plant_with_a_long_horizon_is_accepted():
    d = design_laguerre_mpc(_nmp_plant(), MpcTuning(a=(0.0,), N=(6,), Np=100, R=(0.3,), instants=(0,)))
    assert d.checks["plant_loop_spectral_radius"] < 1


def test_an_undetectable_augmented_model_has_no_kalman_gain():
    # An unstable mode the output cannot see.
    aug = augment(np.diag([1.5, 0.5]), np.array([[1.0], [1.0]]), np.array([[0.0, 1.0]]))
    with pytest.raises(EstimatorError, match="not detectable|spectral radius"):
        kalman_gain(aug, NoiseModel())


def test_the_kalman_gain_makes_the_error_dynamics_schur():
    aug = augment(*_random_plant(6))
    Kf, rho = kalman_gain(aug, NoiseModel(1.0, 1.0, 0.1))
    assert rho < 1 and np.isclose(rho, np.max(np.abs(np.linalg.eigvals(aug.A @ (np.eye(6) - Kf @ aug.C)))))


def test_a_prediction_that_overflows_names_np():
    A = np.array([[400.0]])
    with pytest.raises(MpcDesignError) as info:
        design_laguerre_mpc(_discrete("fast", A, np.ones((1, 1)), np.ones((1, 1))), MpcTuning(a=(0.7,), N=(3,), Np=200, R=(1.0,)))
    assert info.value.field == "Np"


@pytest.mark.parametrize("change, field", [
    ({"a": (0.7, 0.5)}, "a"), ({"N": (0,)}, "N"), ({"a": (1.0,)}, "a"), ({"R": (-1.0,)}, "R"),
    ({"q_weights": (0.0,)}, "q_weight"), ({"Np": 0}, "Np"), ({"instants": (1, 2)}, "instants"),
    ({"instants": (0, 0)}, "instants"), ({"instants": (0, 100)}, "instants"),
])
def test_bad_tuning_is_rejected_naming_the_option(change, field):
    base = dict(a=(0.7,), N=(6,), Np=100, R=(0.3,))
    with pytest.raises(MpcDesignError) as info:
        design_laguerre_mpc(boiler_mpc_plant(["firing_rate"], ["header_pressure"], TS), MpcTuning(**{**base, **change}))
    assert info.value.field == field


def test_an_unknown_or_repeated_channel_is_rejected():
    with pytest.raises(MpcPlantError) as info:
        boiler_mpc_plant(["firing"], ["header_pressure"], TS)
    assert info.value.field == "mv" and "firing_rate" in str(info.value)
    with pytest.raises(MpcPlantError, match="twice"):
        boiler_mpc_plant(["firing_rate"], ["header_pressure", "header_pressure"], TS)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), a=st.floats(0.0, 0.9), N=st.integers(1, 6), R=st.floats(0.01, 10.0))
def test_every_accepted_design_has_a_stable_plant_loop_that_tracks(seed, a, N, R):
    plant = _discrete("random", *_random_plant(seed, n=3, m=2, q=2))
    try:
        d = design_laguerre_mpc(plant, MpcTuning(a=(a,), N=(N,), Np=40, R=(R,)))
    except MpcCheckError as exc:  # refusals are allowed, acceptance must be right
        assert "spectral radius" in str(exc) or "track" in str(exc) or "Omega" in str(exc)
        return
    assert d.checks["plant_loop_spectral_radius"] < 1 and d.checks["plant_loop_dc_gain_error"] < 1e-6


# --- CLI -----------------------------------------------------------------------------------


def test_cli_default_boiler_design_writes_a_file_the_dbc_accepts(tmp_path):
    out, report = tmp_path / "mpc.json", tmp_path / "report.json"
    result = CliRunner().invoke(cli, ["design", "mpc", "--plant", "boiler_header", "-o", str(out), "--report", str(report)])
    assert result.exit_code == 0, result.output
    coeffs = load_coefficients(out, db=load_database())
    assert coeffs.kind == "laguerre_mpc" and [b.name for b in coeffs.outputs] == list(MVS)
    assert json.loads(report.read_text())["emit"]["status"] == "written"


def test_cli_the_issue_command_emits_a_firing_rate_mpc_bound_to_the_boiler_dbc(tmp_path, db):
    out, report = tmp_path / "mpc.json", tmp_path / "report.json"
    result = CliRunner().invoke(cli, [
        "design", "mpc", "--plant", "boiler_header", "--mv", "firing_rate", "--cv", "header_pressure",
        "--a", "0.7", "--N", "6", "--Np", "100", "--R", "0.3", "--u-min", "0.25", "--u-max", "1",
        "--du-max", "0.016", "--ts", "6", "-o", str(out), "--report", str(report)])
    assert result.exit_code == 0, result.output
    coeffs = load_coefficients(out, db=db)
    assert [b.signal for b in coeffs.outputs] == ["BoilerActuators.FiringRate"]
    assert json.loads(report.read_text())["status"] == "ok"


def test_cli_check_failure_exits_nonzero_and_reports(tmp_path):
    report = tmp_path / "report.json"
    result = CliRunner().invoke(cli, ["design", "mpc", "--plant-file", "examples/plants/coupled_pendula.json",
                                      "--report", str(report)])
    assert result.exit_code != 0 and "Np" in result.output
    assert json.loads(report.read_text())["status"] == "error"


DOCUMENTED = {  # docs/mpc.md: the commands the shipped files come from
    "boiler_mpc.json": ["--q-weight", "100,1e4,0.1", "--R", "1,0.3,1"],
    "boiler_mpc_firing.json": ["--mv", "firing_rate", "--cv", "header_pressure", "--a", "0.7", "--N", "6", "--Np", "100",
                               "--R", "0.3", "--u-min", "0.25", "--u-max", "1", "--du-max", "0.016", "--ts", "6"],
}


@pytest.mark.parametrize("name", sorted(DOCUMENTED))
def test_the_shipped_example_is_what_the_documented_command_produces(tmp_path, name):
    out = tmp_path / "mpc.json"
    result = CliRunner().invoke(cli, ["design", "mpc", "--plant", "boiler_header", *DOCUMENTED[name],
                                      "-o", str(out), "--report", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    shipped = json.loads((REPO / "examples" / name).read_text(encoding="utf-8"))
    made = json.loads(out.read_text())
    for key in ("format", "kind", "Ts", "operating_point", "limits", "bindings"):
        assert made[key] == shipped[key], key
    assert made["controller"].keys() == shipped["controller"].keys()
    design = shipped["metadata"]["design"]
    # The estimator fitted to the sensors' noise on the same grid point (a discrete choice).
    assert design["checks"]["sensor_noise"]["process_noise_scale"] == pytest.approx(
        made["metadata"]["design"]["checks"]["sensor_noise"]["process_noise_scale"], rel=1e-12)
    # Normwise, with bounds from each matrix's conditioning (tests/numerics.py): Omega is
    # ill-conditioned here, so an elementwise comparison would test the BLAS kernels.
    assert_mpc_controller_reproduced(made["controller"], shipped["controller"], design["checks"])


def test_the_boiler_recipe_in_python_gives_the_documented_commands_design():
    """design.plants.boiler_mpc.boiler_noise and boiler_load_points: the library path of the CLI's defaults."""
    from design.laguerre.emit import mpc_document
    from design.plants.boiler_mpc import boiler_load_points, boiler_mpc_fields, boiler_noise

    noise, bound = boiler_noise(MVS, CVS, TS)
    tuning = MpcTuning(a=(0.7,), N=(6,), Np=100, R=(1.0, 0.3, 1.0), q_weights=(100.0, 1e4, 0.1),
                       noise=noise, noise_bound=bound)
    d = design_laguerre_mpc(boiler_mpc_plant(MVS, CVS, TS), tuning, boiler_load_points(MVS, CVS, TS))
    made = mpc_document(d, TS, boiler_mpc_fields(BoilerHeader(), MVS, CVS, TS))
    shipped = json.loads((REPO / "examples" / "boiler_mpc.json").read_text(encoding="utf-8"))
    assert_mpc_controller_reproduced(made["controller"], shipped["controller"], shipped["metadata"]["design"]["checks"])


@pytest.mark.parametrize("name", sorted(DOCUMENTED))
def test_the_shipped_examples_pass_the_sensor_noise_and_load_point_checks(name):
    """Guarantees recomputed from the file: the unconstrained loop is stable at the equilibria
    after -100..+100 kpph load steps, and the sensors' rounding noise moves each MV by at most
    the bound's share of its rate limit."""
    from design.laguerre.noise import noise_moves
    from design.laguerre.prediction import augment
    from design.plants.boiler_mpc import LOAD_POINTS_KPPH, boiler_load_points, boiler_sensor_resolution

    doc = json.loads((REPO / "examples" / name).read_text(encoding="utf-8"))
    c, rec = doc["controller"], doc["metadata"]["design"]
    K, Kf = np.array(c["K"]), np.array(c["Kf"])
    plant = boiler_mpc_plant(rec["mvs"], rec["cvs"], doc["Ts"])
    model = augment(plant.A, plant.B, plant.C, plant.D)
    assert np.allclose(model.B, c["B"], rtol=1e-9, atol=1e-12 * np.max(np.abs(model.B)))
    for label, other in boiler_load_points(rec["mvs"], rec["cvs"], doc["Ts"], loads_kpph=LOAD_POINTS_KPPH):
        Acl, _, _ = plant_loop(other, K, Kf, model.C, model.A, model.B)
        assert np.max(np.abs(np.linalg.eigvals(Acl))) < 0.999, label
    sigma = np.array(boiler_sensor_resolution(rec["cvs"])) / np.sqrt(12.0)
    moves = noise_moves(plant, K, Kf, model, sigma) / np.array(doc["limits"]["du_max"])
    assert np.all(moves <= rec["checks"]["sensor_noise"]["fraction"] * (1 + 1e-6)), moves


# --- the sensor-noise bound, the feedthrough, other operating points -----------------------------


def test_the_noise_moves_are_the_closed_loops_by_simulation():
    """noise_moves (a Lyapunov equation) against a Monte-Carlo run of the plant loop."""
    from design.laguerre.noise import noise_moves

    d = design_laguerre_mpc(boiler_mpc_plant(MVS, CVS, TS), MpcTuning(a=(0.7,), N=(4,), Np=60, R=(1.0, 0.3, 1.0),
                                                                       q_weights=(100.0, 1e4, 0.1)))
    sigma = np.array([1e-3, 1e-4, 0.1]) / np.sqrt(12.0)
    rms = noise_moves(d.plant, d.K, d.Kf, d.model, sigma)
    P, m = d.plant, d.model
    rng = np.random.default_rng(3)
    x, u_prev, xp, moves = np.zeros(P.n_states), np.zeros(3), np.zeros(m.n_states), []
    for k in range(30000):
        y = P.C @ x + P.D @ u_prev + sigma * rng.standard_normal(3)
        xf = xp + d.Kf @ (y - m.C @ xp)
        du = -d.K @ xf
        xp, u_prev = m.A @ xf + m.B @ du, u_prev + du
        x = P.A @ x + P.B @ u_prev
        if k >= 2000:
            moves.append(du)
    assert np.allclose(np.std(moves, axis=0), rms, rtol=0.05)


def test_the_fit_scales_the_process_noise_down_until_the_bound_holds():
    from design.laguerre import NoiseBound, NoiseModel

    plant = boiler_mpc_plant(MVS, CVS, TS)
    base = dict(a=(0.7,), N=(6,), Np=100, R=(1.0, 0.3, 1.0), q_weights=(100.0, 1e4, 0.1))
    sigma = tuple(np.array([1e-3, 1e-4, 0.1]) / np.sqrt(12.0))
    noise = NoiseModel(1.0, tuple(s * s for s in sigma), tuple(s * s for s in sigma))
    bound = NoiseBound(sigma=sigma, du_max=(5.0, 0.02, 0.2), fraction=0.25)
    d = design_laguerre_mpc(plant, MpcTuning(**base, noise=noise, noise_bound=bound))
    rec = d.checks["sensor_noise"]
    assert max(rec["rms_move_over_du_max"]) <= 0.25 and rec["process_noise_scale"] < 1
    # One grid step (an eighth of a decade) more process noise breaks the bound.
    up = dataclasses.replace(noise, w_x=noise.w_x * rec["process_noise_scale"] * 10 ** (1 / 8),
                             w_y=tuple(w * rec["process_noise_scale"] * 10 ** (1 / 8) for w in noise.w_y))
    with pytest.raises(MpcCheckError, match="sensor noise"):
        design_laguerre_mpc(plant, MpcTuning(**base, noise=up, noise_bound=dataclasses.replace(bound, fit=False)))


def test_with_a_feedthrough_the_plant_loop_separates_into_controller_and_estimator():
    """With Dn in the augmented model the estimator's model is the plant: the plant loop's
    eigenvalues are those of A - B K and A (I - Kf C) (the boiler's level has a feedthrough)."""
    d = design_laguerre_mpc(boiler_mpc_plant(MVS, CVS, TS), MpcTuning(a=(0.7,), N=(6,), Np=100, R=(1.0, 0.3, 1.0),
                                                                       q_weights=(100.0, 1e4, 0.1)))
    assert d.checks["feedthrough_max_abs"] > 1e-5
    m = d.model
    Acl, _, _ = plant_loop(d.plant, d.K, d.Kf, m.C, m.A, m.B)
    loop = list(np.linalg.eigvals(Acl))
    parts = np.concatenate([np.linalg.eigvals(m.A - m.B @ d.K), np.linalg.eigvals(m.A @ (np.eye(m.n_states) - d.Kf @ m.C))])
    assert len(loop) == len(parts)
    for z in parts:  # matched one to one (repeated eigenvalues near 0.95: a loose tolerance)
        i = int(np.argmin(np.abs(np.array(loop) - z)))
        assert abs(loop[i] - z) < 1e-6
        loop.pop(i)


def test_a_design_unstable_at_another_load_is_refused_naming_it():
    """The first shipped weights (cheap feedwater, R 1e-3): stable at the design point, not at +100 kpph."""
    from design.plants.boiler_mpc import boiler_load_points

    plant = boiler_mpc_plant(MVS, CVS, TS)
    tuning = MpcTuning(a=(0.7,), N=(6,), Np=100, R=(1e-3, 0.3, 1.0), q_weights=(100.0, 1e4, 0.1))
    assert design_laguerre_mpc(plant, tuning).checks["plant_loop_spectral_radius"] < 1
    with pytest.raises(MpcCheckError, match=r"\+100 kpph") as info:
        design_laguerre_mpc(plant, tuning, boiler_load_points(MVS, CVS, TS, loads_kpph=(30.0, 100.0)))
    rho = {p["label"]: p["spectral_radius"] for p in info.value.checks["operating_points"]}
    assert rho["+30 kpph"] < 1 < rho["+100 kpph"]
