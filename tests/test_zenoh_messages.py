"""A Zenoh failure reaches the user as one line: what went wrong on which endpoint and what to
do, never Zenoh's Rust text (cargo source paths, Json5Err(...) wrappers, backtraces).

Sessions are real (zenoh peer mode, scouting off, tcp/127.0.0.1 on free ports); the raw texts
quoted below are what zenoh 1.x raised on this machine for the same mistakes."""

import json
import signal
import socket

import can
import pytest
import zenoh
from click.testing import CliRunner

from fieldloop.remote import RemoteError, RuntimeClient
from fieldloop_cli.main import cli
from runtime.runtime import LinkOpenError, LinkOptions, Runtime
from runtime.zenoh_link import EndpointError, peer_config, zenoh_failure
from tests.conftest import BASELINE, free_port

RUST_NOISE = ("/.cargo/", "src/", "Json5Err", "ZError", ".rs:", "Message {", "os error")


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def taken(endpoint):
    """An endpoint another Zenoh peer (another runtime) already listens on."""
    holder = zenoh.open(peer_config(listen=[endpoint]))
    yield endpoint
    holder.close()


def _open_failure(listen=(), connect=()) -> str:
    """The one line for the session these endpoints fail to open."""
    with pytest.raises((zenoh.ZError, EndpointError)) as caught:
        zenoh.open(peer_config(listen=listen, connect=connect)).close()
    return zenoh_failure(caught.value, [*listen, *connect])


def _assert_one_clean_line(message: str, names: str) -> None:
    assert "\n" not in message and message.strip() == message
    assert names in message
    assert not [noise for noise in RUST_NOISE if noise in message], message


def test_a_taken_listen_port_says_it_is_in_use_and_how_to_pick_another(taken):
    message = _open_failure(listen=[taken])
    _assert_one_clean_line(message, taken)
    assert message == (f"cannot listen on {taken}: the port is in use (another runtime or bench?); "
                       f"pick another with --zenoh tcp/127.0.0.1:PORT")


def test_a_port_held_by_any_other_program_reads_the_same(endpoint):
    port = int(endpoint.rpartition(":")[2])
    with socket.socket() as other:
        other.bind(("127.0.0.1", port))
        other.listen()
        message = _open_failure(listen=[endpoint])
    assert message.startswith(f"cannot listen on {endpoint}: the port is in use")


def test_the_runtimes_link_on_a_taken_port_fails_with_that_line(db, baseline_coeffs, taken, request):
    bus = can.Bus(interface="virtual", channel=f"zmsg-{request.node.name}")
    try:
        with pytest.raises(LinkOpenError) as caught:
            Runtime(bus, db, {"pi": baseline_coeffs}, 10, link=LinkOptions(listen=(taken,), bench="zmsg"))
    finally:
        bus.shutdown()
    _assert_one_clean_line(str(caught.value), taken)
    assert "the port is in use" in str(caught.value)


@pytest.mark.parametrize("listen", [True, False], ids=["listen", "connect"])
@pytest.mark.parametrize("bad", ["tcp/notanaddress", "tcp/foo", "127.0.0.1:7447", "tcp/127.0.0.1:99999",
                                 "tcp/127.0.0.1:", ""])
def test_a_malformed_endpoint_is_named_with_the_expected_form(bad, listen):
    message = _open_failure(**({"listen": [bad]} if listen else {"connect": [bad]}))
    _assert_one_clean_line(message, repr(bad))
    assert message == (f"malformed Zenoh endpoint {bad!r}: expected tcp/HOST:PORT, PORT 1..65535 "
                       f"(e.g. tcp/127.0.0.1:7447)")


def test_port_zero_is_a_malformed_endpoint_to_connect_to():
    message = _open_failure(connect=["tcp/127.0.0.1:0"])
    assert message.startswith("malformed Zenoh endpoint 'tcp/127.0.0.1:0'")


def test_port_zero_to_listen_on_is_any_free_port():
    zenoh.open(peer_config(listen=["tcp/127.0.0.1:0"])).close()


def test_a_connect_endpoint_nobody_listens_on_is_not_an_error(endpoint):
    # Peer mode keeps trying in the background: a runtime started later is still reached.
    zenoh.open(peer_config(connect=[endpoint])).close()


