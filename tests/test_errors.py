"""Every ``(field, reason)`` error is a :class:`protocol.errors.ConfigurationError`: one place
stores ``field`` and ``reason`` and writes ``"{field}: {reason}"``."""

import pytest

from design.discretize import DiscretizeError
from design.laguerre.network import LaguerreError
from design.laguerre.plant import MpcPlantError
from design.laguerre.synthesis import MpcDesignError
from design.plant_import import PlantImportError
from design.plant_model import PlantModelError
from design.simc import SimcError
from protocol.bus_contract import BindingMapError
from protocol.coefficients import CoefficientError
from protocol.errors import ConfigurationError, ProtocolError
from protocol.plant_file import PlantFileError
from runtime.commands import CommandError
from simplant.callable_plant import PlantCallableError

FIELD_ERRORS = (
    CoefficientError, PlantFileError, BindingMapError, CommandError, MpcPlantError, LaguerreError,
    MpcDesignError, PlantModelError, PlantImportError, DiscretizeError, SimcError, PlantCallableError,
)
PATH_ERRORS = (CoefficientError, PlantModelError, DiscretizeError)  # also ``.path``, the JSON path


@pytest.mark.parametrize("cls", FIELD_ERRORS, ids=lambda cls: cls.__name__)
def test_a_field_error_is_a_configuration_error_with_its_field_and_reason(cls):
    error = cls("$.Ts", "must be positive")
    assert isinstance(error, ConfigurationError) and isinstance(error, ProtocolError)
    assert isinstance(error, ValueError)
    assert (error.field, error.reason, str(error)) == ("$.Ts", "must be positive", "$.Ts: must be positive")


@pytest.mark.parametrize("cls", FIELD_ERRORS, ids=lambda cls: cls.__name__)
def test_no_field_error_stores_field_and_reason_itself(cls):
    """Only ConfigurationError's constructor takes them (PlantFileError's adds ``source``)."""
    for klass in cls.__mro__[: cls.__mro__.index(ConfigurationError)]:
        assert "__init__" not in vars(klass) or klass is PlantFileError, klass


@pytest.mark.parametrize("cls", PATH_ERRORS, ids=lambda cls: cls.__name__)
def test_path_is_the_field_and_read_only(cls):
    error = cls("$.controller.A[0]", "not finite")
    assert error.path == error.field == "$.controller.A[0]"
    with pytest.raises(AttributeError):
        error.path = "$"


def test_a_plant_file_error_keeps_its_source():
    error = PlantFileError("$.inputs[1].max", "below min", source="p.json")
    assert (error.field, error.reason, error.source) == ("$.inputs[1].max", "below min", "p.json")
    assert str(error) == "p.json: $.inputs[1].max: below min"
    assert str(PlantFileError("$", "empty")) == "$: empty"
