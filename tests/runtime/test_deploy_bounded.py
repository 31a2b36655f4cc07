"""Deployments cost the cycle thread a bounded swap: the dependency analysis is a graph search
(checked against the old fixed-point iteration, kept here as the reference), everything costly
is prepared on the submitting thread, the number of loaded controllers and the event log are
bounded, and a reply never says TIMEOUT for something that was installed. Real Zenoh (peer,
127.0.0.1, a free port) where a deployment travels."""

import contextlib
import dataclasses
import json
import random
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st

import runtime.slots as slots
from fieldloop.remote import RuntimeClient
from protocol.coefficients import Binding, LtiController, load_coefficients, seal
from runtime.commands import Rollback
from runtime.io_map import runtime_io
from runtime.kernels import make_kernel
from runtime.supervisor import MAX_EVENTS, MAX_SLOTS, Deployment, Supervisor
from runtime.zenoh_link import ZenohLink
from simplant.node import Scenario
from tests.conftest import free_port
from tests.runtime.deploy_bench import DeployBench

REPO = Path(__file__).resolve().parents[2]
PI = REPO / "examples" / "boiler_pi.json"
EXAMPLES = sorted((REPO / "examples").glob("*.json"))


def _old_dependency(coeffs) -> np.ndarray:
    """The implementation this replaced (n boolean matrix products of n x n: O(n^4)), the reference."""
    c = coeffs.controller
    if coeffs.kind != "lti":
        return np.ones((len(coeffs.outputs), len(coeffs.inputs)), dtype=bool)
    n = c.A.shape[0]
    reach = np.abs(c.B) > 0
    a = (np.abs(c.A) > 0).astype(int)
    for _ in range(n):
        reach = reach | ((a @ reach.astype(int)) > 0)
    through = ((np.abs(c.C) > 0).astype(int) @ reach.astype(int)) > 0 if n else np.zeros_like(np.abs(c.D) > 0)
    return (np.abs(c.D) > 0) | through


def _with_matrices(base, A, B, C, D):
    """``base`` with an LTI controller of these matrices (only the sparsity pattern matters here)."""
    p, m = B.shape[1], C.shape[0]
    ctrl = LtiController(A=A, B=B, C=C, D=D, Kaw=np.zeros((A.shape[0], m)), declared_stable=False)
    return dataclasses.replace(base, kind="lti", controller=ctrl,
                               inputs=tuple(Binding(f"i{i}", f"M.I{i}") for i in range(p)),
                               outputs=tuple(Binding(f"o{j}", f"M.O{j}") for j in range(m)))


def _variant(setpoint: float, method: str = "pid") -> bytes:
    """The baseline PI with another drum level setpoint: a different file (hash) of the same shape."""
    doc = json.loads(PI.read_text())
    doc.pop("sha256")
    doc["operating_point"]["setpoints"][0] = setpoint
    doc["metadata"]["method"] = method
    return json.dumps(seal(doc)).encode()


def _big(n: int, seed: int = 0) -> bytes:
    """A dense, stable ``n``-state controller on the boiler's three loops (every output on every input)."""
    doc = json.loads(PI.read_text())
    for unsealed in ("sha256", "design_plant"):  # a random controller, not the designed one
        doc.pop(unsealed)
    rng = np.random.default_rng(seed)
    A = 0.6 * np.eye(n) + rng.uniform(0.0, 0.3 / n, (n, n))  # spectral radius about 0.75
    doc["controller"] = {
        "A": np.round(A, 7).tolist(), "B": np.round(rng.uniform(-1e-3, 1e-3, (n, 3)), 7).tolist(),
        "C": np.round(rng.uniform(-1e-3, 1e-3, (3, n)), 7).tolist(), "D": doc["controller"]["D"],
        "Kaw": np.zeros((n, 3)).tolist(), "declared_stable": True,
    }
    doc["metadata"]["method"] = f"dense-{n}"
    return json.dumps(seal(doc)).encode()


def _healthy_cycle(sup: Supervisor, k: int) -> None:
    """One supervisor cycle on measurements at their setpoints (no bus)."""
    y = np.array(sup.setpoints)
    y[np.isnan(y)] = 438.65
    p, m = len(y), len(sup.u)
    sup.update(k, y, np.ones(p, bool), np.zeros(p, bool), np.zeros(p, bool), np.array(sup.u), np.ones(m, bool))


@contextlib.contextmanager
def _cycling(sup: Supervisor, gaps=(0.01,), seed: int = 0):
    """A cycle thread for the duration: ``sup`` cycles, with a gap drawn from ``gaps`` after each."""
    stop, rng = threading.Event(), random.Random(seed)

    def cycles():
        k = 0
        while not stop.is_set():
            k += 1
            _healthy_cycle(sup, k)
            time.sleep(rng.choice(gaps))

    thread = threading.Thread(target=cycles)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(10.0)


