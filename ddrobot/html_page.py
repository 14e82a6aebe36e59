"""The HTML pieces both reports share (``report.html`` of reproduce, ``summary.html`` of a
sweep): one style sheet, one number format, one table builder, one page frame. Text that comes
from data (names, scenario values, messages) goes through :func:`text`, which escapes it."""

from __future__ import annotations

import html
import math
import numbers
from typing import Any

__all__ = ["CSS", "fmt", "page", "table", "text"]

CSS = """
body{font-family:system-ui,sans-serif;max-width:1000px;margin:2em auto;color:#222;line-height:1.4}
table{border-collapse:collapse;margin:1em 0;font-size:13px;display:block;overflow-x:auto}
td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}
.ok{color:#0a0;font-weight:bold}.fail{color:#c00;font-weight:bold}
.headline{border-left:4px solid #c60;background:#fff8f0;padding:0.5em 1em}
img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}
code{background:#f3f3f3;padding:1px 4px}pre{background:#f6f6f6;padding:1em}
"""


def text(value: Any) -> str:
    """Plain text made safe for HTML."""
    return html.escape(str(value))


def fmt(value: Any, scale: float = 1.0, digits: int = 3) -> str:
    """A number (times ``scale``) to ``digits`` significant digits; lists joined by commas; None and
    NaN as "—"; booleans as yes/no; anything else as its text."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, list | tuple):
        return ", ".join(fmt(v, scale, digits) for v in value)
    if isinstance(value, str) or (isinstance(value, numbers.Integral) and scale == 1.0):
        return str(value)
    try:
        number = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "—" if math.isnan(number) else f"{scale * number:.{digits}g}"


def table(header: list[str], rows: list[list[str]], left: tuple[int, ...] = (0,)) -> str:
    """An HTML table; cells are HTML (pass data through :func:`text` or :func:`fmt` first),
    columns in ``left`` left-aligned."""
    head = "".join(f'<th class="{"l" if i in left else ""}">{h}</th>' for i, h in enumerate(header))
    body = "".join(
        "<tr>" + "".join(f'<td class="{"l" if i in left else ""}">{c}</td>' for i, c in enumerate(r))
        + "</tr>"
        for r in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def page(title: str, body: list[str]) -> str:
    """A complete HTML document: the (escaped) title, the shared style sheet and the body parts."""
    return "\n".join(
        [
            f"<!doctype html><html><head><meta charset='utf-8'><title>{text(title)}</title>"
            f"<style>{CSS}</style></head><body>",
            *body,
            "</body></html>",
        ]
    )
