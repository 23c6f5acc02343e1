"""The layout's rules, checked on the source: the core never imports the trackers, no import circles, and
the core runs without torch."""

from __future__ import annotations

import ast
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("jlm_env", "policies")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            out[name.removesuffix(".__init__")] = path
    return out


def _import_edges() -> set[tuple[str, str]]:
    """(importer, imported) first-party module pairs of every import statement, module level or not."""
    modules = _modules()

    def resolve(target: str) -> str | None:
        parts = target.split(".")
        while parts and ".".join(parts) not in modules:
            parts.pop()
        return ".".join(parts) or None

    edges = set()
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            edges |= {(name, t) for t in map(resolve, targets) if t and t != name}
    return edges


def test_the_core_never_imports_the_trackers() -> None:
    upward = sorted(
        (a, b) for a, b in _import_edges() if a.startswith("jlm_env") and b.startswith("policies")
    )
    assert upward == []
    strings = [
        str(p.relative_to(ROOT))
        for p in (ROOT / "jlm_env").rglob("*.py")
        if 'import_module("policies' in p.read_text() or "'policies." in p.read_text()
    ]
    assert strings == []  # nor loads them by name: trackers and commands come through entry points


def test_no_import_cycles() -> None:
    graph: dict[str, set[str]] = defaultdict(set)
    for a, b in _import_edges():
        graph[a].add(b)

    def reaches(start: str, goal: str) -> bool:
        seen, todo = set(), [start]
        while todo:
            node = todo.pop()
            if node == goal:
                return True
            if node not in seen:
                seen.add(node)
                todo.extend(graph[node])
        return False

    cycles = sorted((a, b) for a, b in _import_edges() if reaches(b, a))
    assert cycles == []


def test_the_core_imports_without_torch() -> None:
    """Every jlm_env module imports with torch unimportable (a None entry in sys.modules)."""
    names = sorted(n for n in _modules() if n.startswith("jlm_env") and not n.endswith("__main__"))
    code = (
        "import importlib, sys\n"
        "sys.modules['torch'] = None\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        "print('ok', len(sys.modules))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.startswith("ok")
