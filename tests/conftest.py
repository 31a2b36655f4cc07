"""Shared fixtures: the packaged DBC and the shipped baseline coefficient file; the hypothesis
profile (no per-example deadline: on a loaded 2-core machine one example can take seconds); the
umask the tests' files are made under."""

import os
from pathlib import Path

import pytest
from hypothesis import settings

from fieldloop.process_bench import free_port  # noqa: F401  (the tests' free TCP port on 127.0.0.1)
from protocol.coefficients import load_coefficients
from protocol.database import load_database

REPO = Path(__file__).resolve().parents[1]
BASELINE = REPO / "examples" / "boiler_pi.json"

settings.register_profile("fieldloop", deadline=None)
settings.load_profile("fieldloop")


@pytest.fixture(scope="session", autouse=True)
def _standard_umask():
    """Files and directories the tests make get the modes umask 022 gives, whatever the runner's
    (002 makes them group-writable, and a trust file others could replace is refused:
    protocol.key_files.tampering). The tests of that refusal set their modes themselves."""
    previous = os.umask(0o022)
    yield
    os.umask(previous)


@pytest.fixture(scope="session")
def db():
    return load_database()


@pytest.fixture(scope="session")
def baseline_coeffs(db):
    return load_coefficients(BASELINE, db=db)
