"""The notebooks in notebooks/ run from top to bottom (executed with nbclient, as CI does).

Each notebook is executed in a fresh ``python3`` kernel on THIS interpreter: the kernel
spec is written into a temporary JUPYTER_PATH from ``ipykernel.kernelspec`` (argv
``sys.executable -m ipykernel_launcher``), so a user's or the system's own ``python3``
spec cannot send the notebooks to another Python; a cell the test prepends (not stored in
the notebook) checks the kernel's ``sys.executable``.  ``MPLBACKEND=Agg`` for the kernels.
Any error in a cell fails the test (``CellExecutionError``), and so does a cell that runs
longer than ``CELL_TIMEOUT``.  The notebooks are stored without outputs (checked too).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
from nbclient.exceptions import CellExecutionError, CellTimeoutError  # noqa: E402

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
#: seconds any one cell may take (the notebooks run in well under a minute warm; the
#: margin is for a loaded 2-core machine and a cold numba cache)
CELL_TIMEOUT = 180
#: notebooks that need an optional package CI does not install (04 runs its SB3 cell only
#: where Stable-Baselines3 is installed, and trains without it)
NEEDS: dict[str, str] = {}


@pytest.fixture
def kernel_env(tmp_path, monkeypatch):
    """A ``python3`` kernel spec for this interpreter, first on JUPYTER_PATH; Agg backend."""
    from ipykernel.kernelspec import write_kernel_spec

    write_kernel_spec(tmp_path / "kernels" / "python3")
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("PYDEVD_DISABLE_FILE_VALIDATION", "1")  # the debugger's frozen-modules note
    return tmp_path


def execute(nb, cwd: Path, timeout: int = CELL_TIMEOUT):
    """Run ``nb`` (a NotebookNode) in a fresh python3 kernel on this interpreter, in ``cwd``."""
    check = nbformat.v4.new_code_cell(
        "import sys, os\n"
        f"assert os.path.realpath(sys.executable) == {os.path.realpath(sys.executable)!r}, sys.executable\n"
        "assert os.environ.get('MPLBACKEND') == 'Agg'")
    nb.cells.insert(0, check)
    client = nbclient.NotebookClient(nb, kernel_name="python3", timeout=timeout,
                                     resources={"metadata": {"path": str(cwd)}})
    client.execute()
    return nb


def _params():
    names = sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))
    return [pytest.param(n, marks=pytest.mark.slow, id=n.removesuffix(".ipynb")) for n in names]


def test_the_notebooks_are_there_and_stored_without_outputs():
    names = sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))
    assert names == ["01_simulate_to_pandas.ipynb", "02_calibrate_on_recordings.ipynb",
                     "03_lqr_with_python_control.ipynb", "04_train_sb3.ipynb"]
    for name in names:
        nb = nbformat.read(NOTEBOOKS / name, as_version=4)
        nbformat.validate(nb)
        assert nb.metadata.kernelspec.name == "python3", name
        for i, cell in enumerate(nb.cells):
            if cell.cell_type == "code":
                assert not cell.outputs and cell.execution_count is None, f"{name}: cell {i} has outputs"


@pytest.mark.parametrize("name", _params())
def test_notebook_runs(name, kernel_env):
    if name in NEEDS:
        pytest.importorskip(NEEDS[name])
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    t0 = time.perf_counter()
    execute(nb, NOTEBOOKS)
    seconds = time.perf_counter() - t0
    print(f"{name}: {seconds:.1f} s")
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors


def test_an_error_in_a_cell_fails_the_run(kernel_env, tmp_path):
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("x = 1"),
                                         nbformat.v4.new_code_cell("raise ValueError('broken cell')"),
                                         nbformat.v4.new_code_cell("y = 2")])
    with pytest.raises(CellExecutionError, match="broken cell"):
        execute(nb, tmp_path)


def test_a_cell_over_the_timeout_fails_the_run(kernel_env, tmp_path):
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("import time; time.sleep(30)")])
    with pytest.raises(CellTimeoutError):
        execute(nb, tmp_path, timeout=2)
