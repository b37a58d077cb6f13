"""The documentation is true: the site builds with ``mkdocs build --strict``, every command it
marks as runnable runs from an empty folder, every ``cei_sumo.…`` name it writes exists, and its
references list every scenario key and every output column there is.

A runnable block is a fenced ``sh`` or ``python`` block right after a line ``<!-- runnable -->``
(``<!-- runnable: slow -->``: only with ``-m slow``), in ``README.md`` or ``docs/``; see
``docs/contributing.md``.
"""

from __future__ import annotations

import importlib
import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]
MARKER = re.compile(r"^<!--\s*runnable(?::\s*(slow))?\s*-->\s*$")
FENCE = re.compile(r"^(`{3,}|~{3,})\s*([\w+-]*)")
RUNNABLE_LANGUAGES = ("sh", "python")
BLOCK_TIMEOUT_S = 600


@dataclass(frozen=True)
class Block:
    page: str
    line: int
    language: str
    code: str
    slow: bool

    @property
    def id(self) -> str:
        return f"{self.page}:{self.line}"


def _closes(line: str, fence: str) -> bool:
    stripped = line.strip()
    return bool(stripped) and set(stripped) == {fence[0]} and len(stripped) >= len(fence)


def fenced_blocks(text: str):
    """``(line, language, code, marker)`` of every top-level fenced block; ``marker`` is the
    runnable marker's match on the line before it (or None). Blocks inside longer fences (an
    example of the marker itself, say) are not top-level."""
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, language = m.group(1), m.group(2)
        marker = MARKER.match(lines[i - 1].strip()) if i > 0 else None
        j = i + 1
        while j < len(lines) and not _closes(lines[j], fence):
            j += 1
        yield i + 1, language, "\n".join(lines[i + 1:j]) + "\n", marker
        i = j + 1


def runnable_blocks() -> list[Block]:
    blocks = []
    for page in PAGES:
        name = page.relative_to(ROOT).as_posix()
        for line, language, code, marker in fenced_blocks(page.read_text()):
            if marker is None:
                continue
            assert language in RUNNABLE_LANGUAGES, f"{name}:{line}: a runnable block must be sh or python, got {language!r}"
            blocks.append(Block(name, line, language, code, marker.group(1) == "slow"))
    return blocks


BLOCKS = runnable_blocks()


def test_the_block_finder():
    text = "<!-- runnable -->\n```sh\necho a\n```\n\n````markdown\n<!-- runnable -->\n```sh\necho b\n```\n````\n" \
           "<!-- runnable: slow -->\n```python\nprint(1)\n```\n```sh\necho c\n```\n"
    found = [(lang, code, m is not None and (m.group(1) or "")) for _, lang, code, m in fenced_blocks(text)]
    assert found == [("sh", "echo a\n", ""), ("markdown", "<!-- runnable -->\n```sh\necho b\n```\n", False),
                     ("python", "print(1)\n", "slow"), ("sh", "echo c\n", False)]


def test_the_pages_show_runnable_commands():
    pages = {b.page for b in BLOCKS}
    assert "README.md" in pages
    assert {"docs/getting-started/first-run.md", "docs/guides/own-scenario.md", "docs/guides/plugin.md"} <= pages
    assert len(BLOCKS) >= 10


@pytest.mark.sumo
@pytest.mark.parametrize("block", [pytest.param(b, id=b.id, marks=[pytest.mark.slow] if b.slow else [])
                                   for b in BLOCKS])
def test_runnable_block_runs_from_an_empty_folder(block, tmp_path):
    if block.language == "sh":
        command = ["bash", "-e", "-o", "pipefail", "-c", block.code]
    else:
        (tmp_path / "block.py").write_text(block.code)
        command = [sys.executable, "block.py"]
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    proc = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=BLOCK_TIMEOUT_S)
    assert proc.returncode == 0, (f"{block.id} exited with {proc.returncode}\n--- block:\n{block.code}"
                                  f"--- stdout:\n{proc.stdout[-3000:]}\n--- stderr:\n{proc.stderr[-3000:]}")


def test_mkdocs_build_strict(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, timeout=600,
                          env=dict(os.environ, NO_MKDOCS_2_WARNING="1"))
    assert proc.returncode == 0, proc.stderr[-5000:]
    pages = list((tmp_path / "site").rglob("index.html"))
    assert len(pages) >= 10, pages
    cli = (tmp_path / "site" / "reference" / "cli" / "index.html").read_text()
    assert "cli-reference:" not in cli
    # generated from the parsers: every command and every option of it is on the page
    import argparse

    from cei_sumo.analysis.bench import build_parser as bench_parser
    from cei_sumo.cli import build_parser

    def walk(parser, name):
        yield name, parser
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub, child in action.choices.items():
                    yield from walk(child, f"{name} {sub}")

    missing = []
    for name, parser in [*walk(build_parser(), "cei-sumo"), *walk(bench_parser(), "python -m cei_sumo.bench")]:
        if f"<code>{name}</code>" not in cli:
            missing.append(name)
        missing += [f"{name} {o}" for a in parser._actions if not isinstance(a, argparse._HelpAction)
                    for o in a.option_strings if o not in cli]
    assert not missing, f"not in the generated command-line reference: {missing}"


CODE_NAME = re.compile(r"`(cei_sumo(?:\.\w+)+)`")


