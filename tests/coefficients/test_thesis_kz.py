"""The thesis's printed K(z) through the loader: its K22 is unstable as printed (|z| = 1.018)."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from design.plants.boiler_io import boiler_fields
from design.plants.boiler_thesis import CH4_TS, ch4_z_domain
from design.lti_emit import anti_windup_gain, discrete_document
from fieldloop_cli.main import cli
from protocol.coefficients import MARGINAL, CoefficientError, MarginalControllerWarning, load_coefficients, seal
from simplant.boiler_header import BoilerHeader


def _write(tmp_path, declared):
    k = ch4_z_domain()
    Kaw, aw = anti_windup_gain(k["A"], k["B"], k["C"], k["D"])
    doc = discrete_document(k["A"], k["B"], k["C"], k["D"], Kaw, aw, CH4_TS, boiler_fields(BoilerHeader(), CH4_TS),
                            plant="boiler_header", design_method="thesis-ch4-z-domain", design={})
    doc["controller"]["declared_stable"] = declared
    path = tmp_path / "kz.json"
    path.write_text(json.dumps(seal(doc)))
    return path


def test_the_printed_k22_has_poles_outside_the_unit_circle():
    A = ch4_z_domain()["A"]
    assert max(abs(np.linalg.eigvals(A[3:6, 3:6]))) == pytest.approx(1.018, abs=5e-4)
    assert max(abs(np.linalg.eigvals(A[:3, :3]))) < 1 and max(abs(np.linalg.eigvals(A[6:, 6:]))) < 1


def test_declared_stable_it_is_rejected_naming_its_spectral_radius(tmp_path, db):
    with pytest.raises(CoefficientError, match=r"declared stable but its spectral radius is 1\.018"):
        load_coefficients(_write(tmp_path, True), db=db)


def test_declared_not_stable_it_is_still_rejected_as_an_unstable_controller(tmp_path, db):
    with pytest.raises(CoefficientError, match=r"spectral radius 1\.018.*declare it 'marginal, accepted as is'"):
        load_coefficients(_write(tmp_path, False), db=db)


def test_declared_marginal_it_needs_the_override(tmp_path, db):
    with pytest.raises(CoefficientError, match=r"declared_stable.*override"):
        load_coefficients(_write(tmp_path, MARGINAL), db=db)


def test_with_the_override_it_loads_with_a_warning(tmp_path, db):
    with pytest.warns(MarginalControllerWarning, match=r"spectral radius is 1\.018"):
        coeffs = load_coefficients(_write(tmp_path, MARGINAL), db=db, accept_marginal=True)
    assert coeffs.controller.declared_stable == MARGINAL


def test_hil_refuses_it_without_the_flag_and_warns_with_it(tmp_path):
    path = _write(tmp_path, MARGINAL)
    refused = CliRunner().invoke(cli, ["hil", "--coeffs", str(path), "--zenoh", "off", "--minutes", "2",
                                       "--out", str(tmp_path), "--no-plot"])
    assert refused.exit_code != 0 and "override" in refused.output
    ran = CliRunner().invoke(cli, ["hil", "--coeffs", str(path), "--zenoh", "off", "--minutes", "2",
                                   "--out", str(tmp_path), "--no-plot", "--accept-marginal", "--json",
                                   "--channel", "kz-cli"])
    assert ran.exit_code == 0, ran.output
    assert "warning:" in ran.output and "1.018" in ran.output
