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
            # the model, its errors and the version it stamps on a [meta] table; reading a
            # user's file is sim.param_file's (through inputs.py), not physics'
            above = [d for d in deps if not d.startswith(("pendulum_twin.physics", "pendulum_twin.errors",
                                                          "pendulum_twin._version"))]
            assert not above, (mod, above)


def test_inputs_imports_only_errors():
    """inputs.py is layer 0 (every reader of a user's file goes through it): it uses errors.py alone."""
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


# --- each fact about the rig as a device is defined once (issue 22) ---------------------------
#: fact -> (its one home, a predicate on an ast node that is a definition of it elsewhere)
def _is_num(node, *values) -> bool:
    return isinstance(node, ast.Constant) and type(node.value) in (int, float) and node.value in values


def _period_definitions(tree) -> list[int]:
    """Lines that define a sample period as a number: ``*PERIOD* = 0.025`` / ``= 25``, an
    argument or field ``*period*`` defaulting to 0.025, arithmetic ``// 25``, ``% 25``."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names = [t.id for t in targets if isinstance(t, ast.Name)]
            if any("period" in n.lower() for n in names) and _is_num(node.value, 0.025, 25, 25e-3):
                out.append(node.lineno)
        elif isinstance(node, ast.arguments):
            args = node.args[len(node.args) - len(node.defaults):] + [a for a, d in zip(node.kwonlyargs, node.kw_defaults) if d]
            defaults = list(node.defaults) + [d for d in node.kw_defaults if d]
            for a, d in zip(args, defaults):
                if "period" in a.arg.lower() and _is_num(d, 0.025, 25):
                    out.append(d.lineno)
        elif isinstance(node, ast.BinOp) and isinstance(node.op, (ast.FloorDiv, ast.Mod)) and _is_num(node.right, 25):
            out.append(node.lineno)
        elif isinstance(node, ast.keyword) and "period" in (node.arg or "") and _is_num(node.value, 0.025):
            out.append(node.lineno)
    return out


def _pulse_sentinels(tree) -> list[int]:
    """``copysign(inf, ms)``: a pulse length made into the engine's command."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "copysign" \
                and node.args and "inf" in ast.dump(node.args[0]):
            out.append(node.lineno)
    return out


def _constant(*values):
    def find(tree):
        return [n.lineno for n in ast.walk(tree) if _is_num(n, *values)]
    return find


def _log_columns(tree) -> list[int]:
    """A tuple, list or dict of the log's column names spelled out (four or more of them:
    a format's sniffing of two names is not a table of the columns)."""
    columns = {"xaccl", "yaccl", "zaccl", "newposition", "time", "pctime", "sent"}
    out = []
    for node in ast.walk(tree):
        elts = node.elts if isinstance(node, (ast.Tuple, ast.List)) else node.keys if isinstance(node, ast.Dict) else []
        strs = {e.value.lower() for e in elts if isinstance(e, ast.Constant) and isinstance(e.value, str)}
        if len(strs & columns) >= 4:
            out.append(node.lineno)
    return out


def _key_tables(tree) -> list[int]:
    """A dict literal of the rig's keys to pulse lengths."""
    return [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Dict)
            and {"a", "s", "d", "f", ";", "l", "k", "j"} <= {k.value for k in n.keys if isinstance(k, ast.Constant)}]


def _raw_rollouts(tree) -> list[int]:
    """A call of a compiled rollout (the Plant's job above the engine, and its batch form's)."""
    names = {"rollout_one", "rollout_batch", "rollout_rows", "advance_batch"}
    return [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "attr", "") in names]


