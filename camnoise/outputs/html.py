"""Self-contained HTML reports: sections of text, tables and inline PNG figures."""

from __future__ import annotations

import base64
import datetime as _dt
import html
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from camnoise._atomic import atomic_write_text
from camnoise._typing import PathLike
from camnoise._version import __version__

__all__ = ["Figure", "Section", "render_html"]


@dataclass(frozen=True)
class Figure:
    """A PNG image for an HTML report."""

    png: bytes
    caption: str = ""


@dataclass(frozen=True)
class Section:
    """An HTML report section: heading, text (blank lines start paragraphs), table, figures."""

    heading: str
    text: str = ""
    table: str = ""
    figures: tuple[Figure, ...] = field(default_factory=tuple)


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;margin:2em auto;max-width:1100px;
color:#222;padding:0 1em}
h1{font-size:1.6em;border-bottom:2px solid #ccc}h2{font-size:1.25em;margin-top:1.6em}
pre{background:#f5f5f5;padding:.8em;overflow-x:auto;font-size:.85em;border-radius:4px}
figure{margin:1em 0}img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:.85em;color:#555}.meta{font-size:.8em;color:#666}
"""


def render_html(title: str, sections: Sequence[Section], *, path: PathLike | None = None,
                meta: dict[str, Any] | None = None, protect: Sequence[PathLike] = ()) -> str:
    """Render a self-contained HTML report (one file, images inline as base64 PNG).

    ``title`` is the page title and first heading, ``meta`` key/value lines
    shown under it; with ``path`` the page is also written there, atomically
    and never over ``protect``.  Returns the HTML text.
    """
    esc = html.escape
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>{esc(title)}</title>", f"<style>{_CSS}</style></head><body>",
             f"<h1>{esc(title)}</h1>"]
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S")
    info = {"camnoise": __version__, "created (UTC)": now, **(meta or {})}
    parts.append('<p class="meta">' + "<br>".join(
        f"{esc(str(k))}: {esc(str(v))}" for k, v in info.items()) + "</p>")
    for k, sec in enumerate(sections):
        parts.append(f'<section id="s{k}"><h2>{esc(sec.heading)}</h2>')
        for para in (p.strip() for p in sec.text.split("\n\n")):
            if para:
                parts.append(f"<p>{esc(para)}</p>")
        if sec.table:
            parts.append(f"<pre>{esc(sec.table)}</pre>")
        for fig in sec.figures:
            b64 = base64.b64encode(fig.png).decode("ascii")
            parts.append(f'<figure><img alt="{esc(fig.caption or sec.heading)}" '
                         f'src="data:image/png;base64,{b64}">')
            if fig.caption:
                parts.append(f"<figcaption>{esc(fig.caption)}</figcaption>")
            parts.append("</figure>")
        parts.append("</section>")
    parts.append("</body></html>")
    text = "\n".join(parts) + "\n"
    if path is not None:
        atomic_write_text(path, text, protect=tuple(protect))
    return text
