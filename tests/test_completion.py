"""Shell completion (issue 28): ``pendulum-twin --print-completion bash|zsh|tcsh`` writes
shtab's script for the whole parser; the bash script is sourced in a real bash and asked
to complete, as the shell asks it on a tab."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT / "src"))


def _script(shell: str) -> str:
    pytest.importorskip("shtab")
    res = subprocess.run([sys.executable, "-m", "pendulum_twin", "--print-completion", shell],
                         capture_output=True, text=True, env=ENV, timeout=120)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    return res.stdout


@pytest.fixture(scope="module")
def bash_script(tmp_path_factory):
    path = tmp_path_factory.mktemp("completion") / "pendulum-twin.bash"
    path.write_text(_script("bash"))
    return path


def _complete(script: Path, cwd: Path, *words: str) -> list[str]:
    """What bash offers for the last of ``words`` (COMPREPLY of the completion function)."""
    bash = shutil.which("bash")
    if bash is None:
        pytest.skip("no bash")
    quoted = " ".join("'" + w.replace("'", "'\\''") + "'" for w in words)
    code = (f"source '{script}'\n"
            f"COMP_WORDS=({quoted}); COMP_CWORD=$((${{#COMP_WORDS[@]}} - 1))\n"
            'COMP_LINE="${COMP_WORDS[*]}"; COMP_POINT=${#COMP_LINE}; COMPREPLY=()\n'
            '_shtab_pendulum_twin; printf "%s\\n" "${COMPREPLY[@]}"\n')
    res = subprocess.run([bash, "--norc", "--noprofile", "-c", code], capture_output=True, text=True,
                         cwd=cwd, timeout=60)
    assert res.returncode == 0, res.stderr
    return sorted(w for w in res.stdout.splitlines() if w)


def test_the_bash_script_is_valid_bash(bash_script):
    bash = shutil.which("bash") or pytest.skip("no bash")
    assert subprocess.run([bash, "-n", str(bash_script)], capture_output=True).returncode == 0


def test_bash_completes_commands_options_choices_and_files(bash_script, tmp_path):
    from pendulum_twin.cli import COMMANDS
    assert _complete(bash_script, tmp_path, "pendulum-twin", "") == sorted(COMMANDS)
    assert "--print-completion" in _complete(bash_script, tmp_path, "pendulum-twin", "--")
    assert _complete(bash_script, tmp_path, "pendulum-twin", "si") == ["simulate"]
    assert _complete(bash_script, tmp_path, "pendulum-twin", "simulate", "--me") == ["--method"]
    assert _complete(bash_script, tmp_path, "pendulum-twin", "simulate", "--method", "") == ["euler", "reference", "rk4"]
    (tmp_path / "runA.csv").write_text("")
    (tmp_path / "runB.csv").write_text("")
    (tmp_path / "other.toml").write_text("")
    assert _complete(bash_script, tmp_path, "pendulum-twin", "simulate", "--out", "ru") == ["runA.csv", "runB.csv"]
    assert _complete(bash_script, tmp_path, "pendulum-twin", "sweep", "oth") == ["other.toml"]


def test_zsh_and_tcsh_scripts_name_every_command():
    from pendulum_twin.cli import COMMANDS
    zsh = _script("zsh")
    assert zsh.startswith("#compdef pendulum-twin")
    tcsh = _script("tcsh")
    assert "complete pendulum-twin" in tcsh
    for name in COMMANDS:
        assert name in zsh and name in tcsh, name
    if shutil.which("zsh"):
        assert subprocess.run(["zsh", "-n"], input=zsh, text=True).returncode == 0


def test_the_parser_is_built_without_shtab():
    code = "import sys, pendulum_twin.cli as c; c.build_parser(); print('shtab' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=120)
    assert res.stdout.strip() == "False", res.stderr


def test_an_unknown_shell_is_refused():
    res = subprocess.run([sys.executable, "-m", "pendulum_twin", "--print-completion", "fish"],
                         capture_output=True, text=True, env=ENV, timeout=120)
    assert res.returncode == 2 and "invalid choice: 'fish'" in res.stderr
