"""A run report as one static HTML page a reviewer opens from disk, mails or prints.

The page needs no server and no network: the style is inline, the figures' SVG is inlined,
there is no script. Every text comes from user files (drill titles, file names, event
details), so all of it is HTML-escaped; a Content-Security-Policy makes the browser refuse
any fetch the page might still contain.

The page is built with plain string joins and :func:`html.escape` rather than a template
engine: it is one fixed page, and a template engine would be a dependency of the library
for a few dozen lines of markup.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from html import escape
from pathlib import Path

from fieldloop.report_model import Check, ControllerFile, Figure, RunReport, Table, TimelineEvent

# default-src 'none' blocks every fetch (scripts, fonts, images, frames); inline style is the
# page's own and the SVG's; data: images keep an inline favicon or picture working.
_CSP = "default-src 'none'; style-src 'unsafe-inline'; img-src data:"

_STYLE = """
:root { --pass: #1a7f37; --fail: #cf222e; --line: #d0d7de; --muted: #57606a; --head: #f6f8fa; }
* { box-sizing: border-box; }
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; color: #1f2328;
       max-width: 62rem; margin: 2rem auto; padding: 0 1.5rem; }
h1 { font-size: 1.6rem; margin: 0 0 .2rem; display: flex; align-items: center; gap: .7rem; flex-wrap: wrap; }
h2 { font-size: 1.15rem; margin: 2rem 0 .6rem; padding-bottom: .25rem; border-bottom: 1px solid var(--line); }
.kind { color: var(--muted); margin: 0 0 1.2rem; }
.badge { font-size: .9rem; font-weight: 700; letter-spacing: .06em; padding: .15rem .6rem; border-radius: .3rem;
         color: #fff; }
.badge.pass, td.result.pass { background: var(--pass); }
.badge.fail, td.result.fail { background: var(--fail); }
td.result { color: #fff; font-weight: 700; text-align: center; }
dl.summary { display: grid; grid-template-columns: max-content 1fr; gap: .25rem 1.2rem; margin: 0; }
dl.summary dt { color: var(--muted); }
dl.summary dd { margin: 0; }
table { border-collapse: collapse; width: 100%; margin: .4rem 0 1rem; font-size: .92rem; }
th, td { border: 1px solid var(--line); padding: .3rem .5rem; text-align: left; vertical-align: top; }
thead th { background: var(--head); }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr.fail td:first-child { border-left: 4px solid var(--fail); }
tr.pass td:first-child { border-left: 4px solid var(--pass); }
.mono, pre { font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, monospace; font-size: .85rem; }
/* Long paths and hashes wrap rather than widen the page; a hash in lines of about half its length. */
td.path { overflow-wrap: anywhere; min-width: 14ch; }
td.hash { word-break: break-all; min-width: 33ch; }
table.compact { width: auto; min-width: 50%; }
pre { background: var(--head); border: 1px solid var(--line); padding: .7rem; white-space: pre-wrap;
      word-break: break-word; }
figure { margin: 1rem 0 1.5rem; }
figure svg { display: block; width: 100%; height: auto; }
figcaption { color: var(--muted); font-size: .92rem; margin-top: .3rem; }
@media print {
  body { margin: 0; max-width: none; font-size: 11pt; }
  .badge, td.result, tr.fail td:first-child, tr.pass td:first-child, thead th {
    -webkit-print-color-adjust: exact; print-color-adjust: exact; }
  figure, tr { break-inside: avoid; }
  h2 { break-after: avoid; }
}
"""

# Everything an SVG file may carry before its root element: a byte order mark, an XML
# declaration or other processing instruction, a DOCTYPE (with an internal subset), comments.
# None of it is valid inside an HTML body.
_SVG_PROLOG = re.compile(r"\A(?:[\s\ufeff]+|<\?.*?\?>|<!DOCTYPE(?:[^\[>]|\[[^\]]*\])*>|<!--.*?-->)*", re.S | re.I)


def write_html(report: RunReport, directory: str | Path) -> Path:
    """Write ``report`` as ``directory/index.html`` (creating the directory); return its path."""
    target = Path(directory)
    target.mkdir(parents=True, exist_ok=True)
    page = target / "index.html"
    # A file name decoded with surrogateescape carries lone surrogates UTF-8 cannot encode;
    # they are written as visible \udcXX escapes instead of failing the whole report.
    page.write_text(render_html(report), encoding="utf-8", errors="backslashreplace")
    return page


def render_html(report: RunReport) -> str:
    """The whole page as text; sections without content are left out."""
    sections = [
        _summary(report.summary),
        _checks(report.checks),
        *(_table(table, f"table-{i}") for i, table in enumerate(report.tables, 1)),
        _figures(report.figures),
        _events(report.events),
        _controllers(report.controllers),
        _versions(report.versions),
        _source(report.source),
    ]
    title = escape(report.title)
    return "\n".join([
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        '<meta name="generator" content="fieldloop">',
        # An empty inline icon: otherwise a browser may look for /favicon.ico next to the page.
        '<link rel="icon" href="data:,">',
        f"<title>{title}</title>",
        f"<style>{_STYLE}</style>",
        "</head>",
        "<body>",
        "<header>",
        f'<h1 id="title"><span class="title-text">{title}</span>{_badge(report.passed)}</h1>',
        f'<p class="kind">{escape(_kind_label(report.kind))}</p>',
        "</header>",
        "<main>",
        *(section for section in sections if section),
        "</main>",
        "</body>",
        "</html>",
        "",
    ])


def _inline_svg(svg: str) -> str:
    """The SVG document without what may precede its root element, ready to inline in HTML."""
    return _SVG_PROLOG.sub("", svg, count=1).strip()


def _kind_label(kind: str) -> str:
    return {"drill": "Failure drill report", "hil": "Hardware-in-the-loop run"}.get(kind, f"{kind} report")


def _badge(passed: bool | None) -> str:
    if passed is None:
        return ""
    word = "pass" if passed else "fail"
    return f'<span class="badge {word}" id="verdict">{word.upper()}</span>'


def _section(ident: str, heading: str, body: str, css: str = "") -> str:
    attribute = f' class="{css}"' if css else ""
    return f'<section id="{ident}"{attribute}>\n<h2>{escape(heading)}</h2>\n{body}\n</section>'


def _cell(text: object, css: str = "") -> str:
    attribute = f' class="{css}"' if css else ""
    return f"<td{attribute}>{escape(str(text))}</td>"


def _grid(header: Sequence[str], rows: Iterable[str], css: str = "") -> str:
    """A table of already rendered ``<tr>`` rows under an escaped header."""
    head = "".join(f'<th scope="col">{escape(name)}</th>' for name in header)
    attribute = f' class="{css}"' if css else ""
    return f"<table{attribute}><thead><tr>{head}</tr></thead>\n<tbody>\n" + "\n".join(rows) + "\n</tbody></table>"


def _summary(items: Sequence[tuple[str, str]]) -> str:
    if not items:
        return ""
    body = "".join(f"<dt>{escape(label)}</dt><dd>{escape(value)}</dd>" for label, value in items)
    return _section("summary", "Summary", f'<dl class="summary">{body}</dl>')


def _measured_text(check: Check) -> str:
    """The measured value with its unit, as the checks table shows it (as :meth:`Check.sentence`)."""
    if check.measured is None:
        return "none"
    value = f"{check.measured:.4g}" if isinstance(check.measured, float) else str(check.measured)
    return f"{value} {check.unit}" if check.unit else value


def _minutes_text(at_s: float | None) -> str:
    """A plant time in minutes with two decimals; "never" for None."""
    return "never" if at_s is None else f"{at_s / 60.0:.2f} min"


def _check_row(check: Check) -> str:
    word = "pass" if check.passed else "fail"
    return (f'<tr class="{word}">' + _cell(check.what) + _cell(word.upper(), f"result {word}")
            + _cell(_measured_text(check), "num") + _cell(check.bound) + _cell(_minutes_text(check.at_s), "num")
            + _cell(check.detail) + "</tr>")


def _checks(checks: Sequence[Check]) -> str:
    if not checks:
        return ""
    failed = sum(not check.passed for check in checks)
    heading = f"Checks ({len(checks) - failed} of {len(checks)} passed)"
    header = ("Check", "Result", "Measured", "Bound", "Decided at", "Detail")
    return _section("checks", heading, _grid(header, map(_check_row, checks)))


def _table(table: Table, ident: str) -> str:
    rows = ("<tr>" + "".join(_cell(value) for value in row) + "</tr>" for row in table.rows)
    return _section(ident, table.caption or "Table", _grid(table.header, rows), "data-table")


def _figure(figure: Figure) -> str:
    # The SVG is fieldloop's own plot (matplotlib), inlined as is: it is markup, not user text.
    return f'<figure>\n{_inline_svg(figure.svg)}\n<figcaption>{escape(figure.caption)}</figcaption>\n</figure>'


def _figures(figures: Sequence[Figure]) -> str:
    if not figures:
        return ""
    return _section("figures", "Figures", "\n".join(map(_figure, figures)))


def _event_row(event: TimelineEvent) -> str:
    return ("<tr>" + _cell(f"{event.t_s / 60.0:.2f}", "num") + _cell(event.kind)
            + _cell("—" if event.loop is None else event.loop) + _cell(event.detail) + "</tr>")


def _events(events: Sequence[TimelineEvent]) -> str:
    if not events:
        return ""
    return _section("events", "Events and modes",
                    _grid(("Time (min)", "Kind", "Loop", "Detail"), map(_event_row, events)))


def _controller_row(file: ControllerFile) -> str:
    return ("<tr>" + _cell(file.name) + _cell(file.path, "mono path") + _cell(file.kind) + _cell(file.role)
            + _cell(file.sha256, "mono hash") + "</tr>")


def _controllers(files: Sequence[ControllerFile]) -> str:
    if not files:
        return ""
    return _section("controllers", "Coefficient files",
                    _grid(("Name", "Path", "Kind", "Role", "SHA-256"), map(_controller_row, files)))


def _versions(versions: Sequence[tuple[str, str]]) -> str:
    if not versions:
        return ""
    rows = (f"<tr>{_cell(package)}{_cell(version, 'mono')}</tr>" for package, version in versions)
    return _section("versions", "Versions", _grid(("Package", "Version"), rows, "compact"))


def _source(source: str) -> str:
    if not source:
        return ""
    return _section("source", "Source", f"<pre>{escape(source)}</pre>")
