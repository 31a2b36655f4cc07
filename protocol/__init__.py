"""fieldloop wire protocol: the boiler/header DBC, E2E protection, codecs.

Pure: works on payload bytes and frame ids; bus adapters live elsewhere.
"""

from protocol.codec import MessageCodec, Receiver, Reception
from protocol.crc import crc8_j1850
from protocol.database import SignalRef, load_database, resolve_signal
from protocol.e2e import E2EChecker, E2ECounters, E2EStatus, crc_ok, protect
from protocol.errors import (
    ConfigurationError,
    DatabaseError,
    DecodeError,
    EncodeError,
    ProtocolError,
    UnknownSignalError,
)

__all__ = [
    "ConfigurationError",
    "DatabaseError",
    "DecodeError",
    "E2EChecker",
    "E2ECounters",
    "E2EStatus",
    "EncodeError",
    "MessageCodec",
    "ProtocolError",
    "Receiver",
    "Reception",
    "SignalRef",
    "UnknownSignalError",
    "crc8_j1850",
    "crc_ok",
    "load_database",
    "protect",
    "resolve_signal",
]
