"""The house rule: no import cycles and no upward imports, checked on the source.

Layers, lowest first (a module may import its own package and anything on a lower layer, never
above, and modules never import each other in a circle, counting imports inside functions):

0. base data and helpers: ``workbench`` itself, ``_checks``, ``_lazy``, ``types``, ``conversions``, ``geometry``,
   ``io`` (the capture format), ``meshio`` (mesh files), ``cache`` (derived data on disk), ``template`` (the face template is shared data, not a stage)
1. ``surface`` (closest points, smoothing, mesh quality), 2. ``render``
3.-7. the stages in the paper's order: ``stereo``, ``acquire`` (calibration, the picker, the
   automatic key points, which match into the right image with the stereo code), ``fit``,
   ``texture``, ``affect``
8. what the stages feed: ``telepresence``, ``report``
9. ``pipeline`` (the orchestrator that chains the stages), ``synth`` (synthetic captures)
10. ``eval`` (measurements of the pipeline), 11. ``api``, 12. ``cli``

Names that start with ``_`` stay inside their module: another module that needs one gets a
public name for it.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "workbench"
LAYERS = {"": 0, "cache": 0, "_checks": 0, "_lazy": 0, "types": 0, "conversions": 0, "camera": 0, "geometry": 0, "mesh": 0, "io": 0, "meshio": 0, "template": 0, "__main__": 12,
          "surface": 1, "render": 2, "stereo": 3, "acquire": 4, "fit": 5, "texture": 6, "affect": 7,
          "telepresence": 8, "report": 8, "pipeline": 9, "synth": 9, "eval": 10, "api": 11, "cli": 12}


def _modules() -> dict:
    out = {}
    for f in ROOT.rglob("*.py"):
        rel = f.relative_to(ROOT.parent).with_suffix("")
        name = ".".join(p for p in rel.parts if p != "__init__")
        out[name] = f
    return out


def _imports(path: Path, modules: dict) -> list:
    """(imported module, names used from it, line) of every workbench import in the file, functions
    included; ``module._name`` attribute uses of an imported module count as names used."""
    found, alias = [], {}
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("workbench"):
                    found.append((a.name, [], node.lineno))
                    if a.asname:
                        alias[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and node.module.startswith("workbench"):
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                if sub in modules:                      # "from workbench.x import module"
                    found.append((sub, [], node.lineno))
                    alias[a.asname or a.name] = sub
                else:
                    found.append((node.module, [a.name], node.lineno))
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in alias:
            found.append((alias[node.value.id], [node.attr], node.lineno))
    return found


def _layer(module: str) -> int:
    parts = module.split(".")
    return LAYERS[parts[1] if len(parts) > 1 else ""]


def _package(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _graph():
    mods = _modules()
    return mods, {m: _imports(f, mods) for m, f in mods.items()}


def test_every_package_has_a_layer():
    mods, _ = _graph()
    assert not sorted({_package(m) for m in mods} - set(LAYERS))


def test_no_upward_imports():
    mods, graph = _graph()
    bad = [f"{m}:{line} imports {t} (layer {_layer(t)} > {_layer(m)})"
           for m, imps in graph.items() for t, _, line in imps
           if _package(t) != _package(m) and _layer(t) > _layer(m)]
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    mods, graph = _graph()
    edges = {m: sorted({t for t, _, _ in imps if t in mods and t != m}) for m, imps in graph.items()}
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):                                # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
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
                cycles.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_private_names_stay_in_their_module():
    mods, graph = _graph()
    bad = [f"{m}:{line} uses {t}.{n}" for m, imps in graph.items() for t, names, line in imps for n in names
           if n.startswith("_") and not (n.startswith("__") and n.endswith("__")) and t != m]
    assert not bad, "\n".join(bad)
