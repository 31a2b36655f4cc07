"""A pair of python-can virtual buses on a channel of the test's own."""

import can
import pytest


@pytest.fixture
def bus_pair(request):
    """(plant bus, runtime bus) on one virtual channel unique to the test."""
    channel = f"simplant-{request.node.nodeid}"
    pair = (can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel))
    yield pair
    for bus in pair:
        bus.shutdown()
