"""Find import cycles between cellkit's modules.

Every module under ``cellkit/`` is parsed (never imported); each ``import cellkit.x`` and
``from cellkit.x import y`` counts, at module level or inside a function, ``from . import y``
included. ``from cellkit.x import y`` is an import of ``cellkit.x.y`` when that is a module,
else of ``cellkit.x``. Prints each strongly connected component of more than one module and
exits 1 when there is any: ``python scripts/import_cycles.py``.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "cellkit"


def module_imports(root: Path = ROOT) -> dict[str, set[str]]:
    """Map each module under ``root`` (dotted name) to the cellkit modules it imports."""
    files = {}
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root.parent).with_suffix("").parts
        files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                parts = package.split(".")
                base = parts[: len(parts) - node.level + 1] if node.level else []
                source = ".".join(base + ([node.module] if node.module else []))
                subs = {f"{source}.{a.name}" for a in node.names} & files.keys()
                targets |= subs | ({source} if len(subs) < len(node.names) else set())
        graph[name] = {t for t in targets if t in files and t != name}
    return graph


def import_cycles(graph: dict[str, set[str]] | None = None) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted, in order."""
    graph = module_imports() if graph is None else graph
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = [stack.pop()]
            while component[-1] != v:
                component.append(stack.pop())
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def main() -> int:
    """Print the import cycles; 1 when there is any, else 0."""
    cycles = import_cycles()
    for component in cycles:
        print("import cycle: " + " <-> ".join(component))
    print(f"{len(cycles)} import cycle(s)" if cycles else "no import cycles")
    return 1 if cycles else 0


if __name__ == "__main__":
    sys.exit(main())
