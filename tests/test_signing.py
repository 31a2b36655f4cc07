"""protocol.signing and its commands: a file is accepted under --trusted-keys only when a
trusted key signed exactly its content; every other case is refused, naming why."""

from __future__ import annotations

import json
import os
import stat

import pytest
from click.testing import CliRunner

import protocol.signing as signing
from fieldloop_cli.main import cli
from protocol.coefficients import (
    CoefficientError,
    load_coefficients,
    parse_coefficient_bytes,
    read_coefficient_document,
    seal,
)
from protocol.errors import ConfigurationError
from protocol.signing import (
    MAX_KEY_FILE_BYTES,
    MAX_TRUSTED_KEYS,
    KeyFileError,
    SignatureError,
    TrustedKeys,
    generate_keypair,
    load_public_key,
    sign_document,
)
from tests.conftest import BASELINE

UNENFORCED = "warning: coefficient signatures are not enforced (pass --trusted-keys DIR)"


@pytest.fixture
def keys(tmp_path):
    """A key pair 'ops' whose public key is the only trusted one in ``trusted/``."""
    key_path, pub_path = generate_keypair(tmp_path / "keys", "ops")
    trusted = tmp_path / "trusted"
    trusted.mkdir()
    (trusted / "ops.pub").write_bytes(pub_path.read_bytes())
    return key_path, trusted


def _write(path, document):
    path.write_text(json.dumps(document, indent=2), encoding="utf-8")
    return path


@pytest.fixture
def signed(tmp_path, keys):
    key_path, _ = keys
    return _write(tmp_path / "signed.json", sign_document(read_coefficient_document(BASELINE), key_path))


def _refusal(path, trusted_dir) -> SignatureError:
    with pytest.raises(SignatureError) as err:
        load_coefficients(path, trusted=TrustedKeys.load(trusted_dir))
    assert err.value.field == "$.signature"
    return err.value


# --- keys -----------------------------------------------------------------------------------


def test_keys_new_writes_a_private_key_readable_by_its_owner_only_and_a_public_key(tmp_path):
    result = CliRunner().invoke(cli, ["keys", "new", "--out", str(tmp_path / "k"), "--name", "ops"])
    assert result.exit_code == 0, result.output
    key, pub = tmp_path / "k" / "ops.key", tmp_path / "k" / "ops.pub"
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert key.read_text().startswith("-----BEGIN PRIVATE KEY-----")
    assert pub.read_text().startswith("-----BEGIN PUBLIC KEY-----")
    assert load_public_key(pub).key_id in result.output


def test_keys_new_never_overwrites_a_key(tmp_path):
    generate_keypair(tmp_path, "ops")
    before = (tmp_path / "ops.key").read_bytes()
    with pytest.raises(KeyFileError, match="already exists"):
        generate_keypair(tmp_path, "ops")
    assert (tmp_path / "ops.key").read_bytes() == before


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660])
def test_a_signing_key_the_group_or_others_may_access_is_refused_naming_its_mode(tmp_path, mode):
    key, _ = generate_keypair(tmp_path, "ops")
    key.chmod(mode)
    with pytest.raises(KeyFileError) as err:
        sign_document(json.loads(BASELINE.read_text()), key)
    assert err.value.field == str(key) and f"mode {mode:04o}" in err.value.reason


# --- sign and verify ------------------------------------------------------------------------


def test_a_signed_file_loads_under_the_trusted_keys_and_records_the_signer(signed, keys):
    _, trusted_dir = keys
    trusted = TrustedKeys.load(trusted_dir)
    assert load_coefficients(signed, trusted=trusted).signed_by == trusted.key_ids[0]


def test_signing_keeps_the_sha256_so_nothing_is_resealed(signed):
    document = json.loads(signed.read_text())
    assert document["sha256"] == json.loads(BASELINE.read_text())["sha256"] == seal(document)["sha256"]


def test_a_tampered_and_resealed_file_is_refused_as_tampered(tmp_path, signed, keys):
    document = json.loads(signed.read_text())
    document["controller"]["D"][0][0] *= 1.05  # a gain, then the hash recomputed as the loader does
    tampered = _write(tmp_path / "tampered.json", seal(document))
    assert load_coefficients(tampered).sha256  # intact as far as the hash can tell
    assert "tampered" in _refusal(tampered, keys[1]).reason


def test_an_unsigned_file_is_refused_as_unsigned(keys):
    assert _refusal(BASELINE, keys[1]).reason == "unsigned"


