"""The documentation site builds (issue 28): mkdocs with mkdocstrings, ``--strict`` (a
warning fails: a docstring griffe cannot parse, a page missing from the nav, a broken
link or anchor), and the API page documents every public name of ``pendulum_twin``."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    out = tmp_path_factory.mktemp("site")
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"),
                          "-d", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=300)
    return res, out


def test_the_site_builds_with_warnings_as_errors(site):
    res, out = site
    assert res.returncode == 0, res.stdout + res.stderr
    assert "WARNING" not in res.stderr, res.stderr
    assert (out / "index.html").is_file() and (out / "api" / "index.html").is_file()


def test_every_doc_is_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in sorted((ROOT / "docs").glob("*.md")):
        assert f": {page.name}\n" in nav, page.name


def test_the_api_page_documents_every_public_name(site):
    res, out = site
    assert res.returncode == 0, res.stderr
    html = (out / "api" / "index.html").read_text()
    tree = ast.parse((ROOT / "src" / "pendulum_twin" / "__init__.py").read_text())
    lazy = next(ast.literal_eval(n.value) for n in tree.body
                if isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "_LAZY" for t in n.targets))
    for name, module in lazy.items():
        anchor = f'id="pendulum_twin{module}.{name}"'
        assert anchor in html, (name, anchor)
    for name in ("nonlinear_system", "to_statespace"):
        assert f'id="pendulum_twin.control.statespace.{name}"' in html
    # numpy-style sections are parsed into tables, not left as text
    assert html.count('<span class="doc-section-title">Parameters:</span>') >= 4
    assert "<code>friction</code>" in html and "<code>engine_dt</code>" in html
