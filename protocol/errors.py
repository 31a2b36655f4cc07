"""Exception tree of the protocol package.

Every error names the object it is about (message, signal, field) both in its
text and as attributes, so callers can log or branch without parsing strings.
"""

from __future__ import annotations


class ProtocolError(Exception):
    """Root of every error raised by ``protocol`` (and of the field errors elsewhere that derive
    from :class:`ConfigurationError`)."""


class ConfigurationError(ProtocolError, ValueError):
    """A value is refused: ``field`` names it (a JSON path, an option, an argument), ``reason``
    says why. The base of every such error in fieldloop (files, plant descriptions, designs)."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


class DatabaseError(ProtocolError):
    """The DBC content breaks a rule the protocol relies on (e.g. E2E layout).

    ``message`` is None when the problem is not tied to one message.
    """

    def __init__(self, reason: str, message: str | None = None) -> None:
        self.message = message
        self.reason = reason
        super().__init__(
            f"message {message!r}: {reason}" if message is not None else reason
        )


class UnknownSignalError(ProtocolError, KeyError):
    """A ``Message.Signal`` (or message) name is not in the database.

    Also a ``KeyError`` so name lookups behave like mapping lookups.
    ``signal`` is None when the message itself is missing.
    """

    def __init__(self, message: str, signal: str | None, reason: str) -> None:
        self.message = message
        self.signal = signal
        self.reason = reason
        super().__init__(reason)

    def __str__(self) -> str:
        # KeyError.__str__ would repr() the text and wrap it in quotes.
        return self.reason


class EncodeError(ProtocolError, ValueError):
    """Application values cannot be encoded into a frame of ``message``.

    ``signal`` is None when the problem is not tied to one signal.
    """

    def __init__(self, message: str, signal: str | None, reason: str) -> None:
        self.message = message
        self.signal = signal
        self.reason = reason
        where = f"{message}.{signal}" if signal is not None else message
        super().__init__(f"cannot encode {where}: {reason}")


class DecodeError(ProtocolError, ValueError):
    """A payload cannot be decoded as ``message`` (lengths in bytes)."""

    def __init__(self, message: str, expected_length: int, actual_length: int) -> None:
        self.message = message
        self.expected_length = expected_length
        self.actual_length = actual_length
        super().__init__(
            f"cannot decode {message}: expected {expected_length} bytes, "
            f"got {actual_length}"
        )
