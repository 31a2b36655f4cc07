"""Hot deployment and status over real Zenoh (peer, 127.0.0.1) into a loop in virtual time."""

import json
import time
from pathlib import Path

import numpy as np
import pytest

from protocol.coefficients import seal
from runtime.commands import Rollback, SetMode
from runtime.modes import LoopMode
from protocol.coefficients import load_coefficients
from tests.runtime.deploy_bench import DeployBench

REPO = Path(__file__).resolve().parents[2]
PI = REPO / "examples" / "boiler_pi.json"
HIGH = REPO / "examples" / "boiler_pi_high_load.json"


@pytest.fixture
def bench(db, request):
    b = DeployBench(db, f"deploy-{request.node.name}")
    yield b
    b.close()


def _broken_files():
    good = json.loads(PI.read_text())
    def tampered():
        doc = json.loads(PI.read_text())
        doc["controller"]["D"][1][1] *= 10  # hash no longer matches
        return json.dumps(doc).encode()
    def resealed(mutate):
        doc = json.loads(PI.read_text())
        doc.pop("sha256")
        mutate(doc)
        return json.dumps(seal(doc)).encode()
    return {
        "truncated": PI.read_bytes()[:200],
        "not utf-8": b"\xff\xfe" + PI.read_bytes(),
        "tampered": tampered(),
        "nan": PI.read_bytes().replace(b'"declared_stable": false', b'"declared_stable": NaN', 1),
        "unstable": resealed(lambda d: d["controller"].update(declared_stable=True)),
        "wrong Ts": resealed(lambda d: d.update(Ts=0.5)),
        "unknown signal": resealed(lambda d: d["bindings"]["inputs"][0].update(signal="BoilerSensors.Nope")),
        "empty": b"",
        "good file, wrong expected hash": json.dumps(good).encode(),
    }


def test_a_series_of_broken_files_never_disturbs_the_loop(db, request):
    reference = DeployBench(db, f"ref-{request.node.name}", zenoh=False)
    deployed = DeployBench(db, f"dep-{request.node.name}")
    try:
        reference.step(300)
        answers = {}
        broken = _broken_files()
        names = list(broken)
        deployed.step(100)  # the load step at cycle 100: deploy during the transient
        for i, name in enumerate(names):
            sha = "0" * 64 if name.startswith("good file") else None
            answers[name] = deployed.client.deploy(broken[name], name="pi", sha256=sha)
            deployed.step(5)
        deployed.step(300 - 100 - 5 * len(names))
        for name, answer in answers.items():
            assert answer["accepted"] is False and answer["refusal"] == "REJECTED_FILE", name
            assert answer["reason"], name
        assert "hash mismatch" in answers["tampered"]["reason"]
        assert "Ts" in answers["wrong Ts"]["reason"] and "Nope" in answers["unknown signal"]["reason"]
        assert np.array_equal(deployed.log.view("u"), reference.log.view("u"))
        assert deployed.link.rejected == len(names)
    finally:
        reference.close()
        deployed.close()


def test_a_valid_file_is_staged_and_switched_bumplessly_at_a_cycle_boundary(bench):
    bench.step(150)
    answer = bench.ask_during_cycles(lambda: bench.client.deploy(HIGH, name="high"))
    assert answer["accepted"] and answer["cycle"] == 150
    u = bench.log.view("u")
    assert np.array_equal(u[150], u[149])  # the switching cycle repeats the applied output
    status = bench.ask_during_cycles(bench.client.status)
    high_sha = load_coefficients(HIGH).sha256
    assert {c["name"]: c["sha256"] for c in status["controllers"]}["high"] == high_sha
    assert {l["controller"] for l in status["loops"]} == {"high"}


def test_redeploying_a_name_keeps_the_previous_file_for_rollback(bench):
    bench.step(120)
    answer = bench.ask_during_cycles(lambda: bench.client.deploy(HIGH, name="pi"))
    assert answer["accepted"]
    assert bench.sup.controller("pi").sha256 == load_coefficients(HIGH).sha256
    rolled = bench.ask_during_cycles(lambda: bench.client.command(Rollback()))
    assert rolled["accepted"]
    assert bench.sup.controller("pi").sha256 == load_coefficients(PI).sha256
    again = bench.ask_during_cycles(lambda: bench.client.command(Rollback()))
    assert not again["accepted"] and again["refusal"] == "NOTHING_TO_ROLL_BACK"


def test_commands_over_zenoh_go_through_the_same_handler(bench):
    bench.step(10)
    answer = bench.ask_during_cycles(lambda: bench.client.command(SetMode("FiringRate", LoopMode.MANUAL)))
    assert answer["accepted"] and answer["detail"] == ["FiringRate"]
    assert bench.sup.modes[1] == LoopMode.MANUAL
    refused = bench.ask_during_cycles(lambda: bench.client.command(SetMode("Nope", LoopMode.AUTO)))
    assert not refused["accepted"] and "Nope" in refused["reason"]


def test_the_active_configuration_can_be_queried_at_any_time(bench):
    bench.step(3)
    status = bench.ask_during_cycles(bench.client.status)
    assert status["cycle"] == 3
    assert [l["mode"] for l in status["loops"]] == ["AUTO", "AUTO", "AUTO"]
    assert status["controllers"][0]["sha256"] == load_coefficients(PI).sha256


def test_every_cycle_is_published_as_telemetry(db, request):
    from runtime.telemetry import TelemetryPublisher, TelemetryRing, telemetry_key

    b = DeployBench(db, f"tel-{request.node.name}")
    try:
        ring = TelemetryRing(b.sup.io, capacity=64)
        b.executor.telemetry = ring
        samples = []
        sub = b.client.session.declare_subscriber(telemetry_key("test"),
                                                  lambda s: samples.append(json.loads(s.payload.to_bytes())))
        publisher = TelemetryPublisher(b.link.session, "test", b.sup.io, ring, period_s=0.005)
        deadline = time.monotonic() + 10.0
        while not samples and time.monotonic() < deadline:  # until the subscriber's interest has reached the runtime
            b.step(1)
            time.sleep(0.01)
        assert samples, "no telemetry sample arrived within 10 s"
        first = samples[0]["k"]
        b.step(120)  # more than the ring: the publisher keeps up or counts what it dropped
        publisher.close()
        deadline = time.monotonic() + 5.0  # the last puts are still in flight on loopback
        while time.monotonic() < deadline and samples[-1]["k"] != b.executor.k - 1:
            time.sleep(0.01)
        sub.undeclare()
        ks = [s["k"] for s in samples]
        assert ks == sorted(ks) and ks[-1] == b.executor.k - 1
        assert len(ks) + publisher.dropped >= b.executor.k - first
        last = samples[-1]
        assert set(last["modes"].values()) == {"AUTO"} and set(last["u"]) == {"FeedwaterFlow", "FiringRate", "SprayFlow"}
    finally:
        b.close()
