"""Authenticated supervisory traffic: mutual TLS with the bench's certificates, Zenoh's access
control and the runtime's own allow-list. Real zenoh sessions (peer, scouting off) on free
127.0.0.1 ports; certificates made by protocol.bench_certs into tmp_path; the runtime is a
Supervisor cycled on a thread behind a real ZenohLink (as tests/runtime/test_deploy_bounded.py)."""

import base64
import contextlib
import json
import os
import stat
import threading
import time

import numpy as np
import pytest
import zenoh
from click.testing import CliRunner
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import NameOID

import fieldloop_cli.certs as certs_cli
import protocol.bench_certs as bench_certs
import protocol.signing as signing
from fieldloop.remote import RuntimeClient
from fieldloop_cli.main import cli
from protocol import keys
from protocol.bench_certs import ROLES, new_bench_certs, role_files
from protocol.coefficients import load_coefficients
from runtime.commands import SetMode, to_json
from runtime.io_map import runtime_io
from runtime.modes import LoopMode
from runtime.supervisor import Supervisor
from runtime.zenoh_bus import ZenohBus
from runtime.zenoh_link import SENDS, ZenohLink, ZenohSettings, peer_config, secure_config
from tests.conftest import BASELINE, free_port

BENCH = "secure"
MANUAL_FIRING = SetMode("FiringRate", LoopMode.MANUAL)  # what the review did from an arbitrary process


@pytest.fixture(scope="module")
def cert_dir(tmp_path_factory):
    directory = tmp_path_factory.mktemp("certs")
    new_bench_certs(directory)
    return directory


@pytest.fixture
def endpoint() -> str:
    return f"tls/127.0.0.1:{free_port()}"


@contextlib.contextmanager
def _runtime(db, endpoint, settings):
    """A supervisor cycling every 10 ms behind a ZenohLink listening on ``endpoint``."""
    sup = Supervisor(runtime_io(db), {"pi": load_coefficients(BASELINE, db=db)})
    link = ZenohLink(sup, db, BENCH, listen=[endpoint], settings=settings)
    stop = threading.Event()

    def cycles():
        k = 0
        while not stop.is_set():
            k += 1
            y = np.array(sup.setpoints)
            y[np.isnan(y)] = 438.65
            p, m = len(y), len(sup.u)
            sup.update(k, y, np.ones(p, bool), np.zeros(p, bool), np.zeros(p, bool), np.array(sup.u), np.ones(m, bool))
            time.sleep(0.01)

    thread = threading.Thread(target=cycles)
    thread.start()
    try:
        yield sup, link
    finally:
        stop.set()
        thread.join(10.0)
        link.close()


def _mode(sup: Supervisor, loop: str) -> str:
    return next(row["mode"] for row in sup.snapshot()["loops"] if row["loop"] == loop)


def test_an_operator_with_its_certificate_gets_a_command_accepted(db, cert_dir, endpoint):
    with _runtime(db, endpoint, ZenohSettings(certs=cert_dir)) as (sup, link):
        result = CliRunner().invoke(cli, ["command", json.dumps({"op": "set_mode", "loop": "FiringRate",
                                                                 "mode": "MANUAL"}),
                                          "--bench", BENCH, "--connect", endpoint, "--certs", str(cert_dir)])
        assert result.exit_code == 0, result.output
        assert json.loads(result.output)["accepted"] is True
        assert _mode(sup, "FiringRate") == "MANUAL" and link.refused == 0
        assert any(e.kind == "command" and e.detail.startswith("zenoh fieldloop-operator: ") for e in sup.events)


