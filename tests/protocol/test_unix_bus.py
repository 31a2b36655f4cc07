"""The unix datagram bus: its datagram format (round trip, canonical, every refusal named) and
the bus between processes (frames both ways, bounded input counted, a gone peer dropped)."""

import os
import select
import socket
import subprocess
import sys
import textwrap
import threading

import can
import pytest
from hypothesis import given, strategies as st

from fieldloop.unix_bus import MAX_PEERS, UnixDatagramBus, queue_datagrams
from protocol.errors import ConfigurationError
from protocol.unix_datagram import (
    CLASSIC_SIZE, FD_LENGTHS, FD_SIZE, FLAG_BRS, FLAG_ERROR, FLAG_ESI, FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE,
    DatagramError, decode_datagram, encode_datagram,
)

QUEUE = queue_datagrams() or 10


def _frames():
    """Every frame the format carries: classic (data or remote), FD, standard or extended ids."""
    ids = st.one_of(st.tuples(st.just(0), st.integers(0, 0x7FF)), st.tuples(st.just(FLAG_EXTENDED),
                                                                            st.integers(0, 0x1FFFFFFF)))
    classic = st.tuples(ids, st.binary(max_size=8), st.sampled_from([0, FLAG_ERROR]), st.just(0))
    remote = st.tuples(ids, st.just(b""), st.just(FLAG_REMOTE), st.integers(0, 8))
    fd = st.tuples(ids, st.sampled_from(sorted(FD_LENGTHS)).flatmap(lambda n: st.binary(min_size=n, max_size=n)),
                   st.sampled_from([FLAG_FD, FLAG_FD | FLAG_BRS, FLAG_FD | FLAG_ESI | FLAG_BRS]), st.just(0))
    return st.one_of(classic, remote, fd)


@given(_frames())
def test_every_frame_round_trips_in_a_datagram_of_fixed_size(frame):
    (id_flags, arbitration_id), data, flags, remote_length = frame
    datagram = encode_datagram(arbitration_id, data, flags | id_flags, remote_length)
    assert len(datagram) == (FD_SIZE if flags & FLAG_FD else CLASSIC_SIZE)
    got = decode_datagram(datagram)
    assert (got.arbitration_id, got.flags, got.data) == (arbitration_id, flags | id_flags, data)
    assert got.length == (remote_length if flags & FLAG_REMOTE else len(data))


@given(st.one_of(st.binary(max_size=200), st.binary(min_size=CLASSIC_SIZE, max_size=CLASSIC_SIZE),
                 st.binary(min_size=FD_SIZE, max_size=FD_SIZE)))
def test_any_bytes_decode_to_a_frame_or_a_named_refusal_and_decoding_is_canonical(datagram):
    try:
        got = decode_datagram(datagram)
    except DatagramError as exc:
        assert exc.field in {"size", "version", "reserved", "flags", "id", "length", "data"}
        return
    remote = got.length if got.flags & FLAG_REMOTE else 0
    assert encode_datagram(got.arbitration_id, got.data, got.flags, remote) == datagram


@pytest.mark.parametrize("args, field", [
    ((0x800, b""), "id"),
    ((0x20000000, b"", FLAG_EXTENDED), "id"),
    ((1, bytes(9)), "length"),
    ((1, bytes(10), FLAG_FD), "length"),
    ((1, b"x", FLAG_REMOTE), "data"),
    ((1, b"", FLAG_REMOTE | FLAG_FD), "flags"),
    ((1, b"", FLAG_BRS), "flags"),
    ((1, b"", 0x80), "flags"),
])
def test_a_frame_the_format_cannot_carry_is_refused_by_field(args, field):
    with pytest.raises(DatagramError) as err:
        encode_datagram(*args)
    assert err.value.field == field


def test_a_datagram_whose_size_disagrees_with_its_fd_flag_is_refused():
    classic = encode_datagram(0x100, b"\x01")
    with pytest.raises(DatagramError) as err:
        decode_datagram(classic + bytes(FD_SIZE - CLASSIC_SIZE))
    assert err.value.field == "size"


