"""protocol.coefficients, the ``output_constraints`` block of kind laguerre_mpc: soft bands on
measured outputs. The loader recomputes the band rows and refuses a malformed or disagreeing
block, naming the field; the valid document is a boiler firing-rate MPC that tracks the header
pressure and bands the steam temperature it does not track (design.laguerre.output_constraints)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.coefficients import BAND_INSTANTS_MAX, CoefficientError, parse_coefficients, seal
from tests.mpc_bands_case import banded_boiler_document

BLOCK = "$.controller.output_constraints"


@pytest.fixture(scope="module")
def banded_document() -> dict:
    return banded_boiler_document()


@pytest.fixture
def document(banded_document) -> dict:
    return copy.deepcopy(banded_document)


def rejected(document: dict, path: str) -> CoefficientError:
    with pytest.raises(CoefficientError) as info:
        parse_coefficients(seal(document))
    assert info.value.path == path, info.value
    return info.value


def test_the_band_rows_the_loader_recomputes_equal_the_files(document):
    c = parse_coefficients(seal(document)).controller
    block = document["controller"]["output_constraints"]
    assert c.bands.names == ("steam_temperature",) and c.bands.outputs == (1,) and c.bands.instants == (1, 2, 5, 10, 30)
    assert np.array_equal(c.bands.M_y, np.array(block["M_y"])) and np.array_equal(c.bands.P_y, np.array(block["P_y"]))
    assert not c.bands.M_y.flags.writeable


def test_an_untracked_band_output_is_not_an_unstable_mode_of_the_loop(document):
    # Tracking weight 0: its K column is 0 and its own eigenvalue 1 in A - B K is the output's level.
    c = parse_coefficients(seal(document)).controller
    assert not np.any(c.K[:, c.n_plant_states + 1])


@pytest.mark.parametrize("field", ["M_y", "P_y"])
def test_a_band_row_that_disagrees_with_the_prediction_is_named(document, field):
    rows = document["controller"]["output_constraints"][field]
    rows[3][0] += 1e-3 * max(abs(v) for row in rows for v in row)
    rejected(document, f"{BLOCK}.{field}[3]")


@pytest.mark.parametrize("field, value, path", [
    ("outputs", ["header_pressure", "header_pressure"], f"{BLOCK}.outputs[1]"),
    ("outputs", ["feedwater_flow"], f"{BLOCK}.outputs[0]"),
    ("outputs", [], f"{BLOCK}.outputs"),
    ("instants", [0, 1, 2, 5, 10], f"{BLOCK}.instants[0]"),
    ("instants", [1, 2, 5, 30, 10], f"{BLOCK}.instants[4]"),
    ("instants", [1, 2, 5, 10, 61], f"{BLOCK}.instants[4]"),
    ("instants", list(range(1, BAND_INSTANTS_MAX + 2)), f"{BLOCK}.instants"),
    ("y_min", [501.0], f"{BLOCK}.y_min[0]"),
    ("weight", [0.0], f"{BLOCK}.weight[0]"),
    ("weight", [1e16], f"{BLOCK}.weight[0]"),
    ("y_max", [501.0, 502.0], f"{BLOCK}.y_max"),
])
def test_a_malformed_band_is_refused_naming_the_field(document, field, value, path):
    document["controller"]["output_constraints"][field] = value
    rejected(document, path)


def test_an_unknown_or_missing_band_field_is_refused(document):
    block = document["controller"]["output_constraints"]
    block["extra"] = 1
    rejected(document, f"{BLOCK}.extra")
    del block["extra"], block["weight"]
    rejected(document, f"{BLOCK}.weight")


_JUNK = st.one_of(st.none(), st.booleans(), st.integers(-5, 100), st.floats(allow_nan=False, allow_infinity=False),
                  st.text(max_size=5), st.lists(st.integers(-3, 70), max_size=6),
                  st.lists(st.lists(st.floats(-1, 1), max_size=3), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(-2**53 + 1, 2**53 - 1), max_size=2))  # JSON-safe: sealable


@settings(max_examples=60, deadline=None)
@given(field=st.sampled_from(["outputs", "y_min", "y_max", "weight", "instants", "M_y", "P_y"]), junk=_JUNK)
def test_any_malformed_band_field_is_refused_under_the_block(banded_document, field, junk):
    document = copy.deepcopy(banded_document)
    block = document["controller"]["output_constraints"]
    if junk == block[field]:
        return
    block[field] = junk
    try:
        parse_coefficients(seal(document))
    except CoefficientError as exc:
        assert exc.path.startswith(BLOCK), exc
    else:  # only a value the loader reads as the same band may pass
        assert field in ("y_min", "y_max", "weight") and isinstance(junk, list)
