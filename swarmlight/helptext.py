"""What every `--help` of the command line shares: each option's default shown after its help, and argument
types whose error says what to give instead (argparse prints it on one line with the usage, exit 2)."""
from __future__ import annotations

import argparse


class HelpFormatter(argparse.HelpFormatter):
    """Appends "(default: X)" to an option's help when it has a default worth saying (not None, not a flag's
    False/True, not an empty list) and its help does not say its default already."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if text is argparse.SUPPRESS or not action.option_strings or "default" in text.lower():
            return text
        d = action.default
        if d is None or d is argparse.SUPPRESS or isinstance(d, bool) or d == [] or d == "":
            return text
        return f"{text} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An ArgumentParser with HelpFormatter; its subcommands' parsers are Parsers too (argparse makes them of the
    parser's own class), so every `swarmlight ... --help` shows the defaults alike."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)


def count(what: str, least: int = 1):
    """An argparse type: an integer of at least LEAST, else an error naming WHAT (e.g. `--robots -3: a number of
    robots is 1 or more`), before anything starts."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of {what}") from None
        if n < least:
            raise argparse.ArgumentTypeError(f"{n} {what}: give {least} or more")
        return n
    parse.__name__ = what          # argparse names the type in its message when the value does not parse
    return parse
