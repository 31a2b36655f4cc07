"""Shared fixtures: the packaged DBC and the shipped baseline coefficient file."""

from pathlib import Path

import pytest

from protocol.coefficients import load_coefficients
from protocol.database import load_database

REPO = Path(__file__).resolve().parents[1]
BASELINE = REPO / "examples" / "boiler_pi.json"


@pytest.fixture(scope="session")
def db():
    return load_database()


@pytest.fixture(scope="session")
def baseline_coeffs(db):
    return load_coefficients(BASELINE, db=db)
