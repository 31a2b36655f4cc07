"""design.laguerre.output_constraints: band rows by the prediction recursion, checked against
dlsim and matrix powers; bands and instants refused naming the option; untracked CVs."""

from __future__ import annotations

import numpy as np
import pytest

from design.laguerre import MpcDesignError, MpcTuning, OutputBand, OutputBandError, design_bands, design_laguerre_mpc
from design.laguerre.output_constraints import band_rows, independent_rows
from design.plants.boiler_mpc import boiler_mpc_plant

TS = 6.0


@pytest.fixture(scope="module")
def design():
    plant = boiler_mpc_plant(["firing_rate"], ["header_pressure", "steam_temperature"], TS)
    return plant, design_laguerre_mpc(plant, MpcTuning(a=(0.7,), N=(4,), Np=60, R=(0.3,), q_weights=(1.0, 0.0)))


def test_the_band_rows_equal_an_independent_simulation(design):
    _, d = design
    M, P = band_rows(d.model, d.networks, [1, 0], (1, 7, 60))
    M_ref, P_ref = independent_rows(d.model, d.networks, [1, 0], (1, 7, 60))
    assert np.max(np.abs(M - M_ref)) <= 1e-9 * np.max(np.abs(M_ref))
    assert np.max(np.abs(P - P_ref)) <= 1e-9 * np.max(np.abs(P_ref))
    # Instant 1: only the first move acts, through B: C_b B L(0)'.
    assert M[0] == pytest.approx(d.model.B[d.model.n_plant_states + 1, 0] * d.networks[0].L0, rel=1e-12)


def test_an_untracked_cv_is_predicted_not_tracked(design):
    plant, d = design
    n = plant.n_states
    assert not np.any(d.Psi[:, n + 1]) and not np.any(d.K[:, n + 1])
    assert d.checks["closed_loop_spectral_radius"] < 1.0 and d.checks["plant_loop_dc_gain_error"] < 1e-6


def test_every_cv_untracked_is_refused(design):
    plant, _ = design
    with pytest.raises(MpcDesignError, match="at least one CV must be tracked"):
        design_laguerre_mpc(plant, MpcTuning(a=(0.7,), N=(4,), Np=60, R=(0.3,), q_weights=(0.0, 0.0)))


@pytest.mark.parametrize("bands, instants, match", [
    ([OutputBand("drum_level", 0.9, 1.1, 1.0)], (1, 2), "not a CV"),
    ([OutputBand("steam_temperature", 495, 505, 1.0)] * 2, (1, 2), "two bands"),
    ([OutputBand("steam_temperature", 495, 505, 1.0)], (0, 2), "band_instants"),
    ([OutputBand("steam_temperature", 495, 505, 1.0)], (1, 61), "band_instants"),
    ([OutputBand("steam_temperature", 495, 505, 1.0)], (3, 2), "band_instants"),
    ([], (1, 2), "at least one band"),
])
def test_a_bad_band_choice_is_refused(design, bands, instants, match):
    plant, d = design
    with pytest.raises(OutputBandError, match=match):
        design_bands(d.model, d.networks, plant.cv_names, bands, instants, 60)


@pytest.mark.parametrize("y_min, y_max, weight", [(505, 495, 1.0), (495, 505, 0.0), (495, float("nan"), 1.0)])
def test_a_bad_band_is_refused_when_made(y_min, y_max, weight):
    with pytest.raises(OutputBandError):
        OutputBand("steam_temperature", y_min, y_max, weight)
