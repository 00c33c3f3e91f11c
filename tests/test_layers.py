"""The layer rule (docs/architecture.md, "Layers"; import-linter's contracts in pyproject.toml) holds and would catch
a break: `lint-imports` passes on the tree and fails on a copy of it with one wrong-way import planted, naming the
contract it breaks; every module of swarmlight/ is in a layer; and there is no import circle, between packages or
inside one (tools/import_cycles.py: import-linter's contracts do not see a circle within one layer or one service),
while a circle planted in a copy is found."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")
CONTRACTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]


def lint(tree: Path) -> subprocess.CompletedProcess:
    """lint-imports over the packages in `tree` (its own copy first on the path), as `make test` runs it."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run([str(LINT), "--no-cache"], cwd=tree, env=env, capture_output=True, text=True, timeout=300)


def copy_tree(tmp_path: Path) -> Path:
    """The packages and pyproject.toml, copied: a tree to plant an import in."""
    tree = tmp_path / "tree"
    for name in ("swarmlight", "services"):
        shutil.copytree(ROOT / name, tree / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tree / "pyproject.toml")
    return tree


def verdicts(out: str) -> dict[str, str]:
    """contract name -> KEPT or BROKEN, from lint-imports' report."""
    got = {}
    for c in CONTRACTS:
        for line in out.splitlines():
            if line.startswith(c["name"]) and line.rstrip().endswith(("KEPT", "BROKEN")):
                got[c["name"]] = line.rsplit(None, 1)[-1]
    return got


def test_the_tree_keeps_every_contract():
    r = lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert verdicts(r.stdout) == {c["name"]: "KEPT" for c in CONTRACTS}, r.stdout


@pytest.mark.parametrize(("module", "line", "broken"), [
    # the foundation importing a command (replaycheck once did, for the diff's helpers)
    ("swarmlight/recording.py", "from swarmlight.commands import recordings", {"layers"}),
    # the foundation importing a service, lazily inside a function (the frame codec was capture's): every service
    # that imports the calibration then reaches capture through it
    ("swarmlight/calibration.py", "def _f():\n    from services.capture import core", {"layers", "services"}),
    # one service importing another's code (detect and the arena took capture's frame codec)
    ("services/detect/core.py", "from services.capture import core", {"services"}),
    # a core config taken from a shell (inprocess took four)
    ("swarmlight/inprocess.py", "from services.detect.__main__ import run", {"shells"}),
])
def test_a_wrong_way_import_breaks_its_contract(tmp_path, module, line, broken):
    tree = copy_tree(tmp_path)
    f = tree / module
    f.write_text(f.read_text() + "\n" + line + "\n")
    r = lint(tree)
    assert r.returncode == 1, r.stdout + r.stderr
    names = {c["id"]: c["name"] for c in CONTRACTS}
    want = {n: "BROKEN" if i in broken else "KEPT" for i, n in names.items()}
    assert verdicts(r.stdout) == want, r.stdout


def test_every_module_of_swarmlight_is_in_a_layer():
    """A new module of swarmlight/ must be given a layer, else the contracts would not check it."""
    layers = next(c for c in CONTRACTS if c["id"] == "layers")["layers"]
    named = {m.strip() for layer in layers for m in layer.replace("|", ":").split(":")}
    children = {f"swarmlight.{p.stem}" for p in (ROOT / "swarmlight").glob("*.py") if p.stem != "__init__"}
    children |= {f"swarmlight.{p.parent.name}" for p in (ROOT / "swarmlight").glob("*/__init__.py")}
    assert children - named == set(), "modules in no layer"
    assert named - children - {"services"} == set(), "layers naming no module"


def test_no_import_circle():
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "import_cycles.py")], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert int(r.stdout.split()[-5]) > 100, r.stdout        # "N modules, 0 import circles": the tree was read


def test_an_import_circle_is_found(tmp_path):
    """Inside one layer, where no contract looks: the bus imports messages, and messages (lazily) the bus."""
    tree = copy_tree(tmp_path)
    f = tree / "swarmlight" / "messages.py"
    f.write_text(f.read_text() + "\n\ndef _f():\n    from . import bus\n")
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "import_cycles.py"), str(tree)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "import circle: swarmlight.bus <-> swarmlight.messages" in r.stdout, r.stdout
