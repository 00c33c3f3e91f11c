"""Configuration: one TOML file of defaults (config/swarmlight.toml), overridden by --config FILE and by
`--set section.key=value` on the command line. The result is a plain dict, recorded as it is."""
from __future__ import annotations

import copy
import os
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_FILE = ROOT / "config" / "swarmlight.toml"


class ConfigError(ValueError):
    pass


def _read(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {path} is not valid TOML: {e}") from None


def merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


def parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word is a string


def apply_set(cfg: dict, assignment: str) -> dict:
    if "=" not in assignment:
        raise ConfigError(f"--set {assignment!r}: expected section.key=value")
    key, _, value = assignment.partition("=")
    parts = key.strip().split(".")
    node = cfg
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {key}: {p} is not a section")
    node[parts[-1]] = parse_value(value.strip())
    return cfg


def load(path: str | None = None, sets: list[str] | None = None) -> dict:
    cfg = _read(DEFAULT_FILE)
    if path:
        cfg = merge(cfg, _read(Path(path)))
    for s in sets or []:
        apply_set(cfg, s)
    return cfg


def resolve_path(p: str) -> str:
    """A path in the config is relative to the repository root unless absolute."""
    return p if not p or os.path.isabs(p) else str(ROOT / p)


def add_config_args(parser) -> None:
    parser.add_argument("--config", metavar="FILE.toml", help="a config file over the defaults")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one config value (repeatable), e.g. --set arena.robots=16")


def core_sections(cfg: dict, names) -> dict:
    """The sections a core needs, without the projector calibration's file path: the shell has read the file
    into the config already, and a path (a temp folder, another machine's) is no part of what the core does."""
    out = {k: cfg.get(k, {}) for k in names}
    if "projector" in out:
        out["projector"] = {k: v for k, v in out["projector"].items() if k != "calibration"}
    return out