# --- the bus ---------------------------------------------------------------------------------


@pytest.fixture
def channel(tmp_path):
    # A short path: a socket path is at most 107 bytes.
    directory = tmp_path / "bus"
    yield str(directory)


@pytest.fixture
def pair(channel):
    a, b = UnixDatagramBus(channel=channel), UnixDatagramBus(channel=channel)
    yield a, b
    a.shutdown()
    b.shutdown()


def _raw_send(path, payload: bytes) -> None:
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        s.sendto(payload, str(path))


ECHO = textwrap.dedent("""
    import sys, can
    from fieldloop.unix_bus import UnixDatagramBus
    bus = UnixDatagramBus(channel=sys.argv[1])
    print("ready", flush=True)
    for _ in range(int(sys.argv[2])):
        msg = bus.recv(timeout=10.0)
        if msg is None:
            break
        bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=msg.data, is_extended_id=msg.is_extended_id,
                             is_fd=msg.is_fd))
    bus.shutdown()
""")


def test_frames_round_trip_between_two_processes(channel):
    frames = [can.Message(arbitration_id=0x100 + i, data=bytes([i] * (i % 9)), is_extended_id=False)
              for i in range(5)] + [can.Message(arbitration_id=0x18FF0001, data=bytes(range(64)), is_fd=True)]
    child = subprocess.Popen([sys.executable, "-c", ECHO, channel, str(len(frames))], stdout=subprocess.PIPE,
                             text=True)
    bus = None
    try:
        assert child.stdout.readline().strip() == "ready"
        bus = UnixDatagramBus(channel=channel)
        got = []
        for msg in frames:
            bus.send(msg)
            got.append(bus.recv(timeout=10.0))
        assert child.wait(10.0) == 0
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        if bus is not None:
            bus.shutdown()
    assert [(m.arbitration_id, bytes(m.data), m.is_fd) for m in got] == \
        [(f.arbitration_id + 1, bytes(f.data), f.is_fd) for f in frames]
    assert all(m.is_rx and m.timestamp > 0 and m.channel == os.path.abspath(channel) for m in got)


def test_receiving_needs_no_thread_of_the_bus(pair):
    before = threading.active_count()
    a, b = pair
    a.send(can.Message(arbitration_id=1, data=b"x", is_extended_id=False))
    assert b.recv(timeout=1.0).data == b"x"
    assert b.recv(timeout=0) is None
    assert threading.active_count() == before


def test_malformed_and_oversize_datagrams_are_dropped_and_counted_never_raised(pair):
    a, b = pair
    good = encode_datagram(0x123, b"\x07")
    for junk in (b"", b"\x01", bytes(CLASSIC_SIZE), bytes(FD_SIZE + 1), bytes(4000), b"\xff" + good[1:]):
        _raw_send(b.path, junk)
    _raw_send(b.path, good)
    msg = b.recv(timeout=1.0)
    assert msg.arbitration_id == 0x123 and bytes(msg.data) == b"\x07"
    assert b.recv(timeout=0) is None
    counters = b.counters()
    assert counters.rx_malformed == 6 and counters.frames_rx == 1


def test_a_full_peer_queue_drops_frames_for_that_peer_and_never_blocks_the_sender(pair):
    a, b = pair
    sent = 4 * QUEUE
    for i in range(sent):
        a.send(can.Message(arbitration_id=i, data=b"", is_extended_id=False))
    received = 0
    while b.recv(timeout=0) is not None:
        received += 1
    assert a.counters().tx_dropped_full == sent - received > 0
    assert received <= QUEUE + 1  # the kernel queues max_dgram_qlen (+1) datagrams


def test_a_peer_that_is_gone_is_dropped(pair, channel):
    a, b = pair
    a.send(can.Message(arbitration_id=1, is_extended_id=False))
    assert a.counters().peers == 1
    b.shutdown()  # its socket file goes with it
    a.send(can.Message(arbitration_id=2, is_extended_id=False))
    a.send(can.Message(arbitration_id=3, is_extended_id=False))
    assert a.counters().peers == 0 and a.counters().peers_dropped == 1