def test_a_plant_certificate_cannot_command_the_runtime(db, cert_dir, endpoint):
    with _runtime(db, endpoint, ZenohSettings(certs=cert_dir)) as (sup, link):
        with zenoh.open(secure_config("plant", cert_dir, connect=[endpoint])) as plant:
            time.sleep(0.3)
            assert plant.info.peers_zid()  # connected: its certificate is the bench's ...
            replies = list(plant.get(keys.command_key(BENCH), payload=to_json(MANUAL_FIRING), timeout=2.0))
        assert replies == []  # ... but Zenoh's access control drops its query before the runtime sees it
        assert _mode(sup, "FiringRate") == "AUTO" and sup.pending() == 0 and link.refused == 0


def test_a_client_without_a_certificate_cannot_connect(db, cert_dir, endpoint):
    config = peer_config(connect=[endpoint])
    config.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(role_files(cert_dir, "operator").ca)}))
    with _runtime(db, endpoint, ZenohSettings(certs=cert_dir)) as (sup, link):
        with zenoh.open(config) as anonymous:  # trusts the runtime, has nothing to show it
            deadline = time.monotonic() + 1.5
            while time.monotonic() < deadline and not anonymous.info.peers_zid():
                time.sleep(0.05)
            assert anonymous.info.peers_zid() == [] and link.session.info.peers_zid() == []
            assert list(anonymous.get(keys.command_key(BENCH), payload=to_json(MANUAL_FIRING), timeout=1.0)) == []
        assert _mode(sup, "FiringRate") == "AUTO"


@pytest.mark.parametrize(("file", "mode", "why"), [
    ("key", 0o640, "mode 0640 lets other accounts read or replace it"),  # the group may read it
    ("ca", 0o664, "mode 0664 lets other accounts replace it (chmod go-w)"),  # the group may put its own CA there
])
def test_a_bench_identity_file_others_may_read_or_replace_is_refused_before_zenoh_opens(tmp_path, file, mode, why):
    new_bench_certs(tmp_path)
    path = getattr(role_files(tmp_path, "runtime"), file)
    path.chmod(mode)
    with pytest.raises(ValueError) as err:
        secure_config("runtime", tmp_path, listen=[f"tls/127.0.0.1:{free_port()}"])
    assert str(err.value).startswith(f"{path}: {why}")


def _tls_config(path, identity, side="listen") -> None:
    """A Zenoh configuration of the user's own at ``path``: mutual TLS with ``identity``'s files
    on the ``side`` (``listen``, ``connect``) of its links."""
    path.write_text(json.dumps({"mode": "peer", "scouting": {"multicast": {"enabled": False}},
                                "transport": {"link": {"tls": {
                                    "root_ca_certificate": str(identity.ca), "enable_mtls": True,
                                    f"{side}_certificate": str(identity.certificate),
                                    f"{side}_private_key": str(identity.key)}}}}))


def _refusal(config) -> str:
    with pytest.raises(ValueError) as err:
        ZenohSettings(config_file=config).config("runtime", listen=[f"tls/127.0.0.1:{free_port()}"])
    return str(err.value)


@pytest.mark.parametrize("side", ["listen", "connect"])
def test_a_tls_key_a_users_zenoh_config_names_is_refused_if_others_may_read_it(tmp_path, side):
    new_bench_certs(tmp_path)
    runtime = role_files(tmp_path, "runtime")
    config = tmp_path / "runtime.json5"
    _tls_config(config, runtime, side)
    runtime.key.chmod(0o644)
    assert _refusal(config).startswith(f"{config}: transport/link/tls/{side}_private_key: '{runtime.key}': mode 0644")


def test_a_tls_key_a_users_zenoh_config_names_is_refused_if_another_account_owns_it(tmp_path, monkeypatch):
    new_bench_certs(tmp_path)
    runtime = role_files(tmp_path, "runtime")
    config = tmp_path / "runtime.json5"
    _tls_config(config, runtime)
    owner = _owned_by_another_account(runtime.key, monkeypatch)
    assert _refusal(config).startswith(f"{config}: transport/link/tls/listen_private_key: '{runtime.key}': "
                                       f"owned by another account (uid {owner})")


