"""What a run report holds, apart from how it is written (HTML page, JUnit XML, terminal).

A drill and a HIL run both fill one :class:`RunReport`; the writers in
:mod:`fieldloop.html_report` and :mod:`fieldloop.junit` only format it.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Check:
    """One pass/fail criterion, with what it measured: ``measured`` against ``bound`` (both
    in ``unit``; a mode or fault name for the non-numeric checks), decided at plant time
    ``at_s`` (None: never, e.g. a fault that was not detected)."""

    what: str
    passed: bool
    measured: float | str | None
    bound: str
    unit: str = ""
    at_s: float | None = None
    detail: str = ""

    def as_dict(self) -> dict:
        return {"what": self.what, "passed": self.passed, "measured": self.measured, "bound": self.bound,
                "unit": self.unit, "at_s": self.at_s, "detail": self.detail}

    def sentence(self) -> str:
        """One line for a terminal or a test case: ``what: measured unit (bound) at t``."""
        value = "none" if self.measured is None else (f"{self.measured:.4g}" if isinstance(self.measured, float)
                                                      else str(self.measured))
        unit = f" {self.unit}" if self.unit and self.measured is not None else ""
        when = "never" if self.at_s is None else f"at {self.at_s / 60.0:.2f} min"
        extra = f"; {self.detail}" if self.detail else ""
        return f"{self.what}: {value}{unit} (bound {self.bound}) {when}{extra}"


@dataclass(frozen=True)
class TimelineEvent:
    """Something that happened during the run at plant time ``t_s``: a supervisor event
    (mode, fault, switch, deploy, rollback, command, refused, ...) or an injected fault."""

    t_s: float
    kind: str
    loop: str | None
    detail: str


@dataclass(frozen=True)
class ControllerFile:
    """A coefficient file the run used; ``role``: e.g. "active at start", "deployed at 12 min"."""

    name: str
    path: str
    sha256: str
    kind: str
    role: str


@dataclass(frozen=True)
class Figure:
    """A plot as an SVG document (text), embedded in the page as is."""

    caption: str
    svg: str


@dataclass(frozen=True)
class Table:
    caption: str
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]


@dataclass(frozen=True)
class RunReport:
    """A whole run for a reviewer. ``passed``: None for a run without criteria (a HIL run)."""

    title: str
    kind: str  # "drill" or "hil"
    passed: bool | None
    summary: tuple[tuple[str, str], ...]  # (label, value)
    checks: tuple[Check, ...] = ()
    tables: tuple[Table, ...] = ()
    figures: tuple[Figure, ...] = ()
    events: tuple[TimelineEvent, ...] = ()
    controllers: tuple[ControllerFile, ...] = ()
    versions: tuple[tuple[str, str], ...] = field(default=())  # (package, version)
    source: str = ""  # the drill file or the command that made the run