def test_a_file_signed_by_an_untrusted_key_is_refused_naming_the_key(tmp_path, keys):
    stranger, _ = generate_keypair(tmp_path / "stranger", "eve")
    path = _write(tmp_path / "eve.json", sign_document(read_coefficient_document(BASELINE), stranger))
    reason = _refusal(path, keys[1]).reason
    eve_id = json.loads(path.read_text())["signature"]["key_id"]
    assert f"signed by key {eve_id}, which is not trusted" in reason
    assert TrustedKeys.load(keys[1]).key_ids[0] in reason


def test_an_unsupported_algorithm_is_refused(tmp_path, signed, keys):
    document = json.loads(signed.read_text())
    document["signature"]["alg"] = "RSA-PSS"
    assert "unsupported algorithm 'RSA-PSS'" in _refusal(_write(tmp_path / "rsa.json", document), keys[1]).reason


def test_without_trusted_keys_a_signature_is_not_checked_and_nobody_is_recorded(signed):
    assert load_coefficients(signed).signed_by is None


@pytest.mark.parametrize("mutate, field", [
    (lambda s: s.update(comment="x"), "$.signature.comment"),
    (lambda s: s.pop("key_id"), "$.signature.key_id"),
    (lambda s: s.update(key_id="E" * 16), "$.signature.key_id"),
    (lambda s: s.update(value="A" * 10_000), "$.signature.value"),
    (lambda s: s.update(alg=7), "$.signature.alg"),
])
def test_a_malformed_signature_object_is_refused_even_without_trusted_keys(tmp_path, signed, mutate, field):
    document = json.loads(signed.read_text())
    mutate(document["signature"])
    with pytest.raises(CoefficientError) as err:
        load_coefficients(_write(tmp_path / "bad.json", document))
    assert err.value.field == field


def test_signing_a_file_whose_sha256_is_stale_is_refused(tmp_path, keys):
    document = read_coefficient_document(BASELINE)
    document["Ts"] = 7.0
    with pytest.raises(CoefficientError) as err:
        sign_document(document, keys[0])
    assert err.value.field == "$.sha256"


def test_a_deployment_arriving_as_bytes_is_verified_the_same_way(signed, keys):
    trusted = TrustedKeys.load(keys[1])
    assert parse_coefficient_bytes(signed.read_bytes(), trusted=trusted).signed_by == trusted.key_ids[0]
    with pytest.raises(SignatureError, match="unsigned"):
        parse_coefficient_bytes(BASELINE.read_bytes(), trusted=trusted)


# --- the trusted-keys directory -------------------------------------------------------------


def test_an_empty_trusted_keys_directory_is_refused(tmp_path):
    with pytest.raises(KeyFileError, match="no \\*.pub files"):
        TrustedKeys.load(tmp_path)


def test_more_trusted_key_files_than_the_limit_are_refused(tmp_path, keys):
    pub = (keys[1] / "ops.pub").read_bytes()
    for i in range(MAX_TRUSTED_KEYS + 1):
        (tmp_path / f"k{i}.pub").write_bytes(pub)
    with pytest.raises(KeyFileError, match=f"more than {MAX_TRUSTED_KEYS}"):
        TrustedKeys.load(tmp_path)


def test_a_trusted_key_file_larger_than_the_limit_is_refused_naming_it(tmp_path):
    (tmp_path / "big.pub").write_bytes(b"x" * (MAX_KEY_FILE_BYTES + 1))
    with pytest.raises(KeyFileError) as err:
        TrustedKeys.load(tmp_path)
    assert err.value.field.endswith("big.pub") and f"larger than {MAX_KEY_FILE_BYTES} bytes" in err.value.reason


@pytest.mark.parametrize("what", ["directory", "key file"])
def test_a_trusted_keys_directory_or_key_others_may_replace_is_refused_naming_it(keys, what):
    trusted = keys[1]
    path = trusted if what == "directory" else trusted / "ops.pub"
    path.chmod(stat.S_IMODE(path.stat().st_mode) | stat.S_IWGRP)  # whoever may write there may add a key
    with pytest.raises(KeyFileError) as err:
        TrustedKeys.load(trusted)
    assert err.value.field == str(path) and "lets other accounts replace it (chmod go-w)" in err.value.reason


def test_a_private_key_in_the_trusted_directory_is_refused(tmp_path, keys):
    (tmp_path / "oops.pub").write_bytes(keys[0].read_bytes())
    with pytest.raises(KeyFileError, match="not a PEM public key"):
        TrustedKeys.load(tmp_path)


