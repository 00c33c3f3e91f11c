"""The authors' data is found relative to the repository (`../shared/data/...`, tests/conftest.py SHARED_DATA),
never by an absolute path: a machine laid out differently runs the same tests."""
from __future__ import annotations

import re
import subprocess

from conftest import ROOT, SHARED_DATA

# a quoted path that starts at the root (a slash) and reaches the shared data
ABSOLUTE = re.compile(r"""["'`]/[^"'`\s]*shared/data""")


def test_no_file_names_the_authors_data_by_an_absolute_path():
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    here = str(ROOT.parent.resolve() / "shared")       # this machine's absolute location of it, however spelt
    found = []
    for name in files:
        if not name.endswith((".py", ".toml", ".yaml", ".yml", ".sh", ".json5", ".cfg", ".ini", "Makefile")):
            continue
        text = (ROOT / name).read_text(errors="replace")
        for n, line in enumerate(text.splitlines(), 1):
            if ABSOLUTE.search(line) or here in line:
                found.append(f"{name}:{n}: {line.strip()}")
    assert not found, "absolute paths to the authors' data:\n" + "\n".join(found)
    assert (SHARED_DATA / "srcImg.jpg").is_file()      # and the relative one reaches it
