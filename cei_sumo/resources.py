"""The packaged networks and scenarios, found by name or by path.

The data live in the source tree at ``networks/`` and ``scenarios/`` (the paths the README and
scenario files use). A regular install (``pip install .``) ships the same folders inside the
package as ``cei_sumo/data/networks`` and ``cei_sumo/data/scenarios`` (``pyproject.toml``,
``[tool.setuptools.package-dir]``), so they are found from any folder. The installed copy wins
when both exist.

Names: a network is a folder of ``networks/`` holding ``<name>/<name>.net.xml`` (``merge``,
``merge-rotated``, ``onramp``; ``default`` is ``merge``); a scenario is ``scenarios/<name>.toml``.
Anything else is taken as a path.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent
DEFAULT_NETWORK = "merge"
"""The network ``default`` names: the paper's straight merge road."""


def data_dir(kind: str) -> Path:
    """``networks`` or ``scenarios``: the installed package data, else the source tree's folder."""
    if kind not in ("networks", "scenarios"):
        raise ValueError(f"kind: expected 'networks' or 'scenarios', got {kind!r}")
    installed = _PACKAGE / "data" / kind
    return installed if installed.is_dir() else _PACKAGE.parent / kind


def packaged_networks() -> dict[str, Path]:
    """Name -> ``.net.xml`` of every packaged network."""
    root = data_dir("networks")
    found = {p.name: p / f"{p.name}.net.xml" for p in sorted(root.iterdir()) if (p / f"{p.name}.net.xml").is_file()} \
        if root.is_dir() else {}
    return found


def packaged_scenarios() -> dict[str, Path]:
    """Name -> ``.toml`` of every packaged scenario."""
    root = data_dir("scenarios")
    return {p.stem: p for p in sorted(root.glob("*.toml"))} if root.is_dir() else {}


def network_path(name_or_path: str | Path, base_dir: str | Path | None = None) -> Path:
    """The ``.net.xml`` a network name (``default``, ``merge``, ``onramp`` ...) or path means.

    A path is taken relative to ``base_dir`` (default: the current folder). A packaged name wins
    over a relative path of the same spelling only if no such file exists. The result is not
    checked for existence (the network reader reports a missing file with its path).
    """
    text = str(name_or_path)
    packaged = packaged_networks()
    if text == "default" and DEFAULT_NETWORK in packaged:
        return packaged[DEFAULT_NETWORK]
    name = text
    path = Path(text) if base_dir is None else Path(base_dir) / text
    if path.is_file():
        return path.resolve()
    if name in packaged:
        return packaged[name]
    return path.resolve()


def scenario_path(name_or_path: str | Path) -> Path:
    """The scenario file a name (``paper``, ``smoke``, ``traffic`` ...) or path means (not
    checked for existence when it is neither)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    return packaged_scenarios().get(str(name_or_path), path)