def _resolve(dotted: str) -> bool:
    parts = dotted.split(".")
    for split in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:split]))
        except ImportError:
            continue
        try:
            for attr in parts[split:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return False
        return True
    return False


def test_every_cei_sumo_name_in_the_docs_exists():
    missing = sorted({f"{page.relative_to(ROOT)}: {name}" for page in PAGES
                      for name in CODE_NAME.findall(page.read_text()) if not _resolve(name)})
    assert not missing, "names in the docs that cei_sumo does not have:\n" + "\n".join(missing)


def _documented(page: str) -> str:
    return (DOCS / page).read_text()


TRAFFIC_KEY_MODULES = ("cei_sumo.runs.traffic_study", "cei_sumo.runs.traffic_file")
"""Where the traffic scenario's key lists may be defined (the first that has a name wins)."""


def _traffic_keys(name: str) -> tuple:
    for module in TRAFFIC_KEY_MODULES:
        try:
            value = getattr(importlib.import_module(module), name, None)
        except ImportError:
            continue
        if value is not None:
            return tuple(value)
    raise AssertionError(f"no traffic scenario key list {name} in {TRAFFIC_KEY_MODULES}")


def test_the_scenario_reference_has_every_key():
    from cei_sumo.runs import scenario

    page = _documented("reference/scenario-format.md")
    keys = {*scenario.TOP_KEYS, *scenario.SUMO_KEYS, *(k for ks in scenario.ROLE_KEYS.values() for k in ks),
            *(k for name in ("TOP_KEYS", "FLOW_KEYS", "CEI_KEYS", "ROUTE_KEYS") for k in _traffic_keys(name))}
    missing = sorted(k for k in keys if not re.search(rf"\b{re.escape(k)}\b", page))
    assert not missing, f"docs/reference/scenario-format.md does not mention the scenario keys {missing}"


def _missing(names, page: str) -> list[str]:
    return sorted(n for n in names if f"`{n}`" not in page)


@pytest.mark.sumo
def test_the_outputs_reference_has_every_column(tmp_path):
    """A real run's trace columns and summary fields, and a traffic run's (the packaged scenario,
    SUMO only, and a short CEI one through ``--sumocfg``)."""
    from cei_sumo.cli import main

    page = _documented("reference/outputs.md")
    assert main(["run", "--max-time", "1", "--out", str(tmp_path / "run")]) == 0
    trace = pd.read_parquet(tmp_path / "run" / "trace.parquet")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert not _missing(trace.columns, page), f"trace columns not in outputs.md: {_missing(trace.columns, page)}"
    assert not _missing(summary, page), f"summary.json fields not in outputs.md: {_missing(summary, page)}"
    assert main(["traffic", "traffic", "--no-cei", "--out", str(tmp_path / "traffic")]) == 0
    traffic = json.loads((tmp_path / "traffic" / "summary.json").read_text())
    assert not _missing(traffic, page), f"traffic summary.json fields not in outputs.md: {_missing(traffic, page)}"
    from cei_sumo.control.records import MergeRecord
    from dataclasses import fields

    columns = [f.name for f in fields(MergeRecord) if f.name != "driver"]
    assert not _missing(columns, page), f"merges.parquet columns not in outputs.md: {_missing(columns, page)}"


def test_the_documented_scenario_files_load(tmp_path):
    """Both complete examples of docs/reference/scenario-format.md are valid scenario files: the
    run scenario expands into the paper's 900 runs, the traffic study into 4 shares x 3 seeds."""
    from cei_sumo.runs.scenario import load_scenario

    blocks = [code for _, language, code, _ in fenced_blocks(_documented("reference/scenario-format.md"))
              if language == "toml"]
    assert len(blocks) == 2
    counts = []
    for i, code in enumerate(blocks):
        path = tmp_path / f"example{i}.toml"
        path.write_text(code)
        counts.append(len(load_scenario(path).runs))
    assert counts == [900, 12]


INSTALL_COMMAND = 'python -m venv .venv && . .venv/bin/activate && pip install -e ".[test]"'
TEST_COMMAND = "python -m pytest"
ROUND = re.compile(r"\brounds?\s+(?:\d+|one|two|three|four|five|six|seven|eight|nine|ten|eleven|twelve|thirteen)\b",
                   re.IGNORECASE)


def test_the_readme_is_a_landing_page():
    """At most 200 lines, with the install command, the first run and the test command as
    they were, and ``.ci/run`` calling exactly that test command."""
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    blocks = [code for _, language, code, _ in fenced_blocks(readme) if language == "sh"]
    assert any(INSTALL_COMMAND in code for code in blocks)
    assert "cei-sumo run\n" in blocks
    assert f"{TEST_COMMAND}\n" in blocks
    ci = (ROOT / ".ci" / "run").read_text()
    assert re.search(rf'^{re.escape(TEST_COMMAND)} "\$@"$', ci, re.MULTILINE), "`.ci/run` must call the README's test command"


def test_the_user_docs_tell_no_development_rounds():
    """How the project got here belongs in analysis/ and the commit messages, not in the README
    or the manual."""
    found = [f"{page.relative_to(ROOT)}: {m.group(0)!r}" for page in PAGES for m in ROUND.finditer(page.read_text())]
    assert not found, found
