"""A tiny document model rendered to both Markdown and self-contained HTML.

A report is a list of sections; a section holds blocks (paragraphs, tables,
figures, preformatted text).  One model, two renderers, so ``report.md`` and
``index.html`` always show the same numbers.
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field


@dataclass
class Para:
    text: str


@dataclass
class Table:
    header: list[str]
    rows: list[list[str]]
    caption: str = ""


@dataclass
class Figure:
    path: str  # relative to the report folder
    caption: str
    data: list[str] = field(default_factory=list)  # files with the data behind it


@dataclass
class Pre:
    text: str


Block = Para | Table | Figure | Pre


@dataclass
class Section:
    title: str
    blocks: list[Block] = field(default_factory=list)
    anchor: str = ""

    def add(self, *blocks: Block) -> Section:
        self.blocks.extend(blocks)
        return self


def _md_escape_cell(s: str) -> str:
    return s.replace("|", "\\|")


def to_markdown(title: str, sections: list[Section]) -> str:
    """Render the document as GitHub-flavoured Markdown."""
    out = [f"# {title}", ""]
    out.append("Contents: " + " · ".join(f"[{s.title}](#{s.anchor})" for s in sections))
    out.append("")
    for s in sections:
        out += [f'<a id="{s.anchor}"></a>', "", f"## {s.title}", ""]
        for b in s.blocks:
            if isinstance(b, Para):
                out += [b.text, ""]
            elif isinstance(b, Pre):
                out += ["```", b.text.rstrip("\n"), "```", ""]
            elif isinstance(b, Table):
                if b.caption:
                    out += [f"*{b.caption}*", ""]
                out.append("| " + " | ".join(_md_escape_cell(h) for h in b.header) + " |")
                out.append("|" + "---|" * len(b.header))
                for r in b.rows:
                    out.append("| " + " | ".join(_md_escape_cell(c) for c in r) + " |")
                out.append("")
            elif isinstance(b, Figure):
                out += [f"![{b.caption}]({b.path})", "", f"*{b.caption}*"
                        + (" Data: " + ", ".join(f"[{d}]({d})" for d in b.data) if b.data else ""), ""]
    return "\n".join(out) + "\n"


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
h1{border-bottom:2px solid #444}h2{border-bottom:1px solid #ccc;margin-top:2em}
table{border-collapse:collapse;margin:0.5em 0 1em;font-size:0.9em}
td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}th{background:#f3f3f3}
td:first-child,th:first-child{text-align:left}
figure{margin:1em 0}img{max-width:100%;border:1px solid #eee}figcaption{font-size:0.9em;color:#555}
pre{background:#f7f7f7;padding:0.7em;overflow-x:auto;font-size:0.85em}
nav a{margin-right:0.8em}
"""


def to_html(title: str, sections: list[Section]) -> str:
    """Render the document as one self-contained HTML page (figures next to it, no network)."""
    e = html.escape
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">', f"<title>{e(title)}</title>",
           f"<style>{_CSS}</style></head><body>", f"<h1>{e(title)}</h1>", "<nav>"]
    out += [f'<a href="#{s.anchor}">{e(s.title)}</a>' for s in sections]
    out.append("</nav>")
    for s in sections:
        out.append(f'<h2 id="{s.anchor}">{e(s.title)}</h2>')
        for b in s.blocks:
            if isinstance(b, Para):
                out.append(f"<p>{_inline(b.text)}</p>")
            elif isinstance(b, Pre):
                out.append(f"<pre>{e(b.text)}</pre>")
            elif isinstance(b, Table):
                if b.caption:
                    out.append(f"<p><em>{_inline(b.caption)}</em></p>")
                out.append("<table><tr>" + "".join(f"<th>{e(h)}</th>" for h in b.header) + "</tr>")
                for r in b.rows:
                    out.append("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>")
                out.append("</table>")
            elif isinstance(b, Figure):
                data = (" Data: " + ", ".join(f'<a href="{e(d)}">{e(d)}</a>' for d in b.data)) if b.data else ""
                out.append(f'<figure><img src="{e(b.path)}" alt="{e(b.caption)}">'
                           f"<figcaption>{_inline(b.caption)}{data}</figcaption></figure>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def _inline(text: str) -> str:
    """Escape text and turn `code` spans into <code>."""
    parts = html.escape(text).split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