def _owned_by_another_account(path, monkeypatch) -> int:
    """Make ``path`` another account's than the reader's (root gives it away; anyone else reads as
    another account: only root can give a file away); returns its owner."""
    owner = path.stat().st_uid
    if os.geteuid() == 0:
        owner = 4242
        os.chown(path, owner, -1)
    else:
        monkeypatch.setattr(os, "geteuid", lambda: owner + 1)
    return owner


def test_a_missing_tls_key_a_users_zenoh_config_names_is_refused_naming_it(tmp_path):
    new_bench_certs(tmp_path)
    runtime = role_files(tmp_path, "runtime")
    config = tmp_path / "runtime.json5"
    _tls_config(config, runtime)
    runtime.key.unlink()
    assert _refusal(config) == (f"{config}: transport/link/tls/listen_private_key: '{runtime.key}': "
                                f"No such file or directory")


def test_a_users_zenoh_config_holding_a_key_inline_is_itself_refused_if_others_may_read_it(tmp_path):
    new_bench_certs(tmp_path)
    runtime = role_files(tmp_path, "runtime")
    config = tmp_path / "runtime.json5"
    config.write_text(json.dumps({"transport": {"link": {"tls": {
        "listen_private_key_base64": base64.b64encode(runtime.key.read_bytes()).decode()}}}}))
    config.chmod(0o644)
    assert _refusal(config) == (f"{config}: transport/link/tls/listen_private_key_base64: held in {config}, which is "
                                f"then a private key: mode 0644 lets other accounts read or replace it; a private "
                                f"key must be its owner's alone (chmod 600)")
    config.chmod(0o600)
    ZenohSettings(config_file=config).config("runtime", listen=[f"tls/127.0.0.1:{free_port()}"])


@pytest.mark.parametrize("source", ["certs", "config"])
def test_zenoh_is_given_the_tls_key_as_judged_not_a_file_to_open_again(tmp_path, source):
    # Swapped after the check (a race a writer of the key's directory could win): the session
    # still holds the key that was read and judged.
    new_bench_certs(tmp_path / "certs")
    runtime = role_files(tmp_path / "certs", "runtime")
    config_file = tmp_path / "runtime.json5"
    _tls_config(config_file, runtime)
    settings = ZenohSettings(certs=tmp_path / "certs") if source == "certs" else ZenohSettings(config_file=config_file)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    judged = runtime.key.read_bytes()
    config = settings.config("runtime", listen=[endpoint])
    operator = secure_config("operator", tmp_path / "certs", connect=[endpoint])  # before the swap: the same CA file
    for path in (runtime.key, runtime.certificate, runtime.ca):  # an attacker's CA would admit anyone
        path.write_bytes(b"not what was judged")
    for option in ("root_ca_certificate", "listen_certificate", "listen_private_key"):
        assert json.loads(config.get_json(f"transport/link/tls/{option}")) is None
    assert base64.b64decode(json.loads(config.get_json("transport/link/tls/listen_private_key_base64"))) == judged
    with zenoh.open(config) as listener, zenoh.open(operator):
        deadline = time.monotonic() + 10.0
        while not listener.info.peers_zid() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [link.auth_identifier for link in listener.info.links()] == ["fieldloop-operator"]


def test_a_large_zenoh_config_holding_its_key_inline_is_taken_when_it_is_its_owners_alone(tmp_path):
    new_bench_certs(tmp_path)
    key = base64.b64encode(role_files(tmp_path, "runtime").key.read_bytes()).decode()
    config = tmp_path / "runtime.json5"
    padding = "// " + "x" * 100 + "\n"
    config.write_text(padding * 800 + json.dumps({"transport": {"link": {"tls": {"listen_private_key_base64": key}}}}))
    config.chmod(0o600)
    assert config.stat().st_size > 64 * 1024
    settings = ZenohSettings(config_file=config).config("runtime", listen=[f"tls/127.0.0.1:{free_port()}"])
    assert json.loads(settings.get_json("transport/link/tls/listen_private_key_base64")) == key


