"""The layers hold: no import cycles in service/, the kinds sit below the pipeline and the store's
loading, above the store's data types."""

from __future__ import annotations

import ast
from pathlib import Path

SERVICE = Path(__file__).parents[2] / "service"
# what service.kinds may import: the store's data types, never its loading, nor the pipeline
KINDS_MAY_IMPORT = ("service.errors", "service.geometry.", "service.kinds.")
KINDS_MAY_IMPORT_EXACTLY = ("service.store.manifest", "service.store.objects")


def _modules() -> dict[str, Path]:
    mods = {}
    for path in SERVICE.rglob("*.py"):
        parts = path.relative_to(SERVICE.parent).with_suffix("").parts
        mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return mods


def _imports(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the service modules it imports anywhere in its source (``TYPE_CHECKING`` too)."""
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                targets = [base, *(f"{base}.{a.name}" for a in node.names)]
            else:
                continue
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    found.add(t)
        graph[name] = found
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return [*path[path.index(n) :], n]
            if n not in state and (found := visit(n)):
                return found
        state[m] = 2
        path.pop()
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_no_import_cycles_in_service() -> None:
    assert _cycle(_imports(_modules())) is None


def test_the_kinds_import_only_geometry_errors_and_the_stores_data_types() -> None:
    graph = _imports(_modules())
    for mod, targets in graph.items():
        if not mod.startswith("service.kinds"):
            continue
        for t in targets:
            ok = t.startswith(KINDS_MAY_IMPORT) or t in (*KINDS_MAY_IMPORT_EXACTLY, "service")
            assert ok or t == "service.kinds", f"{mod} imports {t}"


def test_the_store_imports_no_pipeline_and_its_data_types_no_kinds() -> None:
    graph = _imports(_modules())
    for mod, targets in graph.items():
        if mod.startswith("service.store"):
            assert not any(t.startswith(("service.pipeline", "service.api")) for t in targets), mod
        if mod in KINDS_MAY_IMPORT_EXACTLY:
            assert not any(t.startswith("service.kinds") for t in targets), mod
