"""The documentation site builds with warnings as errors (mkdocs --strict): every page in the
nav exists, every relative link and anchor resolves, every ``:::`` API entry imports."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_site_builds_strict(tmp_path):
    if shutil.which("mkdocs") is None and not _importable("mkdocs"):
        if os.environ.get("CI") == "true":
            pytest.fail("mkdocs is not installed: the test extra must bring mkdocs-material and mkdocstrings")
        pytest.skip("mkdocs not installed (pip install -e '.[test]')")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1", PYTHONPATH=str(ROOT / "src"))
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")],
                       cwd=ROOT, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    api = (tmp_path / "site" / "api" / "index.html").read_text(encoding="utf-8")
    # the docstrings really were rendered, not just the page's headings
    assert "spectral density of the angle process noise" in api


def test_every_docs_page_is_in_the_nav():
    import re

    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    listed = set(re.findall(r":\s*([\w./-]+\.md)\s*$", nav, flags=re.M))
    pages = {p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md")}
    assert pages - listed == set(), f"docs pages missing from mkdocs.yml's nav: {sorted(pages - listed)}"


def _importable(name):
    import importlib.util

    return importlib.util.find_spec(name) is not None