@pytest.mark.parametrize(("option", "auth"), [
    ("transport/auth/usrpwd/password", {"usrpwd": {"user": "plant", "password": "secret"}}),
    ("transport/auth/pubkey/private_key_pem", {"pubkey": {"private_key_pem": "-----BEGIN..."}}),
])
def test_a_users_zenoh_config_holding_another_secret_inline_is_refused_if_others_may_read_it(tmp_path, option, auth):
    config = tmp_path / "runtime.json5"
    config.write_text(json.dumps({"transport": {"auth": auth}}))
    config.chmod(0o644)
    assert _refusal(config).startswith(f"{config}: {option}: held in {config}, which is then a private key: mode 0644")


def test_an_exposed_pubkey_private_key_file_a_users_zenoh_config_names_is_refused(tmp_path):
    key = tmp_path / "pubkey.pem"
    key.write_text("-----BEGIN RSA PRIVATE KEY-----\n")
    key.chmod(0o644)
    config = tmp_path / "runtime.json5"
    config.write_text(json.dumps({"transport": {"auth": {"pubkey": {"private_key_file": str(key)}}}}))
    assert _refusal(config).startswith(f"{config}: transport/auth/pubkey/private_key_file: '{key}': mode 0644")


def test_a_key_given_both_as_a_file_and_inline_is_refused_as_ambiguous(tmp_path):
    new_bench_certs(tmp_path)
    runtime = role_files(tmp_path, "runtime")
    config = tmp_path / "runtime.json5"
    config.write_text(json.dumps({"transport": {"link": {"tls": {"listen_private_key": str(runtime.key),
                                                                  "listen_private_key_base64": "QUJD"}}}}))
    config.chmod(0o600)
    assert _refusal(config) == (f"{config}: transport/link/tls/listen_private_key: given both as a file and inline "
                                f"(transport/link/tls/listen_private_key_base64): give one")


@pytest.mark.parametrize("setting", ["listen_private_key_file=/k.pem", "root_ca_certificate_file=/ca.pem",
                                     "connect_certificate_base64=QUJD", "enable_mtls=false",
                                     "verify_name_on_connect=false"])
def test_an_endpoint_setting_tls_files_or_checks_of_its_own_is_refused(setting):
    # Its settings would override the session's TLS section for that link.
    with pytest.raises(ValueError, match="sets TLS keys, certificates or checks of its own: give them with --certs "
                                         "or in --zenoh-config"):
        peer_config(listen=[f"tls/127.0.0.1:{free_port()}#{setting}"])


def test_an_endpoint_with_link_settings_that_are_no_tls_checks_is_taken():
    peer_config(listen=[f"tls/127.0.0.1:{free_port()}#so_sndbuf=65536;tls_handshake_timeout_ms=5000"])


def test_a_ca_certificate_others_may_replace_is_refused_and_one_all_may_read_is_taken(tmp_path):
    new_bench_certs(tmp_path)
    runtime = role_files(tmp_path, "runtime")
    config = tmp_path / "runtime.json5"
    _tls_config(config, runtime)
    assert stat.S_IMODE(runtime.ca.stat().st_mode) == 0o644
    ZenohSettings(config_file=config).config("runtime", listen=[f"tls/127.0.0.1:{free_port()}"])
    runtime.ca.chmod(0o666)  # anyone could put their own CA there: it would admit anyone
    assert _refusal(config) == (f"{config}: transport/link/tls/root_ca_certificate: '{runtime.ca}': mode 0666 lets "
                                f"other accounts replace it (chmod go-w)")


@pytest.mark.parametrize(("method", "option", "why"), [
    ("usrpwd", "dictionary_file", "Zenoh would read it again after any check"),
    ("pubkey", "known_keys_file", "Zenoh 1.x ignores it: pubkey authentication would admit any key"),
])
def test_file_options_zenoh_would_read_again_or_ignore_are_refused_saying_why(tmp_path, method, option, why):
    config = tmp_path / "runtime.json5"
    config.write_text(json.dumps({"transport": {"auth": {method: {option: "a-file.txt"}}}}))
    assert _refusal(config).startswith(f"{config}: transport/auth/{method}/{option}: not supported: {why}")



