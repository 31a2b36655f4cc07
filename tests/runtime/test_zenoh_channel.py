"""What a Zenoh channel's reader is given that zenoh-python does not give it: when each sample was
put, and a wait that ends at its deadline, even when the timer that ends it has failed."""

import logging
import time

import pytest
import zenoh

from protocol.database import load_database
from runtime.zenoh_bus import ZenohBus
from runtime.zenoh_channel import WakeTimer, sent_time
from runtime.zenoh_link import peer_config


@pytest.fixture
def session():
    s = zenoh.open(peer_config())
    yield s
    s.close()


def _one_sample(session):
    subscriber = session.declare_subscriber("fieldloop/zc/probe", zenoh.handlers.RingChannel(4))
    session.put("fieldloop/zc/probe", b"x")
    sample = subscriber.handler.recv()
    subscriber.undeclare()
    return sample


def test_a_sample_put_by_a_fieldloop_session_says_when_on_time_time(session):
    before = time.time()
    sample = _one_sample(session)
    after = time.time()
    assert before - 0.01 <= sent_time(sample) <= after + 0.01  # the session's clock is the host's


def test_a_sample_from_a_session_that_does_not_stamp_has_no_time():
    config = peer_config()
    config.insert_json5("timestamping/enabled", "false")
    with zenoh.open(config) as plain:
        assert sent_time(_one_sample(plain)) is None


class _SessionThatFails:
    def delete(self, key, **_):
        raise RuntimeError("no session")


def test_a_timer_whose_wake_up_fails_stops_and_says_why(caplog):
    timer = WakeTimer(_SessionThatFails())
    with caplog.at_level(logging.ERROR, logger="runtime.zenoh_channel"):
        timer.arm("fieldloop/zc/plant/cycle", time.monotonic() + 0.05)
        deadline = time.monotonic() + 10.0
        while timer.running and time.monotonic() < deadline:
            time.sleep(0.01)
    timer.close()
    assert not timer.running and "can no longer be ended" in caplog.text


def test_a_deadline_beyond_what_a_condition_can_wait_for_does_not_stop_the_timer(session):
    timer = WakeTimer(session)
    timer.arm("fieldloop/zc/plant/cycle", time.monotonic() + 1e10)  # recv(timeout=1e10)
    time.sleep(0.2)
    assert timer.running
    timer.close()


def test_a_wait_still_ends_at_its_deadline_once_its_timer_has_stopped(session):
    bus = ZenohBus(session, load_database(), "zc", "Runtime")
    try:
        bus._timer.close()
        bus._timer = WakeTimer(_SessionThatFails())
        bus._timer.arm("fieldloop/zc/plant/cycle", time.monotonic())  # it fails at once and stops
        deadline = time.monotonic() + 10.0
        while bus._timer.running and time.monotonic() < deadline:
            time.sleep(0.01)
        start = time.monotonic()
        assert bus.recv(timeout=0.2) is None and 0.2 <= time.monotonic() - start < 5.0  # polled to the end
    finally:
        bus.shutdown()
