"""The package's layers, read from the source: every import goes to the same layer or a lower one, no module
imports another in a circle, and an import inside a function is allowed only with a comment saying why.

Layers, lowest first (``LAYERS``): a module of layer i may import modules of layers 0..i. Within a layer, modules
import each other freely as long as no circle forms. The package root (``skinav_graph/__init__.py``) holds only
``__version__`` and may be imported from anywhere.
"""
from __future__ import annotations

import ast
from functools import lru_cache
from pathlib import Path

PKG = Path(__file__).resolve().parents[2] / "skinav_graph"
LAYERS = (
    ("core",), ("nav",), ("sensors",), ("data",), ("models",), ("problem",), ("solvers",), ("sim",),
    ("evaluate",), ("io",), ("report", "viz"), ("app",), ("cli", "__main__"),
)
LAYER_OF = {name: i for i, names in enumerate(LAYERS) for name in names}
# why an import inside a function is allowed: a comment on its line, or in the block of imports and comments right
# above it, must say so
WHY_MARKERS = ("import time", "optional", "lazy", "only when", "only where", "heavy")


@lru_cache(maxsize=1)
def modules() -> dict[str, Path]:
    out = {}
    for f in PKG.rglob("*.py"):
        parts = f.relative_to(PKG.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = f
    return out


def imports(mods: dict[str, Path]):
    """(importer, imported, lineno, inside_function) for every import of a package module (parsed once)."""
    return _imports()


@lru_cache(maxsize=1)
def _imports() -> tuple:
    return tuple(_walk_imports(modules()))


def _walk_imports(mods: dict[str, Path]):
    for m, f in mods.items():
        tree = ast.parse(f.read_text())
        funcs = {id(n): n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
        inside = set()
        for fn in funcs.values():
            for n in ast.walk(fn):
                inside.add(id(n))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                base = m if f.name == "__init__.py" else m.rsplit(".", 1)[0]
                for _ in range(node.level - 1):
                    base = base.rsplit(".", 1)[0]
                if node.level:
                    target = base + ("." + node.module if node.module else "")
                else:
                    target = node.module or ""
                cands = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in mods] or [target]
            elif isinstance(node, ast.Import):
                cands = [a.name for a in node.names]
            else:
                continue
            for c in cands:
                if c in mods and c != m and not m.startswith(c + "."):
                    yield m, c, node.lineno, id(node) in inside


def layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYER_OF.get(parts[1]) if len(parts) > 1 else None


def test_every_module_has_a_layer():
    missing = sorted(m for m in modules() if m != "skinav_graph" and layer(m) is None)
    assert not missing, f"modules outside every layer (add their package to LAYERS): {missing}"


def test_no_upward_import():
    up = [f"{a} (layer {layer(a)}) imports {b} (layer {layer(b)}), line {ln}"
          for a, b, ln, _ in imports(modules()) if b != "skinav_graph" and layer(b) > layer(a)]
    assert not up, "imports that go up a layer:\n" + "\n".join(up)


def test_root_holds_only_the_version():
    tree = ast.parse((PKG / "__init__.py").read_text())
    assert not [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]


def test_no_import_circle():
    mods = modules()
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for a, b, _, _ in imports(mods):
        edges[a].add(b)
    index, low, stack, on, circles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v), on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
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
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    assert not circles, "import circles:\n" + "\n".join(" <-> ".join(c) for c in circles)


def test_imports_inside_functions_say_why():
    mods = modules()
    bare = []
    for a, b, ln, inside in imports(mods):
        if not inside:
            continue
        lines = mods[a].read_text().splitlines()
        k = ln - 1                 # the import line and the block of imports and comments right above it
        while k > 0 and lines[k - 1].strip().startswith(("#", "from ", "import ")):
            k -= 1
        context = " ".join(lines[k:ln]).lower()
        if not any(w in context for w in WHY_MARKERS):
            bare.append(f"{a}:{ln} imports {b}")
    assert not bare, ("imports inside functions without a comment saying what they buy "
                      f"({', '.join(WHY_MARKERS)}):\n" + "\n".join(bare))
