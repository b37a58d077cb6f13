"""``--help`` of every command as a terminal shows it (``cei-sumo …`` and ``python -m
cei_sumo.bench …``): no reST double backticks, every option described, every default shown."""

from __future__ import annotations

import argparse

import pytest

from cei_sumo.analysis.bench import build_parser as bench_parser
from cei_sumo.cli import build_parser as cli_parser


def _parsers(parser: argparse.ArgumentParser, name: str):
    """``(command name, parser)`` for ``parser`` and every subparser below it."""
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, child in action.choices.items():
                yield from _parsers(child, f"{name} {sub_name}")


PARSERS = dict(_parsers(cli_parser(), "cei-sumo")) | dict(_parsers(bench_parser(), "python -m cei_sumo.bench"))


def _options(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        yield action


def _shown(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    """The lines ``--help`` prints for one option (its formatter's rendering)."""
    return parser._get_formatter()._format_action(action)


def test_every_command_is_walked():
    assert {"cei-sumo run", "cei-sumo batch", "cei-sumo traffic", "cei-sumo report", "cei-sumo net build",
            "cei-sumo replay", "cei-sumo animate", "python -m cei_sumo.bench planner",
            "python -m cei_sumo.bench optimality"} <= set(PARSERS)


@pytest.mark.parametrize("command", sorted(PARSERS))
def test_help_has_no_rest_markup(command):
    text = PARSERS[command].format_help()
    assert "``" not in text, f"{command} --help shows reST backticks:\n{text}"
    assert ":mod:" not in text and ":func:" not in text, text


@pytest.mark.parametrize("command", sorted(PARSERS))
def test_every_option_is_described(command):
    parser = PARSERS[command]
    missing = [action.option_strings[-1] if action.option_strings else action.dest
               for action in _options(parser) if not action.help or action.help is argparse.SUPPRESS]
    assert not missing, f"{command}: options without help: {missing}"


@pytest.mark.parametrize("command", sorted(PARSERS))
def test_every_default_is_shown(command):
    """An option that takes a value and has a default (not None, not suppressed) says it;
    flags (``--gui``: off unless given) need not."""
    parser = PARSERS[command]
    silent = []
    for action in _options(parser):
        if action.default is None or action.default is argparse.SUPPRESS or action.nargs == 0:
            continue
        if "default" not in _shown(parser, action).lower():
            silent.append(action.option_strings[-1] if action.option_strings else action.dest)
    assert not silent, f"{command}: options whose default --help does not show: {silent}"


def _option_help(command: str, option: str) -> str:
    parser = PARSERS[command]
    action = next(a for a in parser._actions if option in a.option_strings)
    return " ".join(_shown(parser, action).split())


def test_the_defaults_issue_37_named_are_shown():
    for option, default in (("--rho-merge", "0.625"), ("--rho-through", "0.65"), ("--max-time", "60")):
        assert f"default {default}" in _option_help("cei-sumo run", option)
    engine = _option_help("cei-sumo batch", "--engine")
    assert "processes" in engine and "dask" in engine and "default" in engine, engine


def test_the_formatter_appends_a_default_the_help_does_not_name():
    from cei_sumo.helptext import use_help_formatter

    parser = use_help_formatter(argparse.ArgumentParser(prog="x"))
    parser.add_argument("--speed", type=float, default=27.8, help="desired speed, m/s")
    parser.add_argument("--flag", action="store_true", help="a flag")
    text = " ".join(parser.format_help().split())
    assert "desired speed, m/s (default: 27.8)" in text
    assert "a flag (default" not in text
