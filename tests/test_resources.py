"""Packaged networks and scenarios found by name from any folder (cei_sumo.resources)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cei_sumo.resources import network_path, packaged_networks, packaged_scenarios, scenario_path
from cei_sumo.runs.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]


def test_network_names_and_paths(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # an empty folder
    assert {"merge", "onramp", "merge-rotated"} <= set(packaged_networks())
    assert network_path("default") == network_path("merge")
    assert network_path("onramp").name == "onramp.net.xml" and network_path("onramp").is_file()
    own = tmp_path / "onramp"  # a folder of that name is not a network file: the packaged one wins
    own.mkdir()
    assert network_path("onramp").is_file()
    (tmp_path / "mine.net.xml").write_text("<net/>")
    assert network_path("mine.net.xml") == tmp_path / "mine.net.xml"
    assert network_path("mine.net.xml", base_dir=REPO) == REPO / "mine.net.xml"  # relative to base_dir
    assert not network_path("nosuch").is_file()


def test_scenarios_by_name_from_any_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert {"paper", "smoke", "traffic"} <= set(packaged_scenarios())
    assert scenario_path("paper").is_file()
    paper = load_scenario("paper")
    assert paper.name == "paper" and len(paper.runs) == 900
    assert Path(paper.runs[0].config.network) == network_path("merge")


def test_pyproject_ships_the_data_folders() -> None:
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert cfg["package-dir"] == {"cei_sumo.data.networks": "networks", "cei_sumo.data.scenarios": "scenarios"}
    for pkg in ("cei_sumo.data.networks", "cei_sumo.data.scenarios"):
        assert pkg in cfg["packages"]
    on_disk = {p.name for p in (REPO / "cei_sumo").iterdir() if (p / "__init__.py").is_file()}
    assert {f"cei_sumo.{n}" for n in on_disk} <= set(cfg["packages"])  # a new subpackage must be listed
    shipped = [p for pattern in cfg["package-data"]["cei_sumo.data.networks"] for p in (REPO / "networks").glob(pattern)]
    assert {p.name for p in shipped} >= {"merge.net.xml", "onramp.net.xml", "onramp.sumocfg"}
