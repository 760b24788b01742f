"""The layering of docs/architecture.md, read from the source: every import of every module
(at module level, inside functions, under TYPE_CHECKING) points down the layers or
sideways within one; the runtime imports nothing but the standard library and numpy; the
module-level imports have no cycle, and neither do the imports inside functions."""

from __future__ import annotations

import ast
import functools
import sys

import pytest
from source_tree import ROOT, modules, tree

#: the layers, bottom first: a module may import from its own layer and those below
LAYERS = ("fmu_qpid", "toolbox.sim", "toolbox.design", "toolbox.compiled", "toolbox.fmi",
          "toolbox.verify", "toolbox.studies", "toolbox.cli", "toolbox")
#: utilities every toolbox layer may use; they import only the runtime
UTILITIES = ("toolbox.progress", "toolbox.threads")
#: what the runtime may import besides itself and the standard library
RUNTIME_THIRD_PARTY = {"numpy"}
#: ... and the one exception: PythonFMU's entry point imports PythonFMU's base class
RUNTIME_EXCEPTIONS = {"fmu_qpid.fmu.pythonfmu_slave": {"pythonfmu"}}


def _is_type_checking(test: ast.expr) -> bool:
    return ast.unparse(test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING")


def _imports(mod: str) -> list[tuple[str, str, int]]:
    """(target, kind, line) of each import of ``mod``; target is the most specific name
    imported (a module of the tree if it is one, ``from a import b`` -> a.b), kind is
    "module" (run at import), "function" (inside a function) or "typing" (TYPE_CHECKING)."""
    path = modules()[mod]
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out: list[tuple[str, str, int]] = []

    def visit(node: ast.AST, kind: str) -> None:
        for child in ast.iter_child_nodes(node):
            k = kind
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                k = "function" if kind == "module" else kind
            elif isinstance(child, ast.If) and _is_type_checking(child.test):
                for sub in child.body:
                    visit_one(sub, "typing")
                for sub in child.orelse:
                    visit_one(sub, kind)
                continue
            visit_one(child, k)

    def visit_one(child: ast.AST, kind: str) -> None:
        if isinstance(child, ast.Import):
            out.extend((a.name, kind, child.lineno) for a in child.names)
        elif isinstance(child, ast.ImportFrom):
            base = child.module or ""
            if child.level:
                anchor = package.split(".")[: len(package.split(".")) - child.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for a in child.names:
                sub = f"{base}.{a.name}"
                out.append((sub if sub in modules() else base, kind, child.lineno))
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)) and kind == "module":
            visit(child, "function")
        else:
            visit(child, kind)

    visit(tree(mod), "module")
    return out


@functools.cache
def graph() -> dict[str, list[tuple[str, str, int]]]:
    """mod -> its imports of the tree's modules (target, kind, line)."""
    return {m: [(t, k, n) for t, k, n in _imports(m) if t in modules()] for m in modules()}


def layer(mod: str) -> int | None:
    """The index of ``mod``'s layer in LAYERS, or None for a utility."""
    if mod in UTILITIES:
        return None
    best = max((p for p in LAYERS if mod == p or mod.startswith(p + ".")), key=len)
    return LAYERS.index(best)


def _upward(mod: str, target: str) -> bool:
    if mod in UTILITIES:
        return not (target in UTILITIES or layer(target) == 0)
    if target in UTILITIES:
        return layer(mod) == 0
    return layer(target) > layer(mod)


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in edges.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            strong(v)
    return sorted(out)


def _edges(kinds: set[str]) -> dict[str, set[str]]:
    return {m: {t for t, k, _ in imps if k in kinds and t != m} for m, imps in graph().items()}


pytestmark = pytest.mark.slow               # (parses the tree: ~1 s on two busy cores)


def test_the_layers_cover_the_tree():
    """Each module is in one layer (or a utility), and each layer has modules."""
    assert len(modules()) > 50
    for mod in modules():
        assert layer(mod) is not None or mod in UTILITIES, mod
    used = {layer(m) for m in modules() if m not in UTILITIES}
    assert used == set(range(len(LAYERS)))
    assert set(UTILITIES) <= set(modules())


def test_every_import_points_down_or_sideways():
    up = [f"{modules()[m].relative_to(ROOT)}:{line} ({kind}) {m} -> {t}"
          for m, imps in graph().items() for t, kind, line in imps if _upward(m, t)]
    assert not up, "imports up the layers:\n" + "\n".join(up)


def test_no_module_imports_a_facade():
    """The packages' __init__ export the public names; inside a package the modules import
    the modules (fmu_qpid's names imported from inside fmu_qpid while it initialises would
    be a cycle; toolbox's would load every layer)."""
    bad = [f"{modules()[m].relative_to(ROOT)}:{line} {m} -> {t}"
           for m, imps in graph().items() for t, _, line in imps
           if t in ("fmu_qpid", "toolbox") and m != t and m.startswith(t + ".")]
    assert not bad, "\n".join(bad)


def test_the_runtime_imports_only_numpy_and_the_standard_library():
    allowed = set(sys.stdlib_module_names) | RUNTIME_THIRD_PARTY | {"fmu_qpid", "__future__"}
    bad = []
    for mod in modules():
        if layer(mod) != 0:
            continue
        extra = RUNTIME_EXCEPTIONS.get(mod, set())
        for target, kind, line in _imports(mod):
            top = target.split(".")[0]
            if top not in allowed and top not in extra:
                bad.append(f"{modules()[mod].relative_to(ROOT)}:{line} ({kind}) imports {target}")
    assert not bad, "\n".join(bad)


def test_the_module_level_imports_have_no_cycle():
    assert _cycles(_edges({"module"})) == []


def _function_cycles() -> list[list[str]]:
    return _cycles(_edges({"module", "function"}))


def test_no_cycle_through_imports_inside_functions():
    assert _function_cycles() == []


def test_the_checks_can_fail():
    """The rules catch what they are for: an upward import, a runtime import of scipy, a
    cycle (the checks above would pass on an empty graph)."""
    assert _upward("toolbox.sim.simulate", "toolbox.design.claims")
    assert _upward("fmu_qpid.controller", "toolbox.progress")
    assert _upward("toolbox.progress", "toolbox.sim.result")
    assert not _upward("toolbox.cli", "toolbox.progress")
    assert not _upward("toolbox.design.lmi.direct", "toolbox.design.spec")
    assert not _upward("toolbox.fmi.controller_fmu", "fmu_qpid")
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert any(t == "numpy" for t, _, _ in _imports("fmu_qpid.controller"))
    kinds = {k for imps in graph().values() for _, k, _ in imps}
    assert kinds == {"module", "function", "typing"}