def test_pubkey_key_files_a_users_zenoh_config_names_go_in_inline(tmp_path):
    public, private = tmp_path / "id.pub.pem", tmp_path / "id.pem"
    public.write_text("-----BEGIN RSA PUBLIC KEY-----\nAAAA\n-----END RSA PUBLIC KEY-----\n")
    private.write_text("-----BEGIN RSA PRIVATE KEY-----\nBBBB\n-----END RSA PRIVATE KEY-----\n")
    public.chmod(0o644)  # whatever the umask
    private.chmod(0o600)
    config = tmp_path / "runtime.json5"
    config.write_text(json.dumps({"transport": {"auth": {"pubkey": {"public_key_file": str(public),
                                                                      "private_key_file": str(private)}}}}))
    settings = ZenohSettings(config_file=config).config("runtime", listen=[f"tcp/127.0.0.1:{free_port()}"])
    for option, path in (("public_key", public), ("private_key", private)):
        assert json.loads(settings.get_json(f"transport/auth/pubkey/{option}_file")) is None
        assert json.loads(settings.get_json(f"transport/auth/pubkey/{option}_pem")) == path.read_text()


def test_the_runtime_refuses_a_certified_operator_missing_from_its_allow_list(db, cert_dir, endpoint, tmp_path):
    # A Zenoh configuration of the user's own: mutual TLS, no access control; the runtime's own
    # check is then what stands between a certified peer and the loop.
    config = tmp_path / "runtime.json5"
    _tls_config(config, role_files(cert_dir, "runtime"))
    settings = ZenohSettings(config_file=config, operators=("fieldloop-operator-alice",))
    with _runtime(db, endpoint, settings) as (sup, link):
        with RuntimeClient(BENCH, [endpoint], timeout_s=5.0, settings=ZenohSettings(certs=cert_dir)) as client:
            answer = client.command(MANUAL_FIRING)
    assert answer["accepted"] is False and answer["refusal"] == "UNAUTHORIZED"
    assert "certificate 'fieldloop-operator' is not an allowed operator" in answer["reason"]
    assert link.refused == 1 and _mode(sup, "FiringRate") == "AUTO"
    assert [e.kind for e in sup.events].count("refused") == 1


def test_without_certificates_the_allow_list_goes_by_the_claimed_operator(db):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with _runtime(db, endpoint, ZenohSettings(operators=("alice",))) as (sup, link):
        with RuntimeClient(BENCH, [endpoint], timeout_s=5.0, operator="mallory") as mallory:
            refused = mallory.command(MANUAL_FIRING)
        with RuntimeClient(BENCH, [endpoint], timeout_s=5.0, operator="alice") as alice:
            accepted = alice.command(MANUAL_FIRING)
    assert refused["refusal"] == "UNAUTHORIZED" and "claimed operator 'mallory'" in refused["reason"]
    assert accepted["accepted"] is True and link.refused == 1


def _admitted(role: str, message: str, key: str) -> bool:
    """Whether Zenoh's access control lets a ``role`` peer send ``message`` on ``key``."""
    return any(message in messages and any(zenoh.KeyExpr(p).includes(zenoh.KeyExpr(key)) for p in patterns)
               for messages, patterns in SENDS[role])


@pytest.mark.parametrize(("role", "other"), [("plant", "runtime"), ("runtime", "plant")])
def test_the_access_control_admits_cycle_samples_on_the_senders_own_key_only(role, other):
    own_key, other_key = keys.cycle_key("any-bench", role), keys.cycle_key("any-bench", other)
    assert _admitted(role, "put", own_key) and _admitted(role, "declare_subscriber", other_key)
    assert not _admitted(role, "put", other_key)  # a plant cannot pose as the runtime, nor the reverse
    assert not _admitted("operator", "put", own_key)


