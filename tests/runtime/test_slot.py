"""A rejected coefficient file never replaces the one in force."""

import json

import pytest

from protocol.coefficients import CoefficientError
from runtime.slot import CoefficientSlot
from tests.conftest import BASELINE


def test_a_rejected_file_leaves_the_active_set_in_place(tmp_path, db):
    slot = CoefficientSlot(db)
    good = slot.load(BASELINE)
    tampered = json.loads(BASELINE.read_text())
    tampered["controller"]["D"][0][0] *= 10.0  # edited after sealing
    bad = tmp_path / "tampered.json"
    bad.write_text(json.dumps(tampered))
    with pytest.raises(CoefficientError, match=r"\$\.sha256"):
        slot.load(bad)
    assert slot.active is good
    assert slot.rejections[-1].path == "$.sha256"


def test_a_valid_file_replaces_the_active_set(db):
    slot = CoefficientSlot(db)
    first = slot.load(BASELINE)
    second = slot.load(BASELINE)
    assert slot.active is second and second is not first
