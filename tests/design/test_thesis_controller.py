"""The thesis's chapter-3 overlapping controller, discretized and run on the boiler as printed."""

import numpy as np
import pytest
from click.testing import CliRunner

from design.plants.boiler_thesis import CH3_PARTIAL_OVERLAPPING, ch3_partial_overlapping
from design.linearize import linearize
from design.lmi.common import closed_loop_matrix
from fieldloop.boiler import HilConfig, run_hil
from fieldloop.hil import BusConfig
from fieldloop_cli.main import cli
from protocol.coefficients import load_coefficients
from simplant.boiler_header import BoilerHeader


def test_first_order_sections_reproduce_each_printed_transfer_function():
    c = ch3_partial_overlapping()
    for s in (0.01j, 0.3j, 2.0j):
        K = c["Ck"] @ np.linalg.solve(s * np.eye(4) - c["Ak"], c["Bk"]) + c["Dk"]
        for i, j, b1, b0, a in CH3_PARTIAL_OVERLAPPING:
            assert K[i, j] == pytest.approx((b1 * s + b0) / (s + a))
        assert K[0, 1] == 0 and K[2, 0] == 0


def test_on_this_plant_the_printed_controller_leaves_a_slow_unstable_pair():
    # Documented finding (docs/lmi.md): the continuous closed loop with the linearized plant.
    lin = linearize(BoilerHeader())
    eig = np.linalg.eigvals(closed_loop_matrix(lin.A, lin.B, lin.C, ch3_partial_overlapping(), lin.D))
    assert 0 < eig.real.max() < 1e-3


@pytest.mark.parametrize("method", ["zoh", "tustin"])
def test_the_discretized_controller_is_emitted_and_runs_in_hil(tmp_path, db, method):
    out = tmp_path / f"thesis_{method}.json"
    result = CliRunner().invoke(cli, ["design", "thesis", "--discretize", method, "-o", str(out)])
    assert result.exit_code == 0, result.output
    coeffs = load_coefficients(out, db=db)
    report, _ = run_hil(coeffs, db, BusConfig("virtual", f"thesis-{method}"), HilConfig(minutes=20))
    assert report.cycles == 201 and report.integrity_errors == 0
