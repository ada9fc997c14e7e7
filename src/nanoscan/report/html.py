"""A small, dependency-free HTML report writer.

The page opens from disk in any browser (no server, no scripts); figures are PNG files
next to it, referenced by relative paths.
"""
from __future__ import annotations

import html
import os
from dataclasses import dataclass, field
from pathlib import Path

from nanoscan.formats.files import write_text_atomic

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#1b1b1b;line-height:1.45}
h1{font-size:1.7em;margin-bottom:.2em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
.sub{color:#555;margin-top:0} figure{margin:1.2em 0} figure img{max-width:100%;border:1px solid #ddd}
figcaption{color:#444;font-size:.92em;margin-top:.3em} table{border-collapse:collapse;margin:1em 0}
td,th{border:1px solid #ccc;padding:.3em .7em;text-align:right} th{background:#f3f3f3} td:first-child,th:first-child{text-align:left}
.ok{color:#1a7f37} .bad{color:#b42318} .warn{color:#9a6700} pre{background:#f6f8fa;padding:.6em;overflow:auto;font-size:.88em}
.status{font-weight:600}
"""


@dataclass
class Section:
    """One section of the report: a title, paragraphs, tables and figures, in order."""

    title: str
    status: str = "ok"                       # "ok", "failed", "skipped"
    blocks: list = field(default_factory=list)

    def text(self, s: str) -> "Section":
        """Append a paragraph (plain text, escaped)."""
        self.blocks.append(("p", s))
        return self

    def pre(self, s: str) -> "Section":
        """Append preformatted text."""
        self.blocks.append(("pre", s))
        return self

    def table(self, header: list, rows: list, caption: str = "") -> "Section":
        """Append a table; cells are formatted with str()."""
        self.blocks.append(("table", (header, rows, caption)))
        return self

    def figure(self, path, caption: str) -> "Section":
        """Append a figure (a PNG path) with its caption."""
        self.blocks.append(("fig", (Path(path), caption)))
        return self


@dataclass
class Report:
    """An HTML report made of sections."""

    title: str
    subtitle: str = ""
    sections: list = field(default_factory=list)

    def section(self, title: str, status: str = "ok") -> Section:
        """Append and return a new section."""
        s = Section(title, status)
        self.sections.append(s)
        return s

    def render(self, base_dir) -> str:
        """Return the HTML text; figure paths are made relative to ``base_dir``."""
        base = Path(base_dir).resolve()
        e = html.escape
        out = ["<!DOCTYPE html>", "<html lang='en'><head><meta charset='utf-8'>",
               f"<title>{e(self.title)}</title><style>{_CSS}</style></head><body>",
               f"<h1>{e(self.title)}</h1>"]
        if self.subtitle:
            out.append(f"<p class='sub'>{e(self.subtitle)}</p>")
        out.append("<ol>" + "".join(f"<li><a href='#s{i}'>{e(s.title)}</a> "
                                    f"<span class='{ 'ok' if s.status == 'ok' else 'bad'}'>{'' if s.status == 'ok' else '(' + e(s.status) + ')'}</span></li>"
                                    for i, s in enumerate(self.sections)) + "</ol>")
        for i, s in enumerate(self.sections):
            out.append(f"<h2 id='s{i}'>{i + 1}. {e(s.title)}</h2>")
            if s.status != "ok":
                out.append(f"<p class='status bad'>Step {e(s.status)}.</p>")
            for kind, val in s.blocks:
                if kind == "p":
                    out.append(f"<p>{e(val)}</p>")
                elif kind == "pre":
                    out.append(f"<pre>{e(val)}</pre>")
                elif kind == "table":
                    header, rows, caption = val
                    t = ["<table>"]
                    if caption:
                        t.append(f"<caption>{e(caption)}</caption>")
                    t.append("<tr>" + "".join(f"<th>{e(str(h))}</th>" for h in header) + "</tr>")
                    for r in rows:
                        t.append("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>")
                    t.append("</table>")
                    out.append("".join(t))
                elif kind == "fig":
                    path, caption = val
                    rel = os.path.relpath(Path(path).resolve(), base)
                    out.append(f"<figure><img src='{e(rel)}' alt='{e(caption)}'><figcaption>{e(caption)}</figcaption></figure>")
        out.append("</body></html>")
        return "\n".join(out) + "\n"

    def write(self, path) -> None:
        """Write the report to ``path`` atomically."""
        path = Path(path)
        write_text_atomic(path, self.render(path.parent))