def test_an_unknown_protocol_is_named_with_the_expected_form():
    bad = f"xyz/127.0.0.1:{free_port()}"
    message = _open_failure(connect=[bad])
    _assert_one_clean_line(message, bad)
    assert message.startswith("unsupported Zenoh protocol 'xyz'") and "expected tcp/HOST:PORT" in message


def test_a_tls_listener_without_certificates_says_how_to_give_them():
    bad = f"tls/127.0.0.1:{free_port()}"
    message = _open_failure(listen=[bad])
    _assert_one_clean_line(message, bad)
    assert "TLS needs certificates" in message and "--certs DIR" in message and "--zenoh-config" in message


# Raw texts of failures these tests cannot provoke on loopback (another host's address, a DNS
# lookup), exactly as zenoh raised them.
_CARGO = "/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980"
OBSERVED = {
    "not this machine": (
        "tcp/10.255.255.1:7447",
        "Can not create a new TCP listener bound to tcp/10.255.255.1:7447: [10.255.255.1:7447: Cannot assign "
        f"requested address (os error 99) at {_CARGO}/io/zenoh-link-commons/src/tcp.rs:61.] at "
        f"{_CARGO}/io/zenoh-links/zenoh-link-tcp/src/unicast.rs:338.",
        "cannot listen on tcp/10.255.255.1:7447: 10.255.255.1 is not an address of this machine; listen on one "
        "of its own (tcp/127.0.0.1:PORT for a bench on one host)"),
    "unresolvable host": (
        "tcp/nosuchhost.invalid:7447",
        f"failed to lookup address information: Name or service not known at {_CARGO}/io/zenoh-link-commons/"
        "src/lib.rs:62.",
        "cannot resolve the host of tcp/nosuchhost.invalid:7447: check its spelling, or give an IP address "
        "(tcp/127.0.0.1:PORT)"),
}


@pytest.mark.parametrize("case", OBSERVED, ids=list(OBSERVED))
def test_each_observed_zenoh_text_becomes_its_one_line(case):
    endpoint, raw, expected = OBSERVED[case]
    message = zenoh_failure(zenoh.ZError(raw), [endpoint])
    _assert_one_clean_line(message, endpoint)
    assert message == expected


@pytest.mark.parametrize("bad", ["tcp/notanaddress", "tcp/127.0.0.1:99999", "127.0.0.1:7447"])
def test_zenohs_own_refusal_of_a_malformed_endpoint_reads_the_same(bad):
    # Past peer_config's check: the endpoint goes straight into Zenoh's configuration.
    with pytest.raises(zenoh.ZError) as caught:
        config = peer_config()
        config.insert_json5("listen/endpoints", json.dumps([bad]))
        zenoh.open(config).close()
    assert zenoh_failure(caught.value, [bad]) == _open_failure(listen=[bad])


def test_an_unknown_failure_keeps_zenohs_first_line_without_rust_debug_text(endpoint):
    raw = ('Json5Err(Message { msg: "unknown variant `pear`, expected one of `router`, `peer`, `client`", '
           f'location: Some(Location {{ line: 1, column: 1 }}) }}) at {_CARGO}/zenoh/src/api/config.rs:86.'
           '\n\nStack backtrace:\n   0: zenoh::open')
    message = zenoh_failure(zenoh.ZError(raw), [endpoint])
    _assert_one_clean_line(message, endpoint)
    assert message == f"Zenoh failed on {endpoint}: unknown variant `pear`, expected one of `router`, `peer`, `client`"


def test_a_client_on_a_malformed_endpoint_raises_the_one_line_as_a_remote_error():
    with pytest.raises(RemoteError) as caught:
        RuntimeClient("default", connect=["tcp/localhost"])
    assert str(caught.value).startswith("malformed Zenoh endpoint 'tcp/localhost': expected tcp/HOST:PORT")


@pytest.fixture
def signal_handlers():
    """`fieldloop run` installs SIGINT/SIGTERM handlers (its clean stop): give pytest its own back."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def test_fieldloop_run_on_a_taken_port_exits_non_zero_with_the_one_line(taken, signal_handlers):
    result = CliRunner().invoke(cli, ["run", str(BASELINE), "--zenoh", taken, "--minutes", "0.1", "--rate", "50"])
    assert result.exit_code == 1
    assert result.output == (f"Error: cannot listen on {taken}: the port is in use (another runtime or bench?); "
                             f"pick another with --zenoh tcp/127.0.0.1:PORT\n")
