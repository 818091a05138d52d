"""The import graph, read from the sources (ast): the layers, and no cycles.

The layers (issue 11): core and io <- image stages, fit, ``sim`` <- ``pileimg.runs`` <- ``pileimg.cli``.
``sim`` imports nothing from ``pileimg``; nothing below ``pileimg.runs`` imports it or the CLI.
Every import that runs counts, also those inside functions (a lazy import is still a
dependency); imports under ``if TYPE_CHECKING:`` do not run and are left out.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Absolute names of the modules that *path* imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    me = _module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out: set[str] = set()
    for node in _runtime_nodes(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{alias.name}" for alias in node.names)  # "from sim import lattice"
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _runtime_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node of *tree* except the bodies of ``if TYPE_CHECKING:`` blocks."""
    out: list[ast.AST] = []
    todo = [tree]
    while todo:
        node = todo.pop()
        out.append(node)
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            todo.extend(node.orelse)
            continue
        todo.extend(ast.iter_child_nodes(node))
    return out


def _graph(package: str) -> dict[str, set[str]]:
    files = sorted((ROOT / package).rglob("*.py"))
    names = {_module_name(f): f for f in files}
    graph: dict[str, set[str]] = {}
    for name, f in names.items():
        graph[name] = {m for m in _imports(f) if m in names and m != name}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of *graph* (a list of modules, first == last), or None."""
    state: dict[str, int] = {}  # 1 = on the stack, 2 = done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_sim_imports_nothing_from_pileimg() -> None:
    offenders = sorted(
        f"{_module_name(f)} imports {m}"
        for f in (ROOT / "sim").rglob("*.py")
        for m in _imports(f)
        if m == "pileimg" or m.startswith("pileimg.")
    )
    assert offenders == []


def test_no_import_cycles_in_sim() -> None:
    assert _cycle(_graph("sim")) is None


def test_no_import_cycles_in_pileimg() -> None:
    assert _cycle(_graph("pileimg")) is None


def _layer_offenders(lower: str, upper: tuple[str, ...]) -> list[str]:
    return sorted(
        f"{_module_name(f)} imports {m}"
        for f in (ROOT / lower).rglob("*.py")
        for m in _imports(f)
        if any(m == u or m.startswith(u + ".") for u in upper)
        and not any(_module_name(f) == u or _module_name(f).startswith(u + ".") for u in upper)
    )


def test_the_library_does_not_import_the_runs_layer_or_the_cli() -> None:
    # pileimg/__main__.py (``python -m pileimg``) is the command line's entry point, above the CLI
    offenders = [o for o in _layer_offenders("pileimg", ("pileimg.runs", "pileimg.cli"))
                 if not o.startswith("pileimg.__main__ ")]
    assert offenders == []


def test_the_runs_layer_does_not_import_the_cli() -> None:
    assert _layer_offenders("pileimg/runs", ("pileimg.cli",)) == []


def test_the_cycle_finder_finds_a_cycle() -> None:
    """The check above can fail: a planted cycle and a planted pileimg import are found."""
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_imports_are_read_from_function_bodies_and_relative_forms(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pkg = tmp_path / "sim"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "m.py").write_text("def f():\n    from pileimg.fit import fit_tail\n    from . import n\n")
    monkeypatch.setitem(globals(), "ROOT", tmp_path)
    found = _imports(pkg / "m.py")
    assert "pileimg.fit" in found and "sim.n" in found
    (pkg / "t.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pileimg import x\nelse:\n    import numpy\n")
    found = _imports(pkg / "t.py")
    assert "pileimg" not in found and "numpy" in found
