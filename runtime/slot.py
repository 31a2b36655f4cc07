"""The active coefficient set of a runtime, replaced only by a file that passes the loader."""

from __future__ import annotations

from pathlib import Path

from protocol.coefficients import CoefficientError, CoefficientSet, SignatureVerifier, load_coefficients


class CoefficientSlot:
    """Holds the coefficient set in force. A rejected file never replaces it."""

    def __init__(self, db, active: CoefficientSet | None = None, accept_marginal: bool = False,
                 trusted: SignatureVerifier | None = None):
        """``accept_marginal``: the loader's explicit override for controllers declared
        "marginal, accepted as is" (never set it for files that arrive over the network).
        ``trusted`` (a :class:`protocol.signing.TrustedKeys`): when given, a file must carry a
        valid signature by one of those keys to replace the active set."""
        self._db = db
        self._accept_marginal = accept_marginal
        self._trusted = trusted
        self._active = active
        self.rejections: list[CoefficientError] = []

    @property
    def active(self) -> CoefficientSet | None:
        return self._active

    def load(self, path: str | Path) -> CoefficientSet:
        """Validate ``path`` and make it active; on rejection keep the old set and re-raise."""
        try:
            candidate = load_coefficients(path, db=self._db, accept_marginal=self._accept_marginal,
                                          trusted=self._trusted)
        except CoefficientError as exc:
            self.rejections.append(exc)
            raise
        self._active = candidate
        return candidate
