"""The shipped boiler MPC files on the nonlinear plant over the bus: no loop they control is worse
than the PI baseline on the main job, and the loop settles.

The main job is :func:`fieldloop.boiler.run_hil` with :class:`~fieldloop.boiler.HilConfig`'s
defaults (60 min, a 30 kpph header-load step at minute 10, virtual time). IAE is compared
with a relative margin of :data:`MARGIN` (2 %) for other machines' float differences; the
figures on the 2-vCPU reference machine are in docs/mpc.md (MPC/PI IAE ratios 0.10, 0.74,
0.08 for the 3x3 file, 0.50 for the firing file's header loop). Settled: over the last
:data:`WINDOW_MIN` minutes every measured error within :data:`SETTLED` (a few sensor quanta,
in the signal's unit), and the true final error too.
"""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from fieldloop.boiler import HilConfig, run_hil
from fieldloop.hil import BusConfig
from fieldloop_cli.main import cli
from protocol.coefficients import load_coefficients
from tests.conftest import BASELINE, REPO

MARGIN = 0.02  # relative, on IAE: float differences between machines
WINDOW_MIN = 10.0
# Per bound signal: a few DBC quanta (level 1 mm, header 0.1 kPa, temperature 0.1 degC).
SETTLED = {"BoilerSensors.DrumLevel": 0.005, "BoilerSensors.HeaderPressure": 0.0003, "BoilerSensors.SteamTemp": 0.5}
# The loops each shipped file claims (docs/mpc.md): every loop it controls.
SHIPPED = {
    "boiler_mpc.json": ("BoilerSensors.DrumLevel", "BoilerSensors.HeaderPressure", "BoilerSensors.SteamTemp"),
    "boiler_mpc_firing.json": ("BoilerSensors.HeaderPressure",),
}


def _main_job(coeffs, db, channel):
    report, log = run_hil(coeffs, db, BusConfig("virtual", channel), HilConfig())
    return {b.signal: fig for b, fig in zip(coeffs.inputs, report.loops)}, report, log


@pytest.fixture(scope="module")
def pi(db):
    figures, report, _ = _main_job(load_coefficients(BASELINE, db=db), db, "mpc-hil-pi")
    return figures


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_the_shipped_mpc_is_no_worse_than_the_pi_in_every_loop_it_controls_and_settles(name, db, pi):
    coeffs = load_coefficients(REPO / "examples" / name, db=db)
    assert coeffs.kind == "laguerre_mpc"
    assert {b.signal for b in coeffs.inputs} == set(SHIPPED[name])  # every loop it controls is claimed
    figures, report, log = _main_job(coeffs, db, f"mpc-hil-{name}")
    assert report.fallback_cycles == 0 and report.integrity_errors == 0
    for signal in SHIPPED[name]:
        mpc, ref = figures[signal], pi[signal]
        assert mpc.iae <= (1.0 + MARGIN) * ref.iae, (signal, mpc.iae, ref.iae)
        assert abs(mpc.final_error) < SETTLED[signal], (signal, mpc.final_error)
    window = log.view("t") >= log.view("t")[-1] - 60.0 * WINDOW_MIN
    errors = np.abs(log.view("setpoint") - log.view("y"))[window]
    for j, signal in enumerate(log.input_names):
        if signal in SHIPPED[name]:
            assert np.max(errors[:, j]) < SETTLED[signal], (signal, np.max(errors[:, j]))


def test_design_mpc_verify_hil_prints_the_design_next_to_the_pi(tmp_path):
    """The firing-rate design of docs/mpc.md with --verify-hil (two main-job runs)."""
    report = tmp_path / "r.json"
    result = CliRunner().invoke(cli, [
        "design", "mpc", "--plant", "boiler_header", "--mv", "firing_rate", "--cv", "header_pressure",
        "--a", "0.7", "--N", "6", "--Np", "100", "--R", "0.3", "--u-min", "0.25", "--u-max", "1",
        "--du-max", "0.016", "--ts", "6", "--report", str(report), "--verify-hil"])
    assert result.exit_code == 0, result.output
    assert "HIL verification" in result.output and "BoilerSensors.HeaderPressure" in result.output
    verdict = json.loads(report.read_text())["verify_hil"]
    assert verdict["reference"].endswith("boiler_pi.json") and verdict["no_worse"]
    (loop,) = verdict["loops"]
    assert loop["signal"] == "BoilerSensors.HeaderPressure"
    assert loop["candidate"]["iae"] <= (1.0 + MARGIN) * loop["reference"]["iae"]


def test_against_without_verify_hil_is_a_usage_error(tmp_path):
    result = CliRunner().invoke(cli, ["design", "mpc", "--plant", "boiler_header", "--against", str(BASELINE),
                                      "--report", str(tmp_path / "r.json")])
    assert result.exit_code != 0 and "--verify-hil" in result.output
