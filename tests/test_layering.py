"""Static layering check: every module's imports against docs/architecture.md.

The parts, their modules, the allowed arrows and the third-party boundaries are read from the
tables in docs/architecture.md, so the document and the check cannot drift apart. Imports are
found with ``ast`` anywhere in a module (function bodies included), so a lazy import is checked too.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "phshape"
DOC = ROOT / "docs" / "architecture.md"

def _table(heading: str) -> list[list[str]]:
    text = DOC.read_text(encoding="utf-8")
    m = re.search(rf"^## {heading}\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    assert m, f"docs/architecture.md has no '## {heading}' section"
    rows = [ln for ln in m.group(1).splitlines() if ln.startswith("|")]
    cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in rows]
    return [r for r in cells[2:]]  # header and separator rows


def _names(cell: str) -> list[str]:
    return [c.strip().strip("`") for c in cell.split(",") if c.strip() and c.strip() != "-"]


def parts() -> tuple[dict[str, list[str]], dict[str, set[str]]]:
    where, allowed = {}, {}
    for part, modules, _holds, may in _table("Parts"):
        where[part] = _names(modules)
        allowed[part] = set(_names(may))
    return where, allowed


def boundaries() -> dict[str, set[str]]:
    return {pkg.strip("`"): set(_names(only)) for pkg, only in _table("Third-party boundaries")}


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts_ = list(rel.parts)
    if parts_[-1] == "__init__":
        parts_ = parts_[:-1]
    return ".".join(parts_)


def part_of(path: Path, where: dict[str, list[str]]) -> str | None:
    rel = path.relative_to(ROOT).as_posix()
    best, best_len = None, -1
    for part, prefixes in where.items():
        for pre in prefixes:
            hit = rel == pre if pre.endswith(".py") else rel.startswith(pre.rstrip("/") + "/")
            if hit and len(pre) > best_len:
                best, best_len = part, len(pre)
    return best


def module_path(mod: str) -> Path | None:
    """File of a phshape module name (package -> its __init__.py)."""
    base = ROOT.joinpath(*mod.split("."))
    if base.with_suffix(".py").exists():
        return base.with_suffix(".py")
    if (base / "__init__.py").exists():
        return base / "__init__.py"
    return None


def imports(path: Path) -> list[tuple[int, str, list[str]]]:
    """(line, absolute module, imported names) for every import in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    me = module_name(path).split(".")
    pkg = me if path.name == "__init__.py" else me[:-1]
    out = []
    typing_only = {id(n) for n in ast.walk(tree) if isinstance(n, ast.If)
                   and ast.unparse(n.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING")
                   for n in ast.walk(n) if isinstance(n, (ast.Import, ast.ImportFrom))}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                out.append((node.lineno, a.name, []))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [a.name for a in node.names]
            # `from phshape.x import y` where y is a submodule is an import of phshape.x.y
            if mod.startswith("phshape"):
                subs = [n for n in names if module_path(f"{mod}.{n}") is not None]
                for n in subs:
                    out.append((node.lineno, f"{mod}.{n}", []))
                names = [n for n in names if n not in subs]
                if names or not subs:
                    out.append((node.lineno, mod, names))
            else:
                out.append((node.lineno, mod, names))
        if id(node) in typing_only and out and out[-1][0] == node.lineno:
            line, mod, names = out[-1]
            if not mod.startswith("phshape"):
                out[-1] = (line, mod, ["<typing>"])
    return out


def modules() -> list[Path]:
    return sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def violations() -> list[str]:
    where, allowed = parts()
    bounds = boundaries()
    found = []
    for path in modules():
        rel = path.relative_to(ROOT).as_posix()
        mine = part_of(path, where)
        if mine is None:
            found.append((rel, 0, "in no part of docs/architecture.md"))
            continue
        for line, mod, names in imports(path):
            top = mod.split(".")[0]
            if top == "phshape":
                target = module_path(mod)
                if target is None:
                    found.append((rel, line, f"imports {mod}, which does not exist"))
                    continue
                theirs = part_of(target, where)
                if theirs != mine and theirs not in allowed[mine]:
                    found.append((rel, line, f"{mine} -> {theirs} ({mod}) points against the table"))
                if target != path:
                    for n in names:
                        if n.startswith("_") and not n.startswith("__"):
                            found.append((rel, line, f"imports the private name {n} from {mod}"))
            elif top in bounds and mine not in bounds[top] and names != ["<typing>"]:
                found.append((rel, line, f"{top} is imported in {mine}; only in "
                                         f"{', '.join(sorted(bounds[top]))}"))
    return found


def test_every_rule_holds():
    bad = [f"{rel}:{line}: {msg}" for rel, line, msg in violations()]
    assert not bad, "layering violations:\n" + "\n".join(bad)


# ---- the checker itself catches what it claims to catch -----------------------------------

@pytest.fixture()
def fake_tree(tmp_path, monkeypatch):
    for rel, text in {
        "phshape/__init__.py": "",
        "phshape/errors.py": "",
        "phshape/geometry/__init__.py": "",
        "phshape/geometry/k.py": "from phshape.curves import x\n",
        "phshape/curves/__init__.py": "def f():\n    import matplotlib\n",
        "phshape/curves/a.py": "from phshape.geometry.k import _hidden\n",
        "phshape/stray.py": "",
    }.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "architecture.md").write_text(DOC.read_text(encoding="utf-8"))
    g = globals()
    monkeypatch.setitem(g, "ROOT", tmp_path)
    monkeypatch.setitem(g, "PKG", tmp_path / "phshape")
    monkeypatch.setitem(g, "DOC", tmp_path / "docs" / "architecture.md")
    return tmp_path


def test_checker_flags_up_arrows_stray_modules_private_names_and_boundaries(fake_tree):
    found = "\n".join(f"{rel}:{line}: {msg}" for rel, line, msg in violations())
    assert "phshape/geometry/k.py:1: geometry -> curves" in found
    assert "phshape/stray.py:0: in no part" in found
    assert "imports the private name _hidden" in found
    assert "phshape/curves/__init__.py:2: matplotlib is imported in curves" in found
