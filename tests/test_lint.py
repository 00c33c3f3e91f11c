"""Lint: ruff ([tool.ruff] in pyproject.toml: syntax, pyflakes, pycodestyle at 120 columns) is clean over the whole
tree, and every tracked Python file compiles, so a file that does not parse fails the suite as well as `make test`'s
lint step."""
from __future__ import annotations

import py_compile
import subprocess
import sys

from conftest import ROOT


def ruff(*args: str, cwd=ROOT) -> subprocess.CompletedProcess:
    # the ruff of this interpreter's environment (a dev dependency), the one `make test` runs
    return subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_ruff_is_clean_over_the_tree():
    r = ruff(".")
    assert r.returncode == 0, r.stdout + r.stderr


def test_the_config_catches_what_it_is_meant_to(tmp_path):
    """The project's config on a planted file: a line of 121 characters, an unused import and a `try` without
    `except` are each found (a config that selected nothing would pass the tree as well)."""
    (tmp_path / "long.py").write_text(f"x = {'1' * 117}\n")
    (tmp_path / "unused.py").write_text("import os\n")
    (tmp_path / "broken.py").write_text("try:\n    pass\nx = 1\n")
    r = ruff("--config", str(ROOT / "pyproject.toml"), "--output-format", "concise", ".", cwd=tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "long.py:1:121: E501" in r.stdout and "unused.py:1:8: F401" in r.stdout, r.stdout
    assert "broken.py:3:1: invalid-syntax: Expected `except` or `finally` after `try` block" in r.stdout, r.stdout


def test_every_tracked_python_file_compiles(tmp_path):
    files = subprocess.run(["git", "ls-files", "-z", "*.py"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split("\0")
    files = [f for f in files if f]
    assert len(files) > 100 and "tools/view_screenshot.py" in files
    for f in files:
        py_compile.compile(str(ROOT / f), cfile=str(tmp_path / "out.pyc"), doraise=True)