@pytest.fixture
def bench(db, request):
    b = DeployBench(db, f"bounded-{request.node.name}", cycles=200, name="pid", scenario=Scenario(()),
                    bench="bounded", timeout_s=30.0)
    yield b
    b.close()


# --- the dependency analysis ---------------------------------------------------------------


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_the_dependency_pattern_of_every_shipped_example_is_unchanged(path):
    coeffs = load_coefficients(path)
    assert np.array_equal(slots.dependency(coeffs), _old_dependency(coeffs))


@st.composite
def _sparse_systems(draw):
    n, p, m = draw(st.integers(0, 24)), draw(st.integers(1, 4)), draw(st.integers(1, 4))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    density = draw(st.sampled_from([0.0, 0.02, 0.1, 0.3, 1.0]))

    def sparse(rows, cols):
        return np.where(rng.random((rows, cols)) < density, rng.normal(size=(rows, cols)), 0.0)

    return sparse(n, n), sparse(n, p), sparse(m, n), sparse(m, p)


@given(_sparse_systems())
def test_the_dependency_pattern_of_random_sparse_systems_is_unchanged(baseline_coeffs, system):
    coeffs = _with_matrices(baseline_coeffs, *system)
    assert np.array_equal(slots.dependency(coeffs), _old_dependency(coeffs))


def test_the_dependency_pattern_of_1000_states_takes_under_a_second(baseline_coeffs):
    rng = np.random.default_rng(7)
    n = 1000
    chain = np.eye(n, k=-1)  # the longest path: the search goes n levels deep
    dense = rng.random((n, n))
    for A in (chain, dense):
        B, C = np.zeros((n, 4)), np.zeros((3, n))
        B[0] = 1.0
        C[:, -1] = 1.0
        coeffs = _with_matrices(baseline_coeffs, A, B, C, np.zeros((3, 4)))
        t0 = time.perf_counter()
        dep = slots.dependency(coeffs)
        assert time.perf_counter() - t0 < 1.0
        assert dep.all()  # the last state is reached from the first, so every output sees every input


# --- the swap ----------------------------------------------------------------------------------


def test_a_300_state_deployment_swaps_in_without_delaying_its_cycle(bench):
    bench.executor.run(20)
    data, swaps = _big(300), []
    for _ in range(3):  # the same file again replaces it by name: a swap each time
        answer = bench.ask_during_cycles(lambda: bench.client.deploy(data, name="dense"))
        assert answer["accepted"], answer
        assert bench.log.k[answer["cycle"]] == answer["cycle"]
        swaps.append(float(bench.log.compute[answer["cycle"]]))
        bench.executor.run(3)
    # The old install built the slot here: ~6.7 s for 300 states. Now the swap cycle is an
    # ordinary one plus an alignment and a kernel step (about 1 ms here, 5 ms seen on a host
    # loaded three times over). 50 ms is three orders of magnitude below the old install and
    # leaves room for a busy CI host; the median of three for the scheduler preempting one.
    assert float(np.median(swaps)) < 50e-3, swaps
    status = bench.ask_during_cycles(bench.client.status)
    assert {loop["controller"] for loop in status["loops"]} == {"dense"}


def test_the_costly_part_of_a_deployment_runs_on_the_submitting_thread(bench, monkeypatch):
    threads = []
    original = slots.dependency
    monkeypatch.setattr(slots, "dependency", lambda coeffs: threads.append(threading.current_thread()) or
                        original(coeffs))
    bench.executor.run(5)
    answer = bench.ask_during_cycles(lambda: bench.client.deploy(_variant(0.95), name="other"))
    assert answer["accepted"], answer
    assert threads and threading.main_thread() not in threads  # the cycle ran on the main thread


# --- bounds ------------------------------------------------------------------------------------


def test_a_deployment_beyond_the_slot_limit_is_refused_naming_the_limit(db):
    sup = Supervisor(runtime_io(db), {"pid": load_coefficients(PI, db=db)})
    pi = load_coefficients(PI, db=db)
    futures = [sup.submit(Deployment(f"c{i}", pi, make_kernel(pi), activate=False)) for i in range(MAX_SLOTS)]
    _healthy_cycle(sup, 1)
    answers = [f.result(0) for f in futures]
    assert [a.accepted for a in answers] == [True] * (MAX_SLOTS - 1) + [False]
    assert f"{MAX_SLOTS} controllers are loaded" in answers[-1].reason and "roll back" in answers[-1].reason
    assert len(sup.controller_names) == MAX_SLOTS
    replace = sup.submit(Deployment("c3", pi, make_kernel(pi), activate=False))  # by name: still possible
    rollback = sup.submit(Rollback())
    again = sup.submit(Deployment("late", pi, make_kernel(pi), activate=False))
    _healthy_cycle(sup, 2)
    assert replace.result(0).accepted and rollback.result(0).accepted and not again.result(0).accepted
    rollback = sup.submit(Rollback())  # now c14, the newest addition, goes
    again = sup.submit(Deployment("late", pi, make_kernel(pi), activate=False))
    _healthy_cycle(sup, 3)
    assert rollback.result(0).accepted and again.result(0).accepted and "c14" not in sup.controller_names


