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


#: The longest module the house allows (issue 23: a module over this is split by subsystem).
MAX_LINES = 1000
#: Methods that change a list, dict, set or deque in place.
MUTATORS = frozenset({"append", "appendleft", "extend", "extendleft", "insert", "update", "add",
                      "setdefault", "pop", "popleft", "popitem", "clear", "remove", "discard",
                      "sort", "reverse", "__setitem__", "__delitem__", "difference_update",
                      "intersection_update", "symmetric_difference_update"})


def _module_names(tree: ast.Module) -> set[str]:
    """Names bound by assignment at module level (top level, or in a top-level if/try/with)."""
    names: set[str] = set()

    def visit(body):
        for node in body:
            targets = []
            if isinstance(node, ast.Assign):
                targets = node.targets
            elif isinstance(node, (ast.AnnAssign, ast.AugAssign)):
                targets = [node.target]
            for t in targets:
                for n in ast.walk(t):
                    if isinstance(n, ast.Name):
                        names.add(n.id)
            for field in ("body", "orelse", "finalbody", "handlers"):
                sub = getattr(node, field, None)
                if isinstance(node, (ast.If, ast.Try, ast.With)) and isinstance(sub, list):
                    visit([h for x in sub for h in ([x] if not isinstance(x, ast.ExceptHandler)
                                                    else x.body)])

    visit(tree.body)
    return names


def _locals(fn) -> set[str]:
    args = fn.args
    out = {a.arg for a in args.args + args.posonlyargs + args.kwonlyargs}
    out |= {a.arg for a in (args.vararg, args.kwarg) if a is not None}
    for n in ast.walk(fn):
        if isinstance(n, ast.Name) and isinstance(n.ctx, (ast.Store, ast.Del)):
            out.add(n.id)
        elif isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and n is not fn:
            out.add(n.name)
    return out


def state_violations(path: Path) -> list[tuple[str, int, str]]:
    """Run state in module scope: a ContextVar, a ``global`` statement, a module-level name
    changed inside a function (assigned through ``[k] =``/``del x[k]``, or a mutating method:
    ``.append``, ``.update``...), and a module over :data:`MAX_LINES` lines."""
    rel = path.relative_to(ROOT).as_posix()
    text = path.read_text(encoding="utf-8")
    tree = ast.parse(text, filename=str(path))
    found = []
    n_lines = len(text.splitlines())
    if n_lines > MAX_LINES:
        found.append((rel, 0, f"{n_lines} lines; a module has at most {MAX_LINES}"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            if name == "ContextVar":
                found.append((rel, node.lineno, "a contextvars.ContextVar: pass the state "
                                                "explicitly (a Run, an options object)"))
    module_level = _module_names(tree)
    seen: set[tuple[int, str]] = set()
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        local = _locals(fn)
        for node in ast.walk(fn):
            hit = None
            if isinstance(node, ast.Global):
                hit = f"global {', '.join(node.names)}: module state changed at run time"
            elif isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Delete)):
                targets = node.targets if isinstance(node, (ast.Assign, ast.Delete)) else [node.target]
                for t in targets:
                    if (isinstance(t, ast.Subscript) and isinstance(t.value, ast.Name)
                            and t.value.id in module_level and t.value.id not in local):
                        hit = f"the module-level {t.value.id} is changed at run time ([...] =)"
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                  and node.func.attr in MUTATORS and isinstance(node.func.value, ast.Name)
                  and node.func.value.id in module_level and node.func.value.id not in local):
                hit = (f"the module-level {node.func.value.id} is changed at run time "
                       f"(.{node.func.attr})")
            if hit and (node.lineno, hit) not in seen:
                seen.add((node.lineno, hit))
                found.append((rel, node.lineno, hit))
    return found


def test_no_run_state_in_modules_and_no_module_over_the_limit():
    bad = [f"{rel}:{line}: {msg}" for path in modules() for rel, line, msg in
           state_violations(path)]
    assert not bad, "module state / size violations:\n" + "\n".join(bad)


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
        "phshape/geometry/state.py": (
            "import contextvars\nfrom collections import deque\n"
            "_CV = contextvars.ContextVar('x')\nCACHE = {}\nSEEN = []\nQ = deque()\n"
            "if True:\n    HOOKS = set()\nN = 0\nFIXED = (1, 2)\n"
            "def f(k, v):\n    CACHE[k] = v\n    SEEN.append(k)\n    HOOKS.add(v)\n"
            "    Q.appendleft(k)\n    del CACHE[k]\n"
            "def g():\n    global N\n    N += 1\n"
            "def h(SEEN):\n    SEEN.append(1)\n    local = {}\n    local['a'] = 1\n"
            "    return FIXED[0]\n"),
        "phshape/geometry/long.py": "x = 1\n" * (MAX_LINES + 1),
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


def test_checker_flags_context_vars_run_time_registries_globals_and_long_modules(fake_tree):
    got = {(line, msg.split(" ")[0] + " " + msg.split(" ")[2] if "module-level" in msg else msg)
           for path in modules() for rel, line, msg in state_violations(path)
           if rel == "phshape/geometry/state.py"}
    lines = sorted(line for line, _m in got)
    assert lines == [3, 12, 13, 14, 15, 16, 18], got          # h() mutates only its own names
    found = "\n".join(f"{rel}:{line}: {msg}" for path in modules()
                       for rel, line, msg in state_violations(path))
    assert "phshape/geometry/state.py:3: a contextvars.ContextVar" in found
    assert "phshape/geometry/state.py:18: global N" in found
    assert f"phshape/geometry/long.py:0: {MAX_LINES + 1} lines" in found