DEVICE_FACTS = {
    "the sample period": (("device/clock.py",), _period_definitions),
    "a pulse as the engine's command (copysign(inf, ms))": (("device/commands.py",), _pulse_sentinels),
    "the I2C glitch value": (("device/wire.py",), _constant(67110626)),
    "micros() at power-on": (("device/clock.py",), _constant(346_570, 0.3465)),
    "micros()' wrap": (("device/clock.py",), _constant(2 ** 32)),
    "the log's columns": (("device/wire.py",), _log_columns),
    "the rig's keys": (("device/commands.py",), _key_tables),
    # the compiled rollouts are called by the Plant (and its batch form, plant.rollouts),
    # by the engine's own front end (simulate, simulate_batch: whole schedules at once) and
    # by the fit's residuals (rollout_rows: experiments of unequal lengths in one batch)
    "rigs stepped by the engine": (("device/plant.py", "sim/rollout.py", "identify/problem.py", "integrate/batch.py"),
                                   _raw_rollouts),
}


def test_each_device_fact_is_defined_once():
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        tree = ast.parse(path.read_text())
        for fact, (homes, finder) in DEVICE_FACTS.items():
            if rel in homes:
                continue
            found += [f"{rel}:{line}: {fact} (its home: {', '.join(homes)})" for line in finder(tree)]
    assert not found, "defined again outside its home:\n" + "\n".join(found)


def test_the_fact_finders_find_a_second_definition():
    tree = ast.parse("SAMPLE_PERIOD = 0.025\ndef f(sample_period=0.025):\n    return n // 25\n"
                     "u = math.copysign(math.inf, ms)\nHEADER = ('xAccl', 'yAccl', 'zAccl', 'newPosition')\nG = 67110626\n"
                     "K = {'a': -200, 's': -150, 'd': -100, 'f': -50, ';': 200, 'l': 150, 'k': 100, 'j': 50}\n"
                     "batch.rollout_one(p, s, u, 1, dt, m, out)\n")
    assert _period_definitions(tree) == [1, 2, 3]
    assert _pulse_sentinels(tree) == [4] and _log_columns(tree) == [5] and _constant(67110626)(tree) == [6]
    assert _key_tables(tree) == [7] and _raw_rollouts(tree) == [8]


# --- a state's components by name outside the engine (issue 22) -----------------------------
#: variables that hold one state (N_STATE,) or an array of states (..., N_STATE)
STATE_VARIABLES = {"s", "s0", "state", "x0"}
STATES_VARIABLES = {"states"}
#: the engine: it defines the layout and may index it as it likes
ENGINE = ("physics/", "integrate/")


def _raw_state_indices(tree) -> list[int]:
    """Lines that index a state variable (``s``, ``s0``, ``state``, ``x0``, ``states``; a bare
    name or any object's attribute) with an integer literal 0-4 as its last index:
    ``s[2]``, ``state[:, 0]``, ``tr.states[:, 3]``, ``x0[..., 2]``.  A lone integer into
    ``states`` is a row (``states[0]``, the first state), not a component."""
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Subscript):
            continue
        value = node.value
        name = value.id if isinstance(value, ast.Name) else value.attr if isinstance(value, ast.Attribute) else None
        tuple_slice = isinstance(node.slice, ast.Tuple) and bool(node.slice.elts)
        last = node.slice.elts[-1] if tuple_slice else node.slice
        if not (isinstance(last, ast.Constant) and type(last.value) is int and 0 <= last.value <= 4):
            continue
        if name in STATE_VARIABLES or (name in STATES_VARIABLES and tuple_slice):
            out.append(node.lineno)
    return out


def test_states_are_indexed_by_name_outside_the_engine():
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith(ENGINE):
            continue
        found += [f"{rel}:{line}" for line in _raw_state_indices(ast.parse(path.read_text()))]
    assert not found, ("a state indexed by a number; use physics.layout's S_X, S_XD, S_TH, S_THD, S_I:\n"
                       + "\n".join(found))


def test_the_state_index_finder_finds_raw_indices():
    tree = ast.parse("th = s[2]\nx = tr.states[:, 0]\nstate[4] = 0.0\ny = x0[..., 3]\nz = self.s0[1]\n"
                     "first = states[0]\nok = s[S_TH] + tr.states[:, S_X].sum() + s[5] + obs[2] + s[k]\n"
                     "rows = states[1:3]\n")
    assert _raw_state_indices(tree) == [1, 2, 3, 4, 5]