@pytest.mark.parametrize("where", ["out/ca.key", "out/sub/../ca.key", "link/ca.key", "no-such-dir/ca.key",
                                   "dangling"])
def test_certs_new_refuses_a_ca_key_file_inside_the_bench_directory_or_nowhere_writing_nothing(tmp_path, where):
    out = tmp_path / "out"
    (tmp_path / "link").symlink_to(out, target_is_directory=True)  # the bench directory by another name
    (tmp_path / "dangling").symlink_to(tmp_path / "elsewhere" / "ca.key")  # a link to a file that cannot be made
    result = CliRunner().invoke(cli, ["certs", "new", "--out", str(out), "--ca-key", str(tmp_path / where)])
    assert result.exit_code == 1 and result.output.count("\n") == 1, result.output
    assert not out.exists() and not (tmp_path / "elsewhere").exists()


@pytest.mark.parametrize("failure", [lambda: OSError(28, "No space left on device"), KeyboardInterrupt],
                         ids=["a write fails", "the run is interrupted"])
def test_certs_new_that_stops_midway_leaves_nothing_written(tmp_path, monkeypatch, failure):
    out, ca_key = tmp_path / "out", tmp_path / "ca.key"
    real, calls = signing.write_new, []

    def stops_at_the_fourth(path, data, mode, created=None):
        calls.append(path)
        if len(calls) == 4:
            raise failure()
        real(path, data, mode, created)

    monkeypatch.setattr(signing, "write_new", stops_at_the_fourth)
    with pytest.raises((ValueError, KeyboardInterrupt)) as err:
        bench_certs.new_bench_certs(out, ca_key=ca_key)
    assert not ca_key.exists() and list(out.iterdir()) == []
    if err.type is not KeyboardInterrupt:
        assert err.value.field == str(calls[3]) and "No space left on device" in err.value.reason
    monkeypatch.setattr(signing, "write_new", real)
    assert ca_key in bench_certs.new_bench_certs(out, ca_key=ca_key)  # the next try is not refused as existing


def test_certs_new_keeps_the_ca_key_only_where_asked_outside_the_bench_directory(tmp_path):
    out, ca_key = tmp_path / "bench-certs", tmp_path / "vault" / "ca.key"
    ca_key.parent.mkdir()
    inside = CliRunner().invoke(cli, ["certs", "new", "--out", str(out), "--ca-key", str(out / "ca.key")])
    assert inside.exit_code == 1 and "keep it elsewhere" in inside.output and not out.exists()
    result = CliRunner().invoke(cli, ["certs", "new", "--out", str(out), "--ca-key", str(ca_key)])
    assert result.exit_code == 0, result.output
    assert stat.S_IMODE(ca_key.stat().st_mode) == 0o600 and not (out / "ca.key").exists()
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    signer = serialization.load_pem_private_key(ca_key.read_bytes(), password=None)
    assert signer.public_key().public_numbers() == ca.public_key().public_numbers()


