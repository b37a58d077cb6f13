"""A user's own SUMO scenario with CEI merging: ``cei-sumo traffic --sumocfg FILE --cei-vtype T``.

The user's ``.sumocfg`` runs as it is (its network, route and additional files, its begin and
end), with these options added (SPEC section 9): ``--step-length 0.02`` (the CEI model's 50 Hz),
``--collision.action warn`` and ``--collision.mingap-factor 0`` (a collision is an overlap),
``--seed``. :class:`~cei_sumo.control.plugin.CEIPlugin` finds the merge areas of the network itself and
drives the vehicles of vType ``T`` (the concrete type, also when drawn from a
``vTypeDistribution``), or a seeded share of them: vehicle ``id`` is driven when
``U(seed, crc32(id)) < share`` (:func:`~cei_sumo.control.selection.chosen`), the same draw whatever else runs.

Bad input raises :class:`TrafficInputError` (one line: the file, the field, the value): a missing
configuration or a file it names, a vType that no vehicle, flow, trip or ``vTypeDistribution``
of the route and additional files uses, a share outside ``[0, 1]``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from ..control.selection import chosen  # noqa: F401  (its home before control/selection.py)


class TrafficInputError(ValueError):
    """Bad input of a traffic run: one line naming the file, the field and the value."""


@dataclass(frozen=True)
class SumoConfig:
    """What cei-sumo needs from a ``.sumocfg``: its files (resolved) and its time window."""

    path: Path
    net_file: Path
    route_files: tuple[Path, ...]
    additional_files: tuple[Path, ...]
    begin_s: float
    end_s: float | None


def _values(root: ET.Element, name: str) -> list[str]:
    out = []
    for el in root.iter(name):
        out += [v for v in el.get("value", "").replace(" ", ",").split(",") if v]
    return out


def read_sumocfg(path: str | Path) -> SumoConfig:
    """Parse a ``.sumocfg``; every file it names must exist (paths relative to its folder)."""
    path = Path(path)
    if not path.is_file():
        raise TrafficInputError(f"--sumocfg: no such file: {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise TrafficInputError(f"{path}: not a SUMO configuration (XML error: {exc})") from None
    files: dict[str, list[Path]] = {}
    for key in ("net-file", "route-files", "additional-files"):
        files[key] = [(path.parent / v).resolve() for v in _values(root, key)]
        for f in files[key]:
            if not f.is_file():
                raise TrafficInputError(f"{path}: {key}: no such file: {f}")
    if len(files["net-file"]) != 1:
        raise TrafficInputError(f"{path}: net-file: expected one network file, got {len(files['net-file'])}")
    begin, end = _values(root, "begin"), _values(root, "end")
    try:
        begin_s = float(begin[0]) if begin else 0.0
        end_s = float(end[0]) if end else None
    except ValueError:
        raise TrafficInputError(f"{path}: begin/end: expected seconds, got {begin or end}") from None
    return SumoConfig(path.resolve(), files["net-file"][0], tuple(files["route-files"]),
                      tuple(files["additional-files"]), begin_s, end_s)


def vtype_users(files: tuple[Path, ...]) -> dict[str, int]:
    """vType id -> how many vehicles, flows and trips use it (directly, or through a
    ``vTypeDistribution`` that contains it), over the given route/additional files."""
    members: dict[str, set[str]] = {}
    used: dict[str, int] = {}
    for f in files:
        try:
            root = ET.parse(f).getroot()
        except ET.ParseError as exc:
            raise TrafficInputError(f"{f}: cannot read as XML ({exc})") from None
        for dist in root.iter("vTypeDistribution"):
            ids = {vt.get("id") for vt in dist.iter("vType")} | set(dist.get("vTypes", "").split())
            members.setdefault(dist.get("id"), set()).update(i for i in ids if i)
        for tag in ("vehicle", "flow", "trip"):
            for el in root.iter(tag):
                t = el.get("type", "DEFAULT_VEHTYPE")
                used[t] = used.get(t, 0) + 1
    out = dict(used)
    for dist, ids in members.items():
        for t in ids:
            out[t] = out.get(t, 0) + used.get(dist, 0)
    return out


def check_request(cfg: SumoConfig, vtype: str, share: float) -> None:
    """Refuse a vType no vehicle uses and a share outside ``[0, 1]`` (:class:`TrafficInputError`)."""
    if not (isinstance(share, (int, float)) and 0.0 <= float(share) <= 1.0):
        raise TrafficInputError(f"--cei-share: expected a share in [0, 1], got {share!r}")
    users = vtype_users(cfg.route_files + cfg.additional_files)
    if users.get(vtype, 0) == 0:
        known = ", ".join(sorted(t for t, n in users.items() if n)) or "none"
        raise TrafficInputError(f"{cfg.path}: --cei-vtype: no vehicle, flow, trip or vTypeDistribution uses "
                                f"vType {vtype!r} (used: {known})")
