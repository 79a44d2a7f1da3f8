"""Self-contained HTML pages: a sentence, warnings, pictures, sortable tables, details.

One offline file, images inline; its layout is described in ``docs/cli-outputs.md``.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from camnoise._atomic import atomic_write_text
from camnoise._typing import PathLike
from camnoise._version import __version__

__all__ = ["Advice", "Figure", "Html", "Section", "Table", "as_text", "render_html", "text_table"]


class Html(str):
    """Text that is already HTML (a link, a marked cell): inserted as it is."""

    __slots__ = ()


@dataclass(frozen=True)
class Figure:
    """A PNG (or JPEG) image with its caption; ``name`` says which one (``"nlf"``...)."""

    png: bytes
    caption: str = ""
    name: str = ""


@dataclass(frozen=True)
class Table:
    """A table: a header and rows of cells (text, numbers or :class:`Html`)."""

    header: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]
    caption: str = ""
    sortable: bool = True


@dataclass(frozen=True)
class Advice:
    """A warning a person can act on: what was seen, what it means, what to do, for what."""

    seen: str
    means: str = ""
    action: str = ""
    where: str = ""


@dataclass(frozen=True)
class Section:
    """A part of a page, in reading order: its sentence, warnings, pictures, tables, text.

    ``details`` are sections shown collapsed; ``table`` is the plain-text table the
    command prints (not shown on the page); ``anchor`` the id links point to; ``row``
    the section's cells in the summary table of a page of several.
    """

    heading: str
    summary: str = ""
    advice: tuple[Advice, ...] = ()
    figures: tuple[Figure, ...] = ()
    tables: tuple[Table, ...] = ()
    text: str = ""
    details: tuple[Section, ...] = ()
    table: str = ""
    anchor: str = ""
    row: tuple[Any, ...] = ()


_CSP = ("default-src 'none'; img-src data:; style-src 'unsafe-inline'; "
        "script-src 'unsafe-inline'")
_CSS = """
body{font:15px/1.45 system-ui,sans-serif;margin:0 auto;max-width:1200px;padding:0 16px;
color:#222;overflow-wrap:anywhere}h1{font-size:1.5em;border-bottom:2px solid #ccc}
h2{font-size:1.2em;margin-top:1.8em;border-top:1px solid #eee;padding-top:.6em}
.summary{font-size:1.08em;background:#eef4fb;border-left:4px solid #3a76c4;padding:.4em .8em}
.advice{background:#fff5e0;border-left:4px solid #e69500;padding:.3em .8em;margin:.4em 0}
.pics{display:flex;flex-wrap:wrap;gap:12px;align-items:flex-start}figure{margin:.4em 0}
img{max-width:100%;height:auto;border:1px solid #ddd}figcaption,.meta,caption{font-size:.85em;
color:#555;max-width:640px}table{border-collapse:collapse;margin:.5em 0;font-size:.9em}
caption{text-align:left}th,td{border:1px solid #ddd;padding:2px 7px;text-align:left}
td.n{text-align:right}th{background:#f2f2f2}.sortable th{cursor:pointer}
.ext{color:#888;font-style:italic}details{margin:.6em 0}summary{cursor:pointer;color:#3a76c4}
"""
#: A cell that reads as a number (a value, maybe with its band, unit or mark): right-aligned,
#: sorted by value.  The page's script uses the same pattern.
_NUMBER = r"[-+−]?\d[\d,.]*(?:[\s%*–(].*)?"
_JS = """document.querySelectorAll('table.sortable th').forEach((th,i)=>th.addEventListener(
'click',()=>{const b=th.closest('table').tBodies[0],d=th.dataset.d=th.dataset.d==='1'?'-1':'1',
k=r=>{const s=r.cells[i].textContent.trim();return /^NUMBER$/.test(s)?
parseFloat(s.replace(/,/g,'').replace('−','-')):s};[...b.rows].sort((x,y)=>{const a=k(x),
c=k(y);return(typeof a===typeof c?(a<c?-1:a>c?1:0):typeof a==='number'?-1:1)*d})
.forEach(r=>b.appendChild(r))}));"""


def _cell(v: Any, tag: str = "td") -> str:
    text = v if isinstance(v, Html) else html.escape("–" if v is None else str(v))
    num = tag == "td" and re.fullmatch(_NUMBER, html.unescape(re.sub("<[^>]+>", "", text)))
    return f"<{tag}{' class=n' if num else ''}>{text}</{tag}>"


def _table(t: Table) -> str:
    cls = ' class="sortable"' if t.sortable else ""
    cap = f"<caption>{html.escape(t.caption)}</caption>" if t.caption else ""
    head = "".join(_cell(h, "th") for h in t.header)
    body = "".join("<tr>" + "".join(_cell(v) for v in row) + "</tr>" for row in t.rows)
    return f"<table{cls}>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _figure(f: Figure) -> str:
    mime = "jpeg" if f.png[:2] == b"\xff\xd8" else "png"
    cap = f"<figcaption>{html.escape(f.caption)}</figcaption>" if f.caption else ""
    return (f'<figure><img alt="{html.escape(f.caption or "figure")}" '
            f'src="data:image/{mime};base64,{base64.b64encode(f.png).decode()}">{cap}</figure>')


def _section(sec: Section, level: int = 2) -> str:
    esc = html.escape
    anchor = f' id="{esc(sec.anchor)}"' if sec.anchor else ""
    out = [f"<section{anchor}><h{level}>{esc(sec.heading)}</h{level}>" if level else ""]
    if sec.summary:
        out.append(f'<p class="summary">{esc(sec.summary)}</p>')
    for a in sec.advice:
        parts = [f"<b>{esc(a.where + ': ' if a.where else '')}{esc(a.seen)}</b>"]
        parts += [f"{k} {esc(v)}" for k, v in (("<i>For the numbers:</i>", a.means),
                                               ("<i>What to do:</i>", a.action)) if v]
        out.append('<div class="advice">' + "<br>".join(parts) + "</div>")
    if sec.figures:
        out.append('<div class="pics">' + "".join(_figure(f) for f in sec.figures) + "</div>")
    out += [_table(t) for t in sec.tables]
    out += [f"<p>{esc(p.strip())}</p>" for p in sec.text.split("\n\n") if p.strip()]
    out += [f"<details><summary>{esc(d.heading)}</summary>{_section(d, 0)}</details>"
            for d in sec.details]
    return "\n".join(out) + ("</section>" if level else "")


def _plain(v: Any) -> str:
    """Return a cell as text: tags dropped, an extrapolated value marked ``*``."""
    if not isinstance(v, Html):
        return "–" if v is None else str(v)
    return html.unescape(re.sub("<[^>]+>", "", re.sub(r'<span class="ext">(.*?)</span>', r"\1*",
                                                       v)))


def text_table(t: Table) -> list[str]:
    """Render a table as aligned text lines (numbers right-aligned), its caption last."""
    cells = [[_plain(v) for v in row] for row in (t.header, *t.rows)]
    w = [max(len(r[i]) for r in cells) for i in range(len(t.header))]
    right = [any(re.fullmatch(_NUMBER, r[i]) for r in cells[1:]) for i in range(len(w))]
    lines = ["  ".join(c.rjust(n) if a else c.ljust(n) for c, n, a in zip(r, w, right,
                                                                          strict=True)).rstrip()
             for r in cells]
    return lines + ([f"({t.caption})"] if t.caption else [])


def as_text(sec: Section, title: str = "") -> str:
    """Render a section as text: title, sentence, warnings, tables (details too), text."""
    lines = [title or sec.heading, *([sec.summary] if sec.summary else [])]
    for a in sec.advice:
        lines.append(f"warning: {a.where + ': ' if a.where else ''}{a.seen}")
        lines += [f"  {k}: {v}" for k, v in (("for the numbers", a.means),
                                              ("what to do", a.action)) if v]
    for t in (*sec.tables, *(t for d in sec.details for t in d.tables)):
        lines += text_table(t)
    return "\n".join(lines + [p.strip() for p in sec.text.split("\n\n") if p.strip()])


def render_html(title: str, sections: Sequence[Section], *, path: PathLike | None = None,
                meta: dict[str, Any] | None = None, protect: Sequence[PathLike] = ()) -> str:
    """Render a self-contained HTML page (one file, images inline); return its text.

    ``title`` is the page title and first heading, ``meta`` key/value pairs under it;
    with ``path`` also written there, atomically and never over ``protect``.
    """
    esc = html.escape
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M")
    info = {**(meta or {}), "camnoise": __version__, "created (UTC)": now}
    text = "\n".join([
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">',
        '<meta name="viewport" content="width=device-width,initial-scale=1">',
        f"<title>{esc(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{esc(title)}</h1>",
        '<p class="meta">' + " · ".join(f"{esc(str(k))}: {esc(str(v))}"
                                        for k, v in info.items()) + "</p>",
        *(_section(s) for s in sections),
        f"<script>{_JS.replace('NUMBER', _NUMBER)}</script></body></html>", ""])
    if path is not None:
        atomic_write_text(path, text, protect=tuple(protect))
    return text
