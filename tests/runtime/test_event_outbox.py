"""The Zenoh link publishes events from its own thread: the cycle thread only queues them, in
order, bounded (the oldest dropped and counted), and what is queued at close still goes out."""

import threading

from runtime.supervisor import Event
from runtime.zenoh_link import MAX_QUEUED_EVENTS, _EventOutbox


def _event(i: int) -> Event:
    return Event(i, "mode", "FiringRate", f"AUTO -> FALLBACK ({i})")


def test_events_are_published_in_order_on_another_thread_and_flushed_at_close():
    seen, threads = [], set()

    def publish(event):
        seen.append(event.cycle)
        threads.add(threading.get_ident())

    box = _EventOutbox(publish)
    for i in range(100):
        box.add(_event(i))
    box.close()
    assert seen == list(range(100))
    assert threading.get_ident() not in threads


def _held_at_a_gate() -> tuple[_EventOutbox, threading.Event, list[int]]:
    """An outbox whose publisher waits at a gate (set it to let events out), the event -1 taken
    by its thread first, and the cycles of the events published so far."""
    gate = threading.Event()
    seen: list[int] = []

    def publish(event):
        gate.wait(5.0)
        seen.append(event.cycle)

    box = _EventOutbox(publish)
    box.add(_event(-1))  # taken by the thread, which then waits at the gate
    return box, gate, seen


def test_a_publisher_that_cannot_keep_up_loses_the_oldest_events_and_counts_them():
    box, gate, seen = _held_at_a_gate()
    n = MAX_QUEUED_EVENTS + 10
    for i in range(n):
        box.add(_event(i))  # never blocks
    gate.set()
    box.close()
    assert 10 <= box.dropped <= 11  # the first event may still have been queued when the flood began
    assert seen[-MAX_QUEUED_EVENTS:] == list(range(n - MAX_QUEUED_EVENTS, n))


def test_an_event_that_cannot_be_published_is_counted_and_the_next_ones_still_go_out():
    seen = []

    def publish(event):
        if event.cycle == 3:
            raise TypeError("not serializable")
        seen.append(event.cycle)

    box = _EventOutbox(publish)
    for i in range(6):
        box.add(_event(i))
    box.close()
    assert seen == [0, 1, 2, 4, 5] and box.failed == 1
    box.add(_event(6))  # after close: counted, not queued for nobody
    assert box.dropped == 1


def test_events_a_slow_publisher_leaves_queued_at_the_close_timeout_are_counted_as_dropped():
    box, gate, _ = _held_at_a_gate()
    for i in range(5):
        box.add(_event(i))
    box.close(timeout_s=0.05)
    gate.set()
    # Events 0..4 never went out (nor -1, had the thread not taken it yet): every one is counted.
    assert box.dropped in (5, 6)
