"""``--help`` as a terminal shows it, for ``cei-sumo`` (:mod:`cei_sumo.cli`) and ``python -m
cei_sumo.bench`` (:mod:`cei_sumo.analysis.bench`): no reST markup, every default shown. Beside
the layers (like :mod:`cei_sumo.params`): it imports none of them."""

from __future__ import annotations

import argparse


class HelpFormatter(argparse.HelpFormatter):
    """``--help`` as a terminal shows it: an option whose help does not name its default gets
    ``(default: X)`` appended (options that take a value and have a default other than None)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("default" in text.lower() or default is None or default is argparse.SUPPRESS
                or action.nargs == 0 or isinstance(default, bool)):
            return text
        return f"{text} (default: %(default)s)"


def plain(text: str) -> str:
    """A docstring line as terminal text: without reST's double backticks."""
    return text.replace("``", "")


def use_help_formatter(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Give ``parser`` and every subparser below it :class:`HelpFormatter` (also subparsers
    added without naming it)."""
    parser.formatter_class = HelpFormatter
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                use_help_formatter(child)
    return parser
