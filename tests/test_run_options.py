"""`fieldloop run` options that can go wrong: with a valid --can-key the runtime authenticates CAN
commands (no warning that they are not); a malformed key file, one others may read, or a
--state-dir it cannot write, is refused in one line naming it."""

import logging

from click.testing import CliRunner

from fieldloop_cli.main import cli
from tests.conftest import BASELINE

FAST = ["--zenoh", "off", "--minutes", "1", "--rate", "50"]
KEY_HEX = "00112233445566778899aabbccddeeff\n"


def _run_with_key(tmp_path, text: str, mode: int):
    """`fieldloop run` with a command key file holding ``text`` at ``mode``; (the file, the result)."""
    key = tmp_path / "command.key"
    key.write_text(text)
    key.chmod(mode)
    return key, CliRunner().invoke(cli, ["run", str(BASELINE), "--channel", f"can-key-{mode:o}", "--can-key", str(key),
                                         *FAST])


def test_run_with_a_command_key_does_not_warn_that_commands_are_unauthenticated(tmp_path, caplog):
    with caplog.at_level(logging.WARNING):
        _, result = _run_with_key(tmp_path, KEY_HEX, 0o600)
    assert result.exit_code == 0, result.output
    assert not [r for r in caplog.records if "not authenticated" in r.getMessage()]


def test_run_without_a_command_key_warns_once(caplog):
    with caplog.at_level(logging.WARNING):
        result = CliRunner().invoke(cli, ["run", str(BASELINE), "--channel", "can-key-none", *FAST])
    assert result.exit_code == 0, result.output
    assert len([r for r in caplog.records if "not authenticated" in r.getMessage()]) == 1


def test_a_malformed_command_key_is_refused_naming_the_file(tmp_path):
    key, result = _run_with_key(tmp_path, "not a key", 0o600)
    assert result.exit_code != 0 and str(key) in result.output and "hex digits" in result.output
    assert "Traceback" not in result.output


def test_a_state_directory_it_cannot_write_is_refused_in_one_line(tmp_path):
    state = tmp_path / "state"
    state.write_text("a file, not a directory")
    result = CliRunner().invoke(cli, ["run", str(BASELINE), "--channel", "state-unwritable", "--state-dir",
                                      str(state), *FAST])
    assert result.exit_code != 0 and str(state) in result.output and "Traceback" not in result.output


def test_a_command_key_others_may_read_is_refused_naming_the_file_and_its_mode(tmp_path):
    key, result = _run_with_key(tmp_path, KEY_HEX, 0o644)
    assert result.exit_code != 0 and str(key) in result.output and "mode 0644" in result.output
    assert "00112233" not in result.output and "Traceback" not in result.output
