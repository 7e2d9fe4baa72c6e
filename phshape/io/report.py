"""Reports as Markdown and self-contained HTML, from one list of blocks.

A :class:`Report` collects headings, paragraphs, tables and figures; ``to_markdown`` links the
figures (relative paths in the run folder), ``to_html`` embeds them as base64 PNG so the HTML file
can be mailed or archived on its own. No third-party Markdown renderer is needed.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import math
import platform
import shlex
import sys
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from phshape.io.latex import booktabs_table

#: References named in every report's method paragraph.
THESIS = ("I. Singh, *Curve based approach for shape reconstruction of continuum manipulators*, "
          "PhD thesis, Université de Lille, 2018")
FAROUKI_2008 = ("R.T. Farouki, C. Giannelli, C. Manni, A. Sestini, \"Identification of spatial PH "
                "quintic Hermite interpolants with near-optimal shape measures\", *Computer Aided "
                "Geometric Design* 25 (2008) 274-297")
_MIME = {".png": "image/png", ".svg": "image/svg+xml", ".gif": "image/gif", ".jpg": "image/jpeg"}


def fmt(value, digits: int | str = 3) -> str:
    """Format a table cell: floats with ``digits`` decimals, NaN as an en dash.

    ``digits`` may also be ``"s<k>"`` (e.g. ``"s3"``): ``k`` significant digits, in fixed
    notation between 0.001 and 10^6 and in scientific notation outside (energies of 1e-4 1/mm
    do not print as 0.000).
    """
    if isinstance(digits, str):
        return fmt_sig(value, int(digits[1:]))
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


def fmt_sig(value, sig: int = 3) -> str:
    """``sig`` significant digits (see :func:`fmt`); integers and text unchanged."""
    if value is None:
        return "–"
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    if math.isnan(v):
        return "–"
    if v == 0:
        return "0"
    mag = math.floor(math.log10(abs(v)))
    if mag < -3 or mag >= 6:
        return f"{v:.{max(sig - 1, 0)}e}"
    return f"{v:.{max(sig - 1 - mag, 0)}f}"


def format_rows(rows: list[list], digits: int | str | list = 3) -> list[list[str]]:
    """Format table cells the way the report shows them (also used for the LaTeX tables)."""
    out = []
    for row in rows:
        d = digits if isinstance(digits, list) else [digits] * len(row)
        out.append([fmt(v, k) for v, k in zip(row, d)])
    return out


def config_hash(resolved: dict) -> str:
    """SHA-256 of the resolved config as canonical JSON (sorted keys)."""
    text = json.dumps(resolved, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def command_line() -> str:
    """The command line of this process, shell-quoted (``phshape ...`` when run as the CLI)."""
    argv = list(sys.argv)
    if argv and Path(argv[0]).name in ("phshape", "__main__.py"):
        argv[0] = "phshape"
    return shlex.join(argv)


@dataclass
class _Block:
    kind: str
    payload: object


@dataclass
class Report:
    """An ordered list of report blocks rendered to Markdown and HTML.

    ``notes``: the lines of the "Warnings" section shown after the headline (none: no section);
    the caller sets them with :meth:`warnings` just before rendering (a use case passes its
    run's report notes: the take's or the batch's warnings).
    """

    title: str
    blocks: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def warnings(self, lines) -> None:
        """The lines of the "Warnings" section (replacing any set before)."""
        self.notes = list(lines)

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(_Block("heading", (level, text)))

    def paragraph(self, text: str) -> None:
        self.blocks.append(_Block("paragraph", text))

    def bullets(self, items: list[str]) -> None:
        self.blocks.append(_Block("bullets", list(items)))

    def table(self, header: list[str], rows: list[list], caption: str | None = None,
              digits: int | list[int] = 3) -> None:
        if not isinstance(digits, list):
            digits = [digits] * len(header)
        cells = format_rows(rows, digits)
        self.blocks.append(_Block("table", (list(header), cells, caption)))

    def figure(self, path: Path, relpath: str, caption: str) -> None:
        self.blocks.append(_Block("figure", (Path(path), relpath, caption)))

    def code(self, text: str) -> None:
        self.blocks.append(_Block("code", text))

    def latex(self, header: list[str], rows: list[list], digits: int | str | list = 3,
              caption: str | None = None) -> str:
        """The booktabs LaTeX of a table, formatted exactly as :meth:`table` shows it."""
        return booktabs_table(list(header), format_rows(rows, digits), caption)

    def method(self, text: str) -> None:
        """The "Method" section: what was computed, with the references to cite."""
        self.heading("Method")
        self.paragraph(text)
        self.bullets([THESIS + ".", FAROUKI_2008 + "."])

    def provenance_file(self, manifest_path: Path) -> None:
        """:meth:`provenance` from a run folder's ``manifest.json`` (nothing if it is missing)."""
        p = Path(manifest_path)
        if p.is_file():
            self.provenance(json.loads(p.read_text(encoding="utf-8")))

    def provenance(self, manifest: dict) -> None:
        """The closing provenance block: version, command line, config + hash, inputs, date, machine."""
        resolved = manifest.get("config", {}).get("resolved", {})
        created = manifest.get("created_unix")
        when = (datetime.fromtimestamp(created, timezone.utc) if created is not None
                else datetime.now(timezone.utc))
        self.heading("Provenance")
        items = [f"phshape {manifest.get('phshape_version', '?')}, command `{manifest.get('command', '')}`",
                 f"command line: `{manifest.get('command_line') or command_line()}`",
                 f"config: `{manifest.get('config', {}).get('path', '')}`, resolved config "
                 f"SHA-256 `{config_hash(resolved)}`"]
        items += [f"input `{i['path']}` SHA-256 `{i['sha256']}`" for i in manifest.get("inputs", [])]
        items += [f"date: {when.strftime('%Y-%m-%d %H:%M:%S')} UTC",
                  f"machine: {platform.node()} ({platform.platform()}), Python "
                  f"{manifest.get('python', platform.python_version())}"]
        self.bullets(items)
        # collapsed: a <details> element in HTML, a fenced block at the very end in Markdown
        self.blocks.append(_Block("appendix", (
            f"Resolved config (JSON), SHA-256 {config_hash(resolved)[:12]}",
            json.dumps(resolved, indent=1, sort_keys=True, default=str))))

    # ---- rendering ------------------------------------------------------------------
    def _rendered_blocks(self) -> list:
        """The blocks, with the :attr:`notes` (if any) after the first paragraph (the headline)."""
        notes = list(self.notes)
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
        for b in self.blocks:  # long appendices (the resolved config) close the file
            if b.kind == "appendix":
                title, text = b.payload
                out += ["---", "", f"*{title}:*", "", "```json", text, "```", ""]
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
                mime = _MIME.get(Path(path).suffix.lower(), "image/png")
                body.append(
                    f'<figure><img alt="{esc(caption)}" src="data:{mime};base64,{data}">'
                    f"<figcaption>{esc(caption)}</figcaption></figure>"
                )
            elif b.kind == "code":
                body.append(f"<pre>{esc(b.payload)}</pre>")
            elif b.kind == "appendix":
                title, text = b.payload
                body.append(f"<details><summary>{esc(title)}</summary><pre>{esc(text)}</pre>"
                            "</details>")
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
