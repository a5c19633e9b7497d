"""Type checkers see the package (issue 28): ``py.typed`` shipped, the lazily loaded names
of ``pendulum_twin`` and ``pendulum_twin.envs`` imported for them under TYPE_CHECKING, and
mypy run on examples/ against the package (``--follow-imports=silent``: the package itself
is read for its types, not reported on)."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"


def test_py_typed_ships_as_package_data():
    assert (SRC / "pendulum_twin" / "py.typed").is_file()
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "py.typed" in data["pendulum_twin"]


def _lazy_and_checked(path: Path) -> tuple[dict[str, str], dict[str, str]]:
    """(the module's _LAZY table, name -> module of its ``if TYPE_CHECKING:`` imports)."""
    tree = ast.parse(path.read_text())
    lazy: dict[str, str] = {}
    checked: dict[str, str] = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "_LAZY" for t in node.targets):
            lazy = ast.literal_eval(node.value)
        if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING":
            for imp in node.body:
                assert isinstance(imp, ast.ImportFrom), ast.dump(imp)
                for alias in imp.names:
                    checked[alias.asname or alias.name] = "." * imp.level + (imp.module or "")
    return lazy, checked


@pytest.mark.parametrize("init", ["pendulum_twin/__init__.py", "pendulum_twin/envs/__init__.py"])
def test_every_lazy_name_is_imported_for_type_checkers(init):
    lazy, checked = _lazy_and_checked(SRC / init)
    assert lazy and lazy == checked


def _mypy(pytestconfig, *targets: str | Path) -> subprocess.CompletedProcess:
    pytest.importorskip("mypy")
    cache = pytestconfig.cache.mkdir("mypy")  # warm after the first run (mypy checks its cache itself)
    env = dict(os.environ, MYPYPATH=str(SRC))  # this source tree, whatever is installed
    return subprocess.run([sys.executable, "-m", "mypy", "--follow-imports=silent", "--ignore-missing-imports",
                           "--check-untyped-defs", "--no-color-output", "--cache-dir", str(cache),
                           *map(str, targets)], capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)


def test_mypy_passes_on_the_examples(pytestconfig):
    res = _mypy(pytestconfig, ROOT / "examples")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "Success: no issues found in 2 source files" in res.stdout


def test_mypy_sees_the_lazy_names_and_their_signatures(pytestconfig, tmp_path):
    """Without the TYPE_CHECKING imports every public name is Any to mypy and a wrong
    argument passes; with them, a wrong type is an error."""
    probe = tmp_path / "probe.py"
    probe.write_text("import pendulum_twin\nimport pendulum_twin.envs\n"
                     "reveal_type(pendulum_twin.preset)\n"
                     "reveal_type(pendulum_twin.envs.VoltageVectorEnv)\n"
                     "tr = pendulum_twin.simulate('rig', duration='5')\n"
                     "reveal_type(tr)\n")
    res = _mypy(pytestconfig, probe)
    out = res.stdout
    assert res.returncode == 1, out + res.stderr
    assert 'probe.py:3: note: Revealed type is "def (name: builtins.str =) -> pendulum_twin.physics.params.Params"' in out \
        or 'probe.py:3: note: Revealed type is "def (name: str =) -> pendulum_twin.physics.params.Params"' in out, out
    assert "pendulum_twin.envs.vector.VoltageVectorEnv" in out
    assert 'probe.py:5: error: Argument "duration" to "simulate" has incompatible type "str"; expected "float"' in out
    assert 'Revealed type is "pendulum_twin.sim.trajectory.Trajectory"' in out
    assert "Any" not in out.split("probe.py:4")[0], out
