"""The layout: no import cycle between the packages or the modules, one home per index.

The imports are read from the source with ast (every import, function-local ones and
importlib strings included), so the test needs no import of the package.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1] / "src" / "pendulum_twin"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(("pendulum_twin",) + (parts[:-1] if parts[-1] == "__init__" else parts))


def module_graph() -> dict[str, set[str]]:
    """module -> the package's modules it imports (pendulum_twin.x.y names)."""
    modules = {_module_name(f): f for f in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, f in modules.items():
        is_pkg = f.name == "__init__.py"
        for node in ast.walk(ast.parse(f.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".")[: len(mod.split(".")) - node.level + (1 if is_pkg else 0)]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                targets += [stem] + [f"{stem}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets += [a.name for a in node.names]
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) \
                    and node.value.startswith("pendulum_twin."):
                targets.append(node.value.split(":")[0])
            ancestors = {".".join(mod.split(".")[:k]) for k in range(1, mod.count(".") + 1)}
            for t in targets:
                # a submodule import initialises its parent packages: not an edge
                if t in modules and t != mod and t not in ancestors:
                    graph[mod].add(t)
            if isinstance(node, ast.ImportFrom) and stem in ancestors and \
                    any(f"{stem}.{a.name}" not in modules for a in node.names):
                # ... but reading a name of a parent package is (``from .. import __version__``)
                graph[mod].add(stem)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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
                out.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            visit(v)
    return out


def package_graph(graph):
    """Edges between the top-level packages (the package's own __init__ and the command
    shells, which import everything, left out)."""
    top = lambda m: m.split(".")[1] if m.count(".") else "__init__"  # noqa: E731
    shells = {"__init__", "__main__", "cli", "commands"}
    pg: dict[str, set[str]] = {}
    for a, bs in graph.items():
        for b in bs:
            if top(a) != top(b) and top(a) not in shells and top(b) != "__init__":
                pg.setdefault(top(a), set()).add(top(b))
    return pg


def test_the_graph_reader_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    g = module_graph()
    assert "pendulum_twin.physics.equations" in g["pendulum_twin.integrate.fixed_step"]


def test_no_import_cycle_between_packages():
    assert cycles(package_graph(module_graph())) == []


def test_no_import_cycle_between_modules():
    assert cycles(module_graph()) == []


def test_physics_imports_nothing_above_it():
    g = module_graph()
    for mod, deps in g.items():
        if mod.startswith("pendulum_twin.physics"):
            above = [d for d in deps if not d.startswith(("pendulum_twin.physics", "pendulum_twin.errors",
                                                          "pendulum_twin.inputs"))]
            assert not above, (mod, above)


def test_inputs_imports_only_errors():
    """inputs.py is layer 0 (physics reads its parameter files through it): it uses errors.py alone."""
    g = module_graph()
    for mod in ("pendulum_twin.inputs", "pendulum_twin.errors"):
        assert g[mod] <= {"pendulum_twin.errors"}, (mod, g[mod])


def test_index_constants_follow_their_name_lists():
    from pendulum_twin.physics import layout
    from pendulum_twin.physics.equations import constants
    from pendulum_twin.physics.param_files import preset

    p = preset("rig")
    arr = p.to_array()
    assert arr[layout.P_M] == p.cart.mass and arr[layout.P_TAUC] == p.pendulum.dry
    assert arr[layout.P_SX] == p.cart.static_ratio
    for k, name in enumerate(layout.PARAM_NAMES):
        assert arr[k] == p.get(name), name
    c = constants(arr)
    assert len(c) == len(layout.CONST_NAMES)
    r = p.drive.pulley_radius
    assert np.isclose(c[layout.C_MEQ], p.cart.mass + p.pendulum.mass + p.motor.inertia / r ** 2)
    assert np.isclose(c[layout.C_JP], p.pendulum.inertia + p.pendulum.mass * p.pendulum.length ** 2)
    assert np.isclose(c[layout.C_KR], p.motor.k / r)
    assert np.isclose(c[layout.C_XMAX], p.track.half_length)
    assert np.isclose(c[layout.C_FS], p.cart.dry * p.cart.static_ratio)
    assert np.isclose(c[layout.C_TAUS], p.pendulum.dry * p.pendulum.static_ratio)


# -- the layer table of docs/architecture.md -----------------------------------------------

DOC = ROOT.parents[1] / "docs" / "architecture.md"


def layer_table(text: str | None = None) -> list[tuple[int, list[str]]]:
    """The rows of the first markdown table under the first heading of docs/architecture.md:
    (layer number, the packages and top-level modules of its second column, in the row's
    order).  ``physics/`` -> ``physics``, ``errors.py`` -> ``errors``, ``__init__.py`` -> ``__init__``
    (the package root)."""
    text = DOC.read_text() if text is None else text
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("# "))
    rows, seen_table = [], False
    for ln in lines[start + 1:]:
        if ln.startswith("#"):
            break
        if not ln.startswith("|"):
            if seen_table:
                break
            continue
        seen_table = True
        cells = [c.strip() for c in ln.strip().strip("|").split("|")]
        if not cells[0].isdigit():  # the header and the |---| line
            continue
        names = [n.rstrip("/").removesuffix(".py") for n in re.findall(r"`([^`]+)`", cells[1])]
        rows.append((int(cells[0]), names))
    return rows


def _top(module: str) -> str:
    """pendulum_twin.x.y -> x (a package or a top-level module); the root -> __init__."""
    return module.split(".")[1] if module.count(".") else "__init__"


def layer_violations(graph: dict[str, set[str]], rows) -> list[str]:
    """Imports against the table: a module may import its own package, anything in a row
    above its own, and in its own row only what is listed before its package.

    Why listed-before and not the whole row: a row groups small peers (the leaf modules of
    layer 0; lab, validation, rig and sweep) but the order still matters, e.g. outputs.py
    imports errors.py and rig/robustness.py runs its draws through sweep/; an import the
    other way would be a hidden cycle risk the row would not show.  A package is in one row."""
    rank = {name: (layer, pos) for layer, names in rows for pos, name in enumerate(names)}
    out = []
    for mod, deps in sorted(graph.items()):
        a = _top(mod)
        for dep in sorted(deps):
            b = _top(dep)
            if a == b or a not in rank or b not in rank:
                continue  # own package; a package missing from the table fails its own test
            if rank[b] >= rank[a]:
                out.append(f"{mod} (layer {rank[a][0]}: {a}) imports {dep} (layer {rank[b][0]}: {b}), "
                           f"which is not above it in docs/architecture.md's table")
    return out


def _packages() -> set[str]:
    """Every package and top-level module of src/pendulum_twin (the root as __init__)."""
    return {p.stem if p.is_file() else p.name for p in ROOT.iterdir()
            if (p.is_file() and p.suffix == ".py") or (p.is_dir() and (p / "__init__.py").exists())}


def test_the_layer_table_reader_finds_a_violation():
    rows = layer_table("# t\n\n| layer | package | what |\n|---|---|---|\n| 0 | `errors.py`, `outputs.py` | x |\n"
                       "| 1 | `physics/` | y |\n| 2 | `later/` | not yet written |\n")
    assert rows == [(0, ["errors", "outputs"]), (1, ["physics"]), (2, ["later"])]
    graph = {"pendulum_twin.outputs": {"pendulum_twin.errors"},
             "pendulum_twin.errors": {"pendulum_twin.outputs"},
             "pendulum_twin.physics.a": {"pendulum_twin.physics.b", "pendulum_twin.errors"},
             "pendulum_twin.physics.b": set()}
    assert layer_violations(graph, rows) == [
        "pendulum_twin.errors (layer 0: errors) imports pendulum_twin.outputs (layer 0: outputs), "
        "which is not above it in docs/architecture.md's table"]
    graph["pendulum_twin.outputs"].add("pendulum_twin.physics.b")
    assert len(layer_violations(graph, rows)) == 2


def test_every_package_is_in_the_layer_table():
    listed = {n for _, names in layer_table() for n in names}
    # a row whose package does not exist yet is allowed (the table may run ahead of the code)
    missing = sorted(_packages() - listed)
    assert not missing, (f"{', '.join(missing)}: not in the layer table of docs/architecture.md; add each to "
                         "the row of the layer it belongs to (it may import only the rows above it)")
    names = [n for _, ns in layer_table() for n in ns]
    assert len(names) == len(set(names)), f"a package is in two rows of the layer table: {names}"


def test_each_module_imports_only_the_layers_above_it():
    violations = layer_violations(module_graph(), layer_table())
    assert not violations, "\n".join(violations)