def test_an_undone_write_never_removes_a_file_put_in_the_place_of_one_it_wrote(tmp_path, monkeypatch):
    ours, failing, theirs = tmp_path / "a.pem", tmp_path / "b.pem", tmp_path / "theirs"
    real = signing.write_new

    def replaced_then_failing(path, data, mode, created=None):
        if path == failing:
            theirs.write_bytes(b"theirs")
            os.replace(theirs, ours)  # another process renames its file over the one written
            raise OSError(28, "No space left on device")
        real(path, data, mode, created)

    monkeypatch.setattr(signing, "write_new", replaced_then_failing)
    with pytest.raises(OSError):
        signing.write_all_new([(ours, b"ours", 0o644), (failing, b"ours", 0o644)])
    assert ours.read_bytes() == b"theirs"


# --- commands -------------------------------------------------------------------------------


def test_fieldloop_sign_signs_in_place_and_verify_exits_0_printing_the_key_id(tmp_path, keys):
    key_path, trusted_dir = keys
    path = tmp_path / "pi.json"
    path.write_bytes(BASELINE.read_bytes())
    runner = CliRunner()
    assert runner.invoke(cli, ["sign", str(path), "--key", str(key_path)]).exit_code == 0
    result = runner.invoke(cli, ["verify", str(path), "--trusted-keys", str(trusted_dir)])
    assert result.exit_code == 0, result.output
    assert TrustedKeys.load(trusted_dir).key_ids[0] in result.output


def test_fieldloop_sign_with_an_output_leaves_the_input_untouched(tmp_path, keys):
    out = tmp_path / "signed.json"
    result = CliRunner().invoke(cli, ["sign", str(BASELINE), "--key", str(keys[0]), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "signature" not in json.loads(BASELINE.read_text()) and "signature" in json.loads(out.read_text())


@pytest.mark.parametrize("case, why", [("unsigned", "unsigned"), ("tampered", "tampered"),
                                       ("untrusted", "not trusted")])
def test_fieldloop_verify_exits_1_naming_why(tmp_path, signed, keys, case, why):
    if case == "unsigned":
        path = BASELINE
    elif case == "tampered":
        document = json.loads(signed.read_text())
        document["Ts"] = 7.0
        path = _write(tmp_path / "t.json", seal(document))
    else:
        stranger, _ = generate_keypair(tmp_path / "stranger", "eve")
        path = _write(tmp_path / "eve.json", sign_document(read_coefficient_document(BASELINE), stranger))
    result = CliRunner().invoke(cli, ["verify", str(path), "--trusted-keys", str(keys[1])])
    assert result.exit_code == 1 and why in result.output


def _no_run(*args, **kwargs):
    raise AssertionError("the run started")


def test_hil_with_trusted_keys_refuses_an_unsigned_file_before_running(tmp_path, keys, monkeypatch):
    monkeypatch.setattr("fieldloop.boiler.run_hil", _no_run)
    result = CliRunner().invoke(cli, ["hil", "--minutes", "1", "--no-plot", "--zenoh", "off", "--out",
                                      str(tmp_path / "out"), "--trusted-keys", str(keys[1])])
    assert result.exit_code == 1 and "$.signature: unsigned" in result.output
    assert UNENFORCED not in result.output


def test_hil_with_trusted_keys_runs_a_file_they_signed(tmp_path, signed, keys):
    result = CliRunner().invoke(cli, ["hil", "--minutes", "2", "--no-plot", "--zenoh", "off", "--out",
                                      str(tmp_path / "out"), "--coeffs", str(signed), "--trusted-keys", str(keys[1])])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "out" / "cycles.csv").exists() and UNENFORCED not in result.stderr


def test_hil_without_trusted_keys_warns_once_that_signatures_are_not_enforced(tmp_path):
    result = CliRunner().invoke(cli, ["hil", "--minutes", "2", "--no-plot", "--zenoh", "off", "--out",
                                      str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert result.stderr.count(UNENFORCED) == 1 and "warning: coefficient signatures" not in result.stdout


def test_hil_refuses_trusted_keys_where_it_could_not_enforce_them(tmp_path, keys):
    result = CliRunner().invoke(cli, ["hil", "--scenario", "fuel-economy", "--trusted-keys", str(keys[1])])
    assert result.exit_code == 2 and "--trusted-keys" in result.output


def test_deploy_with_trusted_keys_refuses_an_unsigned_file_without_sending_it(keys, monkeypatch):
    monkeypatch.setattr("fieldloop_cli.ops._client", _no_run)
    result = CliRunner().invoke(cli, ["deploy", str(BASELINE), "--trusted-keys", str(keys[1])])
    assert result.exit_code == 1 and "not sent" in result.output and "unsigned" in result.output


def test_every_refusal_is_a_configuration_error():
    assert issubclass(SignatureError, CoefficientError) and issubclass(KeyFileError, ConfigurationError)
