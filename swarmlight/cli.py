"""The `swarmlight` command: every module in swarmlight/commands/ adds its own subcommands."""
from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import os
import pkgutil
import sys

# before numpy loads (swarmlight.bus imports it): one BLAS thread a process. Our matrices are small, and OpenBLAS's
# own threads only spin on the other cores (a detect of 400 tags beside them: 50 % of the second core)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from . import commands
from .bus import BusError
from .helptext import Parser


def version() -> str:
    """The installed package's version (pyproject.toml's, as pip installed it)."""
    try:
        return importlib.metadata.version("swarmlight")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed: `make setup` installs it)"


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="swarmlight", description="Base station for optically controlled robot swarms.")
    p.add_argument("--version", action="version", version=f"swarmlight {version()}",
                   help="print the installed version and exit")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for mod in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        importlib.import_module(f"{commands.__name__}.{mod.name}").register(sub)
    describe(sub)
    return p


def describe(sub: argparse._SubParsersAction) -> None:
    """A subcommand registered with a help line and no description gets the help line as its description, so
    its own --help says what it does; subcommands of subcommands (packet encode, keys make) alike."""
    helps = {a.dest: a.help for a in sub._choices_actions}
    for name, parser in sub.choices.items():
        if not parser.description and helps.get(name):
            parser.description = helps[name][0].upper() + helps[name][1:] + "."
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                describe(action)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:          # `swarmlight inspect x.mcap | head`: the reader left, so do we, quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (FileNotFoundError, ValueError, BusError) as e:     # bad input, a bus that cannot open: said, exit 2
        if os.environ.get("SWARM_DEBUG"):
            raise
        print(f"swarmlight {args.command}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