def test_certs_new_writes_a_ca_and_each_roles_identity_with_private_keys_0600(tmp_path):
    out = tmp_path / "bench-certs"
    result = CliRunner().invoke(cli, ["certs", "new", "--out", str(out), "--roles", "operator,plant"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["ca.pem", "operator.key", "operator.pem", "plant.key",
                                                    "plant.pem"]  # no CA key beside what the hosts get
    assert {p.name: stat.S_IMODE(p.stat().st_mode) for p in out.glob("*.key")} == {
        "operator.key": 0o600, "plant.key": 0o600}
    cert = x509.load_pem_x509_certificate((out / "operator.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "fieldloop-operator"
    names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in names.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    assert names.get_values_for_type(x509.DNSName) == ["localhost"]
    again = CliRunner().invoke(cli, ["certs", "new", "--out", str(out), "--roles", "runtime"])
    assert again.exit_code == 1 and "never overwritten" in again.output  # ca.pem is there


def test_the_cli_issues_the_librarys_roles_by_default():
    assert certs_cli._ROLES == ROLES


def test_a_malformed_zenoh_config_file_is_refused_in_one_line(tmp_path):
    bad = tmp_path / "zenoh.json5"
    bad.write_text('{\n  mode: "peer",\n  listen: {endpoints: ["tcp/127.0.0.1:7447"]\n')
    result = CliRunner().invoke(cli, ["status", "--zenoh-config", str(bad), "--timeout", "1"])
    assert result.exit_code == 1 and result.output.count("\n") == 1, result.output
    assert result.output.startswith(f"Error: {bad}: not a Zenoh configuration: line 3 column "), result.output
    assert not any(noise in result.output for noise in (".rs:", "-->", "ZError", "/.cargo/", "^"))


def test_a_plant_io_wait_on_a_certified_session_ends_at_its_timeout(db, cert_dir, endpoint):
    # The wake-up that ends it is put for the session itself, which the access control allows.
    with zenoh.open(secure_config("runtime", cert_dir, listen=[endpoint])) as session:
        bus = ZenohBus(session, db, BENCH, "Runtime")
        try:
            start = time.monotonic()
            assert bus.recv(timeout=0.2) is None and 0.2 <= time.monotonic() - start < 5.0
        finally:
            bus.shutdown()


@pytest.mark.slow
def test_a_process_bench_on_certificates_runs_its_plant_io_and_serves_only_its_operator(tmp_path, cert_dir):
    from fieldloop.process_bench import BenchSpec, ProcessBench

    spec = BenchSpec(coeffs=BASELINE, minutes=10.0, rate_hz=20.0, interface="zenoh", bench=BENCH, certs=cert_dir)
    bench = ProcessBench(spec, tmp_path)
    try:
        bench.start()
        endpoint = bench.zenoh_endpoint
        with RuntimeClient(BENCH, [endpoint], timeout_s=10.0, settings=ZenohSettings(certs=cert_dir)) as client:
            status = client.status()
        with zenoh.open(secure_config("plant", cert_dir, connect=[endpoint])) as plant:
            forged = list(plant.get(keys.command_key(BENCH), payload=to_json(MANUAL_FIRING), timeout=2.0))
        code = bench.wait("runtime", 120.0)
    finally:
        leftovers = bench.stop()
    runtime, plant = bench.report("runtime"), bench.report("plant")
    assert endpoint.startswith("tls/") and code == 0 and leftovers == {"alive_children": [], "bound_ports": []}
    assert "FiringRate" in {row["loop"] for row in status["loops"]} and forged == []
    assert runtime["cycles"] + runtime["skipped_deadlines"] == 101 and runtime["counters"]["integrity_errors"] == 0
    # The access control lets each node's plant I/O through: sensors in, actuators out, no watchdog trip.
    assert runtime["counters"]["frames_rx"] > 100 and plant["counters"]["frames_rx"] > 100
    assert plant["watchdog_trips"] == 0 and runtime["requests_refused"] == 0
    assert runtime["events_unpublished"] == 0 and runtime["events"]  # every event the run logged went out


def test_a_process_bench_whose_certificates_are_refused_says_so_in_one_line_before_starting_anyone(tmp_path):
    new_bench_certs(tmp_path / "certs")
    ca = role_files(tmp_path / "certs", "runtime").ca
    ca.chmod(0o666)
    result = CliRunner().invoke(cli, ["hil", "--processes", "--certs", str(tmp_path / "certs"),
                                      "--out", str(tmp_path / "out"), "--minutes", "1"])
    assert result.exit_code == 1 and result.output.count("\n") == 1, result.output
    assert f"the plant's identity: {ca}: mode 0666 lets other accounts replace it" in result.output
    assert not list((tmp_path / "out").glob("*.log"))  # no child was started
