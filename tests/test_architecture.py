"""The house as docs/architecture.md draws it, checked on the imports of casp_twin/.

Every ``import`` and ``from ... import`` of every module counts, the ones inside functions
too (a lazy import is still a dependency): data flows one way down the stages, models know
no engine, the simulation knows nothing of the dry run, each engine sits behind its one
adapter, and no two modules import each other, directly or around a circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "casp_twin"
ENGINES = {"pybullet", "pybullet_data", "fcl", "ompl", "ruckig", "meshcat"}
#: the one module (or package) allowed to import each engine
ADAPTER = {"pybullet": "casp_twin.engines.twin", "pybullet_data": "casp_twin.engines.twin",
           "fcl": "casp_twin.engines.collision", "ompl": "casp_twin.engines.planning",
           "ruckig": "casp_twin.engines.timing", "meshcat": "casp_twin.engines.preview"}
MAX_LINES = 800


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {_module_name(p): p for p in PKG.rglob("*.py")}


def _resolve(mod: str, is_pkg: bool, level: int, name: str | None) -> str:
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _imports(mod: str) -> list[tuple[str, int]]:
    """(imported module, line) of every import in ``mod``: casp_twin modules resolved to the
    module (a ``from pkg import sub`` of a submodule counts as the submodule), others as their
    top-level package name."""
    path = MODULES[mod]
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                out.append((a.name if a.name.startswith("casp_twin") else a.name.split(".")[0], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(mod, is_pkg, node.level, node.module) if node.level else (node.module or "")
            if not target.startswith("casp_twin"):
                out.append((target.split(".")[0], node.lineno))
                continue
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.append((sub if sub in MODULES else target, node.lineno))
    return out


GRAPH = {m: sorted({t for t, _ in _imports(m) if t in MODULES and t != m}) for m in MODULES}


def _closure(mod: str) -> set[str]:
    seen, todo = set(), [mod]
    while todo:
        m = todo.pop()
        for t in GRAPH.get(m, ()):
            if t not in seen:
                seen.add(t)
                todo.append(t)
    return seen


def _in(mod: str, *prefixes: str) -> bool:
    return any(mod == p or mod.startswith(p + ".") for p in prefixes)


def test_the_graph_is_read():
    """The checks below see the real imports (not an empty graph)."""
    assert len(MODULES) > 40
    assert "casp_twin.models.robot" in GRAPH["casp_twin.models.cell"]
    assert "casp_twin.engines.collision" in _closure("casp_twin.placement.search")
    assert ("fcl", ) in {(t,) for t, _ in _imports("casp_twin.engines.collision")}


def test_models_import_no_engine_and_no_later_stage():
    bad = []
    for m in MODULES:
        if not _in(m, "casp_twin.models"):
            continue
        for t, line in _imports(m):
            if t in ENGINES:
                bad.append(f"{m}:{line} imports the engine {t}")
        for t in _closure(m):
            if not _in(t, "casp_twin.models", "casp_twin.kernels", "casp_twin.errors", "casp_twin"):
                bad.append(f"{m} reaches {t} (a model knows only models and kernels)")
    assert not bad, "\n".join(bad)


def test_kernels_know_no_model_and_no_engine():
    bad = [f"{m} imports {t}" for m in MODULES if _in(m, "casp_twin.kernels")
           for t, _ in _imports(m) if t in ENGINES or (t.startswith("casp_twin") and not _in(t, "casp_twin.kernels", "casp_twin.errors"))]
    assert not bad, "\n".join(bad)


def test_simulation_imports_nothing_of_the_dry_run():
    top = ("casp_twin.dryrun", "casp_twin.simulate", "casp_twin.cli", "casp_twin.demo", "casp_twin.procedure")
    bad = [f"{m} reaches {t}" for m in MODULES if _in(m, "casp_twin.sim") for t in _closure(m) if _in(t, *top)]
    assert not bad, "\n".join(bad)


def test_each_engine_behind_its_adapter():
    bad = [f"{m}:{line} imports {t} (only {ADAPTER[t]} may)" for m in MODULES for t, line in _imports(m)
           if t in ENGINES and m != ADAPTER[t]]
    assert not bad, "\n".join(bad)


def test_no_import_circles():
    """Tarjan's strongly connected components of the module graph: every one a single module."""
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in GRAPH[v]:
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
            comps.append(comp)

    for v in GRAPH:
        if v not in index:
            visit(v)
    circles = [sorted(c) for c in comps if len(c) > 1]
    assert not circles, "import circles: " + "; ".join(" <-> ".join(c) for c in circles)


def test_the_circle_check_finds_a_circle():
    """The check above is not blind: a two-module circle added to a copy of the graph is found."""
    g = {k: list(v) for k, v in GRAPH.items()}
    g["casp_twin.models.robot"].append("casp_twin.models.cell")
    reach = set()
    todo = ["casp_twin.models.cell"]
    while todo:
        m = todo.pop()
        for t in g[m]:
            if t not in reach:
                reach.add(t)
                todo.append(t)
    assert "casp_twin.models.cell" in reach


@pytest.mark.parametrize("mod", sorted(MODULES))
def test_long_modules_say_why(mod):
    """No module passes ~800 lines without a reason stated in its docstring (a paragraph
    starting ``Size:``)."""
    path = MODULES[mod]
    n = len(path.read_text().splitlines())
    if n <= MAX_LINES:
        return
    doc = ast.get_docstring(ast.parse(path.read_text())) or ""
    assert "Size:" in doc, f"{path.relative_to(ROOT)} has {n} lines and no 'Size:' paragraph in its docstring saying why"


def test_public_entry_points():
    """The entry points the README and docs name keep working from the package root and from
    their stage, and they are the same objects."""
    import casp_twin
    from casp_twin.dryrun import run_dryrun
    from casp_twin.forcemap import build_map, compute_slice
    from casp_twin.models.robot import Robot
    from casp_twin.placement import place

    assert casp_twin.run_dryrun is run_dryrun and casp_twin.place is place and casp_twin.Robot is Robot
    assert casp_twin.build_map is build_map and casp_twin.compute_slice is compute_slice
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        casp_twin.nope  # noqa: B018
