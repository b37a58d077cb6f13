"""MkDocs hook: the command-line reference, generated from the argparse parsers at build time.

A page that contains ``<!-- cli-reference: cei-sumo -->`` (or ``… python -m cei_sumo.bench``)
gets, in its place, one section per command and subcommand: its help line, its usage and a
table of its options with their help texts as ``--help`` prints them (defaults included). So
the reference can never disagree with ``cei-sumo … --help``: it is the same parser.

The hook also turns the Sphinx roles of the package's docstrings (``:class:`~a.b.C```,
``:func:`f``` …), which mkdocstrings renders as text, into plain code.
"""

from __future__ import annotations

import argparse
import html
import re

MARKER = re.compile(r"<!--\s*cli-reference:\s*(.+?)\s*-->")
ROLE = re.compile(r":(?:mod|class|func|meth|attr|data|exc|obj):<code>(~?)([^<]+)</code>")
WIDTH = 100


def _parsers():
    from cei_sumo.analysis.bench import build_parser as bench_parser
    from cei_sumo.cli import build_parser as cli_parser

    return {"cei-sumo": cli_parser, "python -m cei_sumo.bench": bench_parser}


def _children(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {choice.dest: choice.help for choice in action._choices_actions}
            for name, child in action.choices.items():
                yield name, helps.get(name), child


def _cell(text: str) -> str:
    text = html.escape(" ".join(text.split()), quote=False)
    return re.sub(r"([*_|\[\]])", r"\\\1", text)


def _option_name(action: argparse.Action) -> str:
    names = ", ".join(action.option_strings) if action.option_strings else action.dest
    if action.nargs == 0:
        return f"`{names}`"
    metavar = action.metavar or (action.dest.upper() if action.option_strings else "")
    if action.choices is not None and action.metavar is None:
        metavar = "{" + ",".join(map(str, action.choices)) + "}"
    return f"`{names} {metavar}`" if action.option_strings else f"`{names}`"


def _section(command: str, summary: str | None, parser: argparse.ArgumentParser, level: int) -> list[str]:
    formatter = parser._get_formatter()
    lines = [f"{'#' * level} `{command}`", ""]
    if summary:
        lines += [summary[0].upper() + summary[1:] + ".", ""]
    if parser.description and level == 2:
        lines += [parser.description, ""]
    usage = parser.format_usage().strip()
    lines += ["```text", usage, "```", ""]
    rows = []
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        text = formatter._expand_help(action) if action.help else ""
        rows.append(f"| {_option_name(action)} | {_cell(text)} |")
    if rows:
        lines += ["| option | what it does |", "| --- | --- |", *rows, ""]
    subcommands = list(_children(parser))
    if subcommands and rows == []:
        lines += ["Subcommands: " + ", ".join(f"`{name}`" for name, _, _ in subcommands) + ".", ""]
    for name, help_text, child in subcommands:
        lines += _section(f"{command} {name}", help_text, child, min(level + 1, 6))
    return lines


def reference(program: str) -> str:
    """The Markdown reference of ``program`` (``cei-sumo`` or ``python -m cei_sumo.bench``)."""
    import os

    parsers = _parsers()
    if program not in parsers:
        raise ValueError(f"cli-reference: unknown program {program!r} (expected one of {', '.join(parsers)})")
    os.environ.setdefault("COLUMNS", str(WIDTH))
    return "\n".join(_section(program, None, parsers[program](), 2))


def on_page_markdown(markdown: str, page, config, files) -> str:
    return MARKER.sub(lambda m: reference(m.group(1)), markdown)


def on_page_content(html_text: str, page, config, files) -> str:
    def plain(m: re.Match) -> str:
        name = m.group(2)
        return f"<code>{name.rsplit('.', 1)[-1] if m.group(1) else name}</code>"

    return ROLE.sub(plain, html_text)