def test_a_dead_peers_socket_file_is_dropped_and_removed(pair, channel):
    a, _ = pair
    stale = os.path.join(channel, "999999-dead.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(stale)
    s.close()  # a process killed without cleaning up leaves exactly this
    a.refresh_peers()
    assert stale in a.refresh_peers()
    a.send(can.Message(arbitration_id=1, is_extended_id=False))
    assert not os.path.exists(stale)
    assert a.counters().peers_dropped == 1 and stale not in a.refresh_peers()


def test_only_socket_files_are_peers_and_their_number_is_bounded(channel):
    bus = UnixDatagramBus(channel=channel)
    try:
        open(os.path.join(channel, "not-a-socket.sock"), "w").close()
        sockets = []
        for i in range(MAX_PEERS + 3):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            s.bind(os.path.join(channel, f"p{i}.sock"))
            sockets.append(s)
        peers = bus.refresh_peers()
        assert len(peers) == MAX_PEERS and str(bus.path) not in peers
        assert not any(p.endswith("not-a-socket.sock") for p in peers)
    finally:
        for s in sockets:
            s.close()
        bus.shutdown()


def test_a_receive_with_a_timeout_waits_in_select_and_the_bus_is_selectable(pair):
    a, b = pair
    assert b.recv(timeout=0.01) is None
    a.send(can.Message(arbitration_id=5, is_extended_id=False))
    assert select.select([b.fileno()], [], [], 1.0)[0]
    assert b.recv(timeout=0.5).arbitration_id == 5


def test_python_can_filters_apply(channel):
    a = UnixDatagramBus(channel=channel)
    b = UnixDatagramBus(channel=channel, can_filters=[{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}])
    try:
        for frame_id in (0x100, 0x200):
            a.send(can.Message(arbitration_id=frame_id, is_extended_id=False))
        assert b.recv(timeout=0.5).arbitration_id == 0x200
        assert b.recv(timeout=0) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_a_channel_too_long_for_a_socket_path_is_refused_by_name(tmp_path):
    with pytest.raises(ConfigurationError) as err:
        UnixDatagramBus(channel=str(tmp_path / ("d" * 120)))
    assert err.value.field == "channel"


def test_shutdown_removes_the_socket_file_and_later_sends_fail(channel):
    bus = UnixDatagramBus(channel=channel)
    path = bus.path
    assert path.exists()
    bus.shutdown()
    assert not path.exists()
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=1, is_extended_id=False))


def test_python_cans_bus_factory_opens_it_by_the_interface_name(channel, monkeypatch):
    # What the `can.interface` entry point `unix = "fieldloop.unix_bus:UnixDatagramBus"` registers.
    monkeypatch.setitem(can.interfaces.BACKENDS, "unix", ("fieldloop.unix_bus", "UnixDatagramBus"))
    monkeypatch.setattr(can.util, "VALID_INTERFACES", can.util.VALID_INTERFACES | {"unix"})
    with can.Bus(interface="unix", channel=channel) as a, UnixDatagramBus(channel=channel) as b:
        assert isinstance(a, UnixDatagramBus)
        a.send(can.Message(arbitration_id=7, data=b"ok", is_extended_id=False))
        assert bytes(b.recv(timeout=1.0).data) == b"ok"


def test_a_frame_carries_when_the_kernel_queued_it_so_a_stalled_reader_sees_its_age(pair):
    import time

    a, b = pair
    a.send(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False))
    time.sleep(0.3)  # the reader away: the frame waits in the kernel's queue
    msg = b.recv(timeout=1.0)
    assert b.kernel_stamps
    assert time.time() - msg.timestamp >= 0.25  # its age, not the moment it was read


def test_a_bus_directory_others_can_write_is_refused_naming_the_channel(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    with pytest.raises(ConfigurationError) as info:
        UnixDatagramBus(channel=str(shared))
    assert info.value.field == "channel" and "closed to others" in str(info.value)
