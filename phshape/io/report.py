"""Reports as Markdown and self-contained HTML, from one list of blocks.

A :class:`Report` collects headings, paragraphs, tables and figures; ``to_markdown`` links the
figures (relative paths in the run folder), ``to_html`` embeds them as base64 PNG so the HTML file
can be mailed or archived on its own. No third-party Markdown renderer is needed.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

#: Returns the run's warning lines for the report being rendered (set by phshape.pipeline.common).
_notes_provider: list[Callable[[], list[str]]] = []


def set_notes_provider(provider: Callable[[], list[str]]) -> None:
    """Install the function whose lines every report shows under "Warnings" (after the headline)."""
    _notes_provider[:] = [provider]


def _notes() -> list[str]:
    return list(_notes_provider[0]()) if _notes_provider else []


def fmt(value, digits: int = 3) -> str:
    """Format a table cell: floats with ``digits`` decimals, NaN as an en dash."""
    if value is None:
        return "–"
    if isinstance(value, float) or hasattr(value, "dtype"):
        try:
            v = float(value)
        except (TypeError, ValueError):
            return str(value)
        if math.isnan(v):
            return "–"
        if v != 0 and (abs(v) >= 1e6 or abs(v) < 10 ** (-digits)):
            return f"{v:.{digits}g}"
        if float(v).is_integer() and abs(v) < 1e6 and digits == 0:
            return f"{int(v)}"
        return f"{v:.{digits}f}"
    return str(value)


@dataclass
class _Block:
    kind: str
    payload: object


@dataclass
class Report:
    """An ordered list of report blocks rendered to Markdown and HTML."""

    title: str
    blocks: list = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(_Block("heading", (level, text)))

    def paragraph(self, text: str) -> None:
        self.blocks.append(_Block("paragraph", text))

    def bullets(self, items: list[str]) -> None:
        self.blocks.append(_Block("bullets", list(items)))

    def table(self, header: list[str], rows: list[list], caption: str | None = None,
              digits: int | list[int] = 3) -> None:
        if isinstance(digits, int):
            digits = [digits] * len(header)
        cells = [[fmt(v, d) for v, d in zip(row, digits)] for row in rows]
        self.blocks.append(_Block("table", (list(header), cells, caption)))

    def figure(self, path: Path, relpath: str, caption: str) -> None:
        self.blocks.append(_Block("figure", (Path(path), relpath, caption)))

    def code(self, text: str) -> None:
        self.blocks.append(_Block("code", text))

    # ---- rendering ------------------------------------------------------------------
    def _rendered_blocks(self) -> list:
        """The blocks, with the run's warnings (if any) after the first paragraph (the headline)."""
        notes = _notes()
        if not notes:
            return list(self.blocks)
        extra = [_Block("heading", (2, "Warnings")), _Block("bullets", notes)]
        first = next((i for i, b in enumerate(self.blocks) if b.kind == "paragraph"), -1)
        return self.blocks[:first + 1] + extra + self.blocks[first + 1:]

    def to_markdown(self) -> str:
        out = [f"# {self.title}", ""]
        for b in self._rendered_blocks():
            if b.kind == "heading":
                level, text = b.payload
                out += [f"{'#' * level} {text}", ""]
            elif b.kind == "paragraph":
                out += [b.payload, ""]
            elif b.kind == "bullets":
                out += [f"- {item}" for item in b.payload] + [""]
            elif b.kind == "table":
                header, rows, caption = b.payload
                if caption:
                    out += [f"*{caption}*", ""]
                out.append("| " + " | ".join(header) + " |")
                out.append("|" + "|".join("---" for _ in header) + "|")
                out += ["| " + " | ".join(r) + " |" for r in rows]
                out.append("")
            elif b.kind == "figure":
                _, rel, caption = b.payload
                out += [f"![{caption}]({rel})", "", f"*{caption}*", ""]
            elif b.kind == "code":
                out += ["```", b.payload, "```", ""]
        return "\n".join(out)

    def to_html(self) -> str:
        esc = html.escape
        body = [f"<h1>{esc(self.title)}</h1>"]
        for b in self._rendered_blocks():
            if b.kind == "heading":
                level, text = b.payload
                body.append(f"<h{level}>{esc(text)}</h{level}>")
            elif b.kind == "paragraph":
                body.append(f"<p>{_inline(b.payload)}</p>")
            elif b.kind == "bullets":
                body.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b.payload) + "</ul>")
            elif b.kind == "table":
                header, rows, caption = b.payload
                cap = f"<caption>{esc(caption)}</caption>" if caption else ""
                head = "".join(f"<th>{esc(h)}</th>" for h in header)
                trs = "".join(
                    "<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows
                )
                body.append(f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{trs}</tbody></table>")
            elif b.kind == "figure":
                path, _, caption = b.payload
                data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
                body.append(
                    f'<figure><img alt="{esc(caption)}" src="data:image/png;base64,{data}">'
                    f"<figcaption>{esc(caption)}</figcaption></figure>"
                )
            elif b.kind == "code":
                body.append(f"<pre>{esc(b.payload)}</pre>")
        return _HTML_TEMPLATE.format(title=esc(self.title), body="\n".join(body))


def _inline(text: str) -> str:
    """Escape text and render `code` spans and **bold** (the only inline markup used)."""
    parts = html.escape(text).split("`")
    for i in range(1, len(parts), 2):
        parts[i] = f"<code>{parts[i]}</code>"
    joined = "".join(parts)
    bold = joined.split("**")
    for i in range(1, len(bold), 2):
        bold[i] = f"<strong>{bold[i]}</strong>"
    return "".join(bold)


_HTML_TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; max-width: 1100px;
       margin: 2em auto; padding: 0 1em; color: #222; line-height: 1.45; }}
table {{ border-collapse: collapse; margin: 1em 0; font-variant-numeric: tabular-nums; }}
th, td {{ border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }}
th {{ background: #f3f3f3; }} td:first-child, th:first-child {{ text-align: left; }}
caption {{ caption-side: top; text-align: left; font-style: italic; padding-bottom: 0.3em; }}
figure {{ margin: 1.5em 0; }} img {{ max-width: 100%; }}
figcaption {{ font-style: italic; color: #555; }}
code {{ background: #f3f3f3; padding: 0 0.2em; }} pre {{ background: #f6f6f6; padding: 0.8em; overflow-x: auto; }}
</style></head><body>
{body}
</body></html>
"""
