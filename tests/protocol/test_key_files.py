"""A private key file is used only if it is its reader's alone: owned by this account or root,
no permission bit for the group or others (protocol.key_files); it is read bounded, and judged
on the file opened."""

import os
import threading

import pytest

from protocol.errors import ConfigurationError
from protocol.key_files import exposure, read_private_key, read_regular_file
from protocol.signing import write_new


@pytest.fixture
def key(tmp_path):
    path = tmp_path / "operator.key"
    path.write_bytes(b"secret")
    path.chmod(0o600)
    return path


def _owned_by(path, uid: int) -> os.stat_result:
    """``path``'s status as if ``uid`` owned it (changing a file's owner takes root)."""
    fields = list(os.stat(path))
    fields[4] = uid  # st_uid
    return os.stat_result(fields)


def _another_account() -> int:
    return next(uid for uid in range(1000, 70000) if uid != os.geteuid())


def test_a_key_of_this_account_with_mode_0600_is_used(key):
    assert exposure(key.stat()) is None


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o620, 0o602, 0o644])
def test_a_key_the_group_or_others_may_read_or_write_is_refused_naming_its_mode(key, mode):
    key.chmod(mode)
    assert f"mode {mode:04o}" in exposure(key.stat())


def test_a_key_another_account_owns_is_refused_naming_that_account(key):
    other = _another_account()
    reason = exposure(_owned_by(key, other))
    assert f"owned by another account (uid {other})" in reason and f"(uid {os.geteuid()})" in reason


def test_a_key_root_owns_is_used_by_any_account(key, monkeypatch):
    reader = _another_account()
    monkeypatch.setattr(os, "geteuid", lambda: reader)  # the reader is not root
    assert exposure(_owned_by(key, 0)) is None
    assert "owned by another account" in exposure(_owned_by(key, reader + 1))


def test_a_key_of_its_owners_alone_is_read_whole(key):
    assert read_private_key(key) == b"secret"


def test_an_exposed_key_is_refused_unread_naming_its_path(key):
    key.chmod(0o644)
    with pytest.raises(ConfigurationError) as err:
        read_private_key(key)
    assert err.value.field == str(key) and "mode 0644" in err.value.reason


@pytest.mark.parametrize(("case", "reason"), [("too large", "100 bytes: larger than 64 bytes"),
                                              ("a directory", "not a regular file"),
                                              ("missing", "No such file or directory")])
def test_what_is_no_key_file_is_refused_naming_its_path(key, case, reason):
    path = {"too large": key, "a directory": key.parent, "missing": key.parent / "none.key"}[case]
    if case == "too large":
        key.write_bytes(bytes(100))
    with pytest.raises(ConfigurationError) as err:
        read_private_key(path, max_bytes=64)
    assert (err.value.field, err.value.reason) == (str(path), reason)


def test_a_fifo_named_as_a_key_is_refused_at_once_not_waited_on(tmp_path):
    fifo = tmp_path / "key.fifo"
    os.mkfifo(fifo, 0o600)  # opened for reading the usual way, it would wait for a writer forever
    result = []
    reader = threading.Thread(target=lambda: result.append(_refusal_of(fifo)), daemon=True)
    reader.start()
    reader.join(10.0)
    assert result == ["not a regular file"]


def _refusal_of(path) -> str:
    try:
        read_private_key(path)
    except ConfigurationError as exc:
        return exc.reason
    return "read"


def test_a_file_that_cannot_be_read_is_refused_in_one_line_naming_it():
    with pytest.raises(ConfigurationError) as err:  # a regular file, mode 0600, this account's: reading fails
        read_regular_file("/proc/self/mem", 1024)
    assert err.value.field == "/proc/self/mem" and "\n" not in str(err.value)


def test_a_key_file_whose_write_fails_is_not_left_behind(tmp_path):
    path = tmp_path / "half.key"
    with pytest.raises(TypeError):
        write_new(path, "not bytes", 0o600)  # the file is created, then the write fails
    assert not path.exists()
