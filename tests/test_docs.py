"""The API reference builds from the docstrings with warnings as errors, so a renamed or
removed function breaks the build instead of the page."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _build(config: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
                           str(config), "--site-dir", str(site)], capture_output=True, text=True,
                          timeout=300, cwd=config.parent)


@pytest.fixture(scope="module")
def mkdocs():
    return pytest.importorskip("mkdocs")


def test_docs_build_with_warnings_as_errors(mkdocs, tmp_path):
    built = _build(ROOT / "mkdocs.yml", tmp_path / "site")
    assert built.returncode == 0, built.stderr[-3000:]
    page = (tmp_path / "site" / "api" / "fitting" / "index.html").read_text()
    assert "max_steps" in page and "Fit one model" in page  # FitConfig's fields, fit's doc


def test_a_reference_to_a_missing_function_breaks_the_build(mkdocs, tmp_path):
    copy = tmp_path / "project"
    shutil.copytree(ROOT / "docs", copy / "docs")
    shutil.copy(ROOT / "mkdocs.yml", copy / "mkdocs.yml")
    page = copy / "docs" / "api" / "fitting.md"
    page.write_text(page.read_text() + "\n::: mixioc.no_such_function\n")
    built = _build(copy / "mkdocs.yml", tmp_path / "site")
    assert built.returncode != 0
    assert "no_such_function" in built.stderr
