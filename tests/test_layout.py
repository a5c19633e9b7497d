"""The layout: no import cycle between the packages or the modules, one home per index.

The imports are read from the source with ast (every import, function-local ones and
importlib strings included), so the test needs no import of the package.
"""

from __future__ import annotations

import ast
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
    from pendulum_twin.physics.params import preset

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
