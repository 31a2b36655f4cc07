"""Loading the DBC and resolving ``Message.Signal`` names."""

import dataclasses
import importlib.resources

import pytest

from protocol.database import SignalRef, e2e_data_id, load_database, resolve_signal
from protocol.errors import DatabaseError, ProtocolError, UnknownSignalError

DBC_HEADER = 'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: Plant Runtime\n\n'
DATA_ID_DEFINITION = (
    '\nBA_DEF_ BO_ "E2E_DataID" INT 0 65535;\nBA_DEF_DEF_ "E2E_DataID" 0;\n'
)


def write_dbc(tmp_path, body):
    path = tmp_path / "test.dbc"
    path.write_text(DBC_HEADER + body + DATA_ID_DEFINITION)
    return path


def test_the_default_database_is_loaded_once_and_shared():
    assert load_database() is load_database()


def test_the_default_database_is_the_packaged_dbc():
    packaged = importlib.resources.files("protocol").joinpath("boiler_header.dbc")
    with importlib.resources.as_file(packaged) as path:
        from_path = load_database(path)
    assert [m.name for m in from_path.messages] == [
        m.name for m in load_database().messages
    ]


def test_a_database_loaded_from_a_path_is_a_new_object(tmp_path):
    path = write_dbc(
        tmp_path,
        'BO_ 16 Probe: 1 Plant\n SG_ Level : 0|8@1+ (1,0) [0|255] "" Runtime\n',
    )
    assert load_database(path).get_message_by_name("Probe").frame_id == 16
    assert load_database(path) is not load_database(path)


def test_resolve_signal_gives_frame_id_range_unit_and_scale():
    assert resolve_signal(load_database(), "BoilerSensors.HeaderPressure") == SignalRef(
        message="BoilerSensors",
        signal="HeaderPressure",
        frame_id=0x100,
        minimum=4.0,
        maximum=10.5535,
        unit="MPa",
        scale=0.0001,
        offset=4.0,
    )


def test_resolve_signal_gives_an_empty_unit_for_a_dimensionless_enum():
    assert resolve_signal(load_database(), "RuntimeStatus.Loop1Mode").unit == ""


def test_a_signal_ref_is_frozen():
    ref = resolve_signal(load_database(), "BoilerActuators.FiringRate")
    with pytest.raises(dataclasses.FrozenInstanceError):
        ref.maximum = 2.0


def test_a_signal_ref_knows_its_qualified_name():
    assert resolve_signal(
        load_database(), "BoilerActuators.SprayFlow"
    ).qualified_name == ("BoilerActuators.SprayFlow")


def test_an_unknown_message_raises_unknown_signal_error_naming_the_message():
    with pytest.raises(
        UnknownSignalError, match="unknown message 'BoilerSensor'"
    ) as raised:
        resolve_signal(load_database(), "BoilerSensor.DrumLevel")
    assert (raised.value.message, raised.value.signal) == ("BoilerSensor", None)


def test_an_unknown_signal_raises_unknown_signal_error_naming_signal_and_message():
    with pytest.raises(
        UnknownSignalError, match="'DrumLvl' in message 'BoilerSensors'"
    ) as raised:
        resolve_signal(load_database(), "BoilerSensors.DrumLvl")
    assert (raised.value.message, raised.value.signal) == ("BoilerSensors", "DrumLvl")


@pytest.mark.parametrize(
    "name", ["BoilerSensors", "BoilerSensors.", ".DrumLevel", "A.B.C"]
)
def test_a_name_not_of_the_form_message_dot_signal_is_rejected(name):
    with pytest.raises(UnknownSignalError, match="Message.Signal"):
        resolve_signal(load_database(), name)


def test_unknown_signal_error_is_a_protocol_error_and_a_key_error():
    assert issubclass(UnknownSignalError, ProtocolError)
    assert issubclass(UnknownSignalError, KeyError)


def test_unknown_signal_error_text_is_not_quoted_like_a_key_error():
    assert str(UnknownSignalError("M", "S", "unknown signal")) == "unknown signal"


def test_a_message_with_e2e_signals_and_a_data_id_is_protected(tmp_path):
    path = write_dbc(
        tmp_path,
        "BO_ 16 Probe: 8 Plant\n"
        ' SG_ E2E_CRC : 0|8@1+ (1,0) [0|255] "" Runtime\n'
        ' SG_ E2E_Counter : 8|4@1+ (1,0) [0|15] "" Runtime\n'
        'BA_ "E2E_DataID" BO_ 16 777;\n',
    )
    assert e2e_data_id(load_database(path).get_message_by_name("Probe")) == 777


def test_a_message_with_e2e_signals_but_no_data_id_is_a_database_error(tmp_path):
    path = write_dbc(
        tmp_path,
        "BO_ 16 Probe: 8 Plant\n"
        ' SG_ E2E_CRC : 0|8@1+ (1,0) [0|255] "" Runtime\n'
        ' SG_ E2E_Counter : 8|4@1+ (1,0) [0|15] "" Runtime\n',
    )
    with pytest.raises(DatabaseError, match="'Probe'"):
        e2e_data_id(load_database(path).get_message_by_name("Probe"))


def test_a_data_id_on_a_message_without_e2e_signals_is_a_database_error(tmp_path):
    path = write_dbc(
        tmp_path,
        'BO_ 16 Probe: 8 Plant\n SG_ Level : 0|8@1+ (1,0) [0|255] "" Runtime\n'
        'BA_ "E2E_DataID" BO_ 16 777;\n',
    )
    with pytest.raises(DatabaseError, match="'Probe'"):
        e2e_data_id(load_database(path).get_message_by_name("Probe"))


def test_an_e2e_crc_outside_byte_0_is_a_database_error(tmp_path):
    path = write_dbc(
        tmp_path,
        "BO_ 16 Probe: 8 Plant\n"
        ' SG_ E2E_Counter : 0|4@1+ (1,0) [0|15] "" Runtime\n'
        ' SG_ E2E_CRC : 8|8@1+ (1,0) [0|255] "" Runtime\n'
        'BA_ "E2E_DataID" BO_ 16 777;\n',
    )
    with pytest.raises(DatabaseError, match="E2E_CRC"):
        e2e_data_id(load_database(path).get_message_by_name("Probe"))
