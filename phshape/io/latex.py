"""LaTeX tables (booktabs) ready for ``\\input`` in a paper.

One writer for every summary table: ``\\begin{tabular}`` with ``\\toprule``/``\\midrule``/
``\\bottomrule`` (needs ``\\usepackage{booktabs}``), numbers right-aligned, text left-aligned,
special characters escaped. The caller formats the numbers (the same cells as the report).
"""

from __future__ import annotations

_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
            "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
            "^": r"\textasciicircum{}", "µ": r"\textmu{}", "–": "--", "≤": r"$\leq$"}


def escape(text: str) -> str:
    """Escape LaTeX special characters in a cell."""
    return "".join(_SPECIAL.get(ch, ch) for ch in str(text))


def booktabs_table(header: list[str], rows: list[list[str]], caption: str | None = None) -> str:
    """A booktabs ``tabular`` (wrapped in a ``table`` float when ``caption`` is given)."""
    numeric = [all(_is_number(r[j]) for r in rows) and bool(rows) for j in range(len(header))]
    spec = "".join("r" if n else "l" for n in numeric)
    lines = [f"\\begin{{tabular}}{{{spec}}}", r"\toprule",
             " & ".join(escape(h) for h in header) + r" \\", r"\midrule"]
    lines += [" & ".join(escape(c) for c in r) + r" \\" for r in rows]
    lines += [r"\bottomrule", r"\end{tabular}"]
    if caption:
        lines = [r"\begin{table}[htbp]", r"\centering", f"\\caption{{{escape(caption)}}}",
                 *lines, r"\end{table}"]
    return "\n".join(lines) + "\n"


def _is_number(cell: str) -> bool:
    c = str(cell).strip()
    if c in ("–", "-", ""):
        return True
    try:
        float(c.replace("×10", "e").replace(" ", ""))
    except ValueError:
        return False
    return True
