"""Bindings must follow the DBC's directions and frames; odd sample periods and nesting."""

import json

import pytest

from protocol.coefficients import CoefficientError, load_coefficients, seal
from protocol.database import load_database
from tests.conftest import BASELINE

DB = load_database()


def _baseline():
    return json.loads(BASELINE.read_text())


def _reshaped_baseline():
    """The shipped PI without its design plant, for variants that change the controller's shape
    (the design plant would no longer fit it; the binding rules, not the closed loop, are under test)."""
    doc = _baseline()
    doc.pop("design_plant")
    return doc


def _rejected(tmp_path, document, path_prefix, match=None):
    f = tmp_path / "c.json"
    f.write_text(json.dumps(seal(document)))
    with pytest.raises(CoefficientError) as info:
        load_coefficients(f, db=DB)
    assert info.value.path.startswith(path_prefix), info.value
    assert str(info.value).startswith(info.value.path + ": ")
    if match:
        assert match in str(info.value)
    return info.value


@pytest.mark.parametrize(
    "signal, match",
    [
        ("BoilerSensors.E2E_CRC", "integrity field"),
        ("BoilerActuators.FiringRate", "sent by the runtime itself"),
        ("Heartbeat_Plant.NodeState", "not E2E protected"),
    ],
)
def test_an_input_must_be_a_protected_measurement_from_another_node(tmp_path, signal, match):
    doc = _baseline()
    doc["bindings"]["inputs"][1]["signal"] = signal
    doc["operating_point"]["setpoints"][1] = 0.0
    _rejected(tmp_path, doc, "$.", match)


@pytest.mark.parametrize(
    "signal, match",
    [
        ("BoilerActuators.E2E_Counter", "integrity field"),
        ("RuntimeStatus.CycleCounter", "status frame"),
        ("BoilerSensors.SteamTemp", "not sent by the Runtime node"),
    ],
)
def test_an_output_must_be_a_command_the_runtime_sends(tmp_path, signal, match):
    doc = _baseline()
    doc["bindings"]["outputs"][2]["signal"] = signal
    doc["limits"]["u_min"][2], doc["limits"]["u_max"][2], doc["operating_point"]["u0"][2] = 0.0, 1.0, 0.5
    _rejected(tmp_path, doc, "$.", match)


def test_a_controller_may_own_only_some_commands_of_a_frame(tmp_path):
    doc = _reshaped_baseline()
    # Drop the spray loop entirely: a 2x2 controller that leaves SprayFlow unbound.
    c = doc["controller"]
    c["A"] = [row[:2] for row in c["A"][:2]]
    c["B"] = [row[:2] for row in c["B"][:2]]
    c["C"] = [row[:2] for row in c["C"][:2]]
    c["D"] = [row[:2] for row in c["D"][:2]]
    c["Kaw"] = [row[:2] for row in c["Kaw"][:2]]
    for group in ("operating_point", "limits"):
        for key, value in doc[group].items():
            doc[group][key] = value[:2]
    doc["bindings"]["inputs"] = doc["bindings"]["inputs"][:2]
    doc["bindings"]["outputs"] = doc["bindings"]["outputs"][:2]
    f = tmp_path / "c.json"
    f.write_text(json.dumps(seal(doc)))
    coeffs = load_coefficients(f, db=DB)  # the supervisor fills SprayFlow from its own source
    assert [b.signal_name for b in coeffs.outputs] == ["FeedwaterFlow", "FiringRate"]


def test_an_operator_command_is_not_a_measurement(tmp_path):
    doc = _baseline()
    doc["bindings"]["inputs"][0]["signal"] = "RuntimeCommand.Value"
    _rejected(tmp_path, doc, "$.bindings.inputs[0].signal", "operator commands")


@pytest.mark.parametrize("ts", [1e-300, 1e-5, 1e300])
def test_a_sample_period_outside_the_supported_range_is_rejected(tmp_path, ts):
    doc = _baseline()
    doc["Ts"] = ts
    _rejected(tmp_path, doc, "$.Ts", "supported")


def test_deeply_nested_json_is_rejected_not_a_crash(tmp_path):
    f = tmp_path / "deep.json"
    f.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(CoefficientError) as info:
        load_coefficients(f, db=DB)
    assert info.value.path == "$"


def test_the_hash_is_rfc8785_so_number_spelling_does_not_matter(tmp_path):
    doc = _baseline()
    text = json.dumps(doc).replace('"Ts": 6.0', '"Ts": 6')
    f = tmp_path / "respelled.json"
    f.write_text(text)
    assert load_coefficients(f, db=DB).sha256 == doc["sha256"]


def test_the_thesis_printed_k22_declared_stable_is_rejected(tmp_path):
    # Digest 3c: K22 = [0.0003238, -0.0009514, 0.0009314, -0.0003039] / [1, -2.97, 2.941, -0.9708]
    # at Ts = 6 s; four-digit rounding puts its poles at |z| = 1.018.
    from scipy.signal import tf2ss

    A22, B22, C22, D22 = tf2ss([0.0003238, -0.0009514, 0.0009314, -0.0003039], [1, -2.97, 2.941, -0.9708])
    doc = _reshaped_baseline()
    n = 3
    # Loop 2 (firing <- header pressure) gets K22; loops 1 and 3 keep a pure gain.
    A = A22.tolist()
    B = [[0.0, float(B22[i, 0]), 0.0] for i in range(n)]
    C = [[0.0] * n, [float(v) for v in C22[0]], [0.0] * n]
    D = [[60.0, 0, 0], [0, float(D22[0, 0]), 0], [0, 0, 0.012]]
    doc["controller"] = {"A": A, "B": B, "C": C, "D": D, "Kaw": [[0.0] * 3 for _ in range(n)], "declared_stable": True}
    error = _rejected(tmp_path, doc, "$.controller.A", "spectral radius")
    assert "1.018" in str(error)
