"""An install gives one SUMO: the five SUMO wheels are installed at one version, the one
``pyproject.toml`` pins (``eclipse-sumo`` requires ``sumo-data`` without a version, so without
its own pin a fresh install mixed SUMO 1.28.0 with sumo-data 1.29.0)."""

from __future__ import annotations

import re
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

SUMO_WHEELS = ("eclipse-sumo", "libsumo", "sumolib", "traci", "sumo-data")
PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def _pins() -> dict[str, str]:
    dependencies = tomllib.loads(PYPROJECT.read_text())["project"]["dependencies"]
    pins = {}
    for requirement in dependencies:
        match = re.fullmatch(r"\s*([A-Za-z0-9_.-]+)\s*==\s*([^;\s]+)\s*", requirement)
        if match:
            pins[match.group(1).lower()] = match.group(2)
    return pins


def test_every_sumo_wheel_is_pinned_to_one_version():
    pins = _pins()
    missing = [name for name in SUMO_WHEELS if name not in pins]
    assert not missing, f"pyproject.toml does not pin {missing} with '=='"
    assert len({pins[name] for name in SUMO_WHEELS}) == 1, {name: pins[name] for name in SUMO_WHEELS}


def test_installed_sumo_wheels_have_the_pinned_version():
    installed = {}
    for name in SUMO_WHEELS:
        try:
            installed[name] = version(name)
        except PackageNotFoundError:
            pytest.fail(f"{name} is not installed (pip install -e .)")
    assert len(set(installed.values())) == 1, f"the SUMO wheels differ: {installed}"
    pinned = _pins()["eclipse-sumo"]
    assert set(installed.values()) == {pinned}, f"installed {installed}, pyproject.toml pins {pinned}"
