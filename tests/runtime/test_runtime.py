"""runtime.runtime.Runtime: who owns the bus, the cycle log's column names, and where its state is written."""

import threading

import can
import pytest

from fieldloop import runtime_state
from protocol.coefficients import load_coefficients
from runtime.clock import VirtualClock
from runtime.runtime import Runtime
from simplant.multi_boiler_node import load_multi_boiler_database
from tests.conftest import BASELINE, REPO


@pytest.fixture
def bus(request):
    bus = can.Bus(interface="virtual", channel=f"runtime-{request.node.name}")
    yield bus
    bus.shutdown()


class _Opened:
    """A bus opener that records what it was given and whether its bus was shut down."""

    def __init__(self, bus):
        self.bus, self.session, self.shut = bus, "never called", False

    def __call__(self, session):
        self.session = session
        return self

    def send(self, msg, timeout=None):
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        return self.bus.recv(timeout)

    def shutdown(self):
        self.shut = True


def test_a_bus_it_opens_is_the_runtimes_and_closed_with_it(db, baseline_coeffs, bus):
    opened = _Opened(bus)
    with Runtime(opened, db, {"pi": baseline_coeffs}, 10) as runtime:
        assert opened.session is None  # no link: no Zenoh session to open it on
        assert runtime.bus is opened and not opened.shut
    assert opened.shut


def test_a_bus_it_is_given_stays_the_callers(db, baseline_coeffs, bus):
    with Runtime(bus, db, {"pi": baseline_coeffs}, 10) as runtime:
        assert runtime.bus is bus
    bus.send(can.Message(arbitration_id=0x100, data=b"\0", is_extended_id=False))  # still open


def test_a_failed_construction_closes_the_bus_it_opened(db, baseline_coeffs, bus):
    opened = _Opened(bus)
    with pytest.raises(ValueError):
        Runtime(opened, db, {"pi": baseline_coeffs}, 10, timeout_cycles=0)
    assert opened.shut


def test_log_columns_are_bare_signal_names_unless_two_messages_share_one(db, baseline_coeffs, bus):
    boiler = Runtime(bus, db, {"pi": baseline_coeffs}, 1).log
    assert boiler.input_names == ["DrumLevel", "HeaderPressure", "SteamTemp", "HeaderLoad"]
    assert boiler.output_names == ["FeedwaterFlow", "FiringRate", "SprayFlow"]
    multi = load_multi_boiler_database()
    pi = load_coefficients(REPO / "examples" / "multi_boiler_pi.json", db=multi)
    log = Runtime(bus, multi, {"pi": pi}, 1).log
    assert log.input_names[2] == "UB1Sensors.DrumLevel" and log.output_names[0] == "UB1Actuators.FeedwaterFlow"


def test_the_supervisors_state_is_persisted_on_the_writers_thread_never_the_cycle_thread(
        db, baseline_coeffs, bus, tmp_path, monkeypatch):
    writes = []
    real_write = runtime_state.atomic_write

    def recorded(path, data):
        writes.append((threading.current_thread().name, path.name))
        real_write(path, data)

    monkeypatch.setattr(runtime_state, "atomic_write", recorded)
    store = runtime_state.StateStore(tmp_path)
    store.put_file(baseline_coeffs.sha256, BASELINE.read_bytes())
    writes.clear()
    writer = runtime_state.StateWriter(store)
    with Runtime(bus, db, {"pi": baseline_coeffs}, 5) as runtime:
        runtime.supervisor.set_state_sink(writer.offer)
        # No plant on the bus: the inputs time out and the loops fall back, a change of state.
        runtime.run(VirtualClock(lambda t: None))
        assert writer.wait_durable(10.0)
    writer.close()
    assert (tmp_path / runtime_state.STATE_FILE).exists()
    assert writes and {name for name, _ in writes} == {"state-writer"}