def test_the_event_ring_keeps_the_newest_and_counts_the_dropped(db):
    sup = Supervisor(runtime_io(db), {"pid": load_coefficients(PI, db=db)})
    seen = []
    sup.set_event_sink(seen.append)
    for i in range(MAX_EVENTS + 5):
        sup.log_event("note", f"e{i}")
    assert len(sup.events) == MAX_EVENTS and sup.events_dropped == 5
    assert sup.events[0].detail == "e5" and sup.events[-1].detail == f"e{MAX_EVENTS + 4}"
    assert sup.snapshot()["events_dropped"] == 5
    assert len(seen) == MAX_EVENTS + 5  # the sink still sees every one


# --- replies -----------------------------------------------------------------------------------


def test_a_reply_never_says_timeout_for_a_deployment_that_was_installed(db):
    """A cycle thread with irregular gaps, some longer than the reply timeout, against a series of
    deployments: every TIMEOUT is a deployment that never happened, every acceptance one that did."""
    sup = Supervisor(runtime_io(db), {"pid": load_coefficients(PI, db=db)})
    port = free_port()
    link = ZenohLink(sup, db, "timeouts", listen=[f"tcp/127.0.0.1:{port}"], reply_timeout_s=0.05)
    client = RuntimeClient("timeouts", connect=[f"tcp/127.0.0.1:{port}"], timeout_s=30.0)
    try:
        answers = {}
        with _cycling(sup, gaps=(0.0, 0.01, 0.04, 0.05, 0.06, 0.2), seed=3):  # around the timeout, and past it
            for i in range(24):
                data = _variant(0.9 + 0.005 * i)
                answers[json.loads(data)["sha256"]] = client.deploy(data, name="pid", activate=False)
    finally:
        client.close()
        link.close()
    _healthy_cycle(sup, 10_000)  # anything still queued would be installed now
    installed = {e.detail.split()[2] for e in sup.events if e.kind == "deploy"}
    refusals = {a.get("refusal") for a in answers.values()}
    assert refusals <= {"NONE", "TIMEOUT"} and "TIMEOUT" in refusals and "NONE" in refusals, answers
    for sha, answer in answers.items():
        assert (sha[:12] in installed) is bool(answer["accepted"]), answer


# --- trusted keys ------------------------------------------------------------------------------


def test_with_trusted_keys_only_a_deployment_signed_by_one_of_them_is_installed(db, tmp_path):
    from protocol.signing import TrustedKeys, generate_keypair, sign_document

    ours, _ = generate_keypair(tmp_path / "trusted", "ops")
    theirs, _ = generate_keypair(tmp_path / "elsewhere", "intruder")
    doc = json.loads(PI.read_text())
    signed = sign_document(doc, ours)
    tampered = json.loads(json.dumps(signed))
    tampered["operating_point"]["setpoints"][0] = 0.9
    files = {"unsigned": doc, "untrusted": sign_document(doc, theirs), "tampered": seal(tampered)}
    sup = Supervisor(runtime_io(db), {"pid": load_coefficients(PI, db=db)})
    port = free_port()
    trusted = TrustedKeys.load(tmp_path / "trusted")
    link = ZenohLink(sup, db, "signed", listen=[f"tcp/127.0.0.1:{port}"], trusted=trusted)
    client = RuntimeClient("signed", connect=[f"tcp/127.0.0.1:{port}"], timeout_s=30.0)
    try:
        for why, document in files.items():
            answer = client.deploy(json.dumps(document).encode(), name=why)
            assert not answer["accepted"] and answer["refusal"] == "REJECTED_FILE", (why, answer)
            assert answer["reason"].startswith("$.signature"), (why, answer)
        assert "unsigned" in client.deploy(json.dumps(doc).encode())["reason"]
        assert "not trusted" in client.deploy(json.dumps(files["untrusted"]).encode())["reason"]
        with _cycling(sup):
            answer = client.deploy(json.dumps(signed).encode(), name="signed", activate=False)
        assert answer["accepted"], answer
        assert sup.controller_names == ["pid", "signed"] and link.rejected == 5
    finally:
        client.close()
        link.close()

