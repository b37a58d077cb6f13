"""The merge network: read it with sumolib, derive the merge frame, build it with netconvert.

Frames (``shared/SPEC.md`` section 1; all lengths in m, angles in rad):

- **Network frame**: SUMO's network coordinates ``(x_net, y_net)`` as in the ``.net.xml``
  (netconvert run with ``--offset.disable-normalization``, so they equal the node coordinates
  of the sources). Headings ``theta_net`` are counter-clockwise from ``+x_net``. (SUMO's own
  vehicle angle, degrees clockwise from north, is the bridge's business, SPEC section 1.)
- **Merge frame** (the paper's): ``y`` longitudinal along the driving direction, ``y = 0`` at the
  start of the merge lane; ``x`` lateral, through-lane centre at ``x = 0``, merge-lane centre at
  ``x = +lw`` (toward the merge lane, on either side). Headings ``theta`` counter-clockwise
  from merge ``+x``; ``theta = pi/2`` drives along the road.

The frames are derived from the network itself, never from constants (SPEC sections 1 and 10),
so a rotated or shifted copy of the network gives the same merge-frame results. A network holds
one or more **merge areas** (:func:`read_merge_areas`), each with its own :class:`MergeFrame`:

1. **Merge lane** (:mod:`.areas`, which finds them): kind ``"lane_end"``, the inner one of the
   outer lanes of a normal edge that end (no onward connection) while the next lane inward,
   the **through lane**, continues: an acceleration lane (``netconvert --ramps.guess`` builds an
   ``...-AddedOnRampEdge`` with one lane more than the road), a lane drop, a ramp of several
   lanes (the outer ending lanes stay SUMO's), on the right or on the left (the frame is
   mirrored, :mod:`.frame`); or kind ``"node"`` (:mod:`.node_areas`), a lane of another edge
   joining the through lane at a node (zipper or merge connections). Lanes further away stay
   SUMO's.
2. **Through road**: the through lane's connections followed downstream (the straightest one
   where there are several; through internal lanes where the network has them), until the road
   ends, the next area's through edge starts, or ``MAX_AREA_BEYOND_MERGE_M`` beyond the merge
   lane; its normal edges are ``route_edges``. The area ends there (``road_length_m``).
3. **Reference line**: the through lane's centre line from ``APPROACH_M`` upstream of the merge
   edge (its straightest predecessors) to ``BEYOND_END_M`` beyond the area's end, normal and
   internal lanes as SUMO has them. If every point lies within ``STRAIGHT_TOLERANCE_M`` (1 cm)
   of the line from the through lane's first point to the area's end, the frame is that straight
   line (affine: ``along_net`` from start to end, ``lateral_net`` turned toward the merge lane);
   otherwise it is the curvilinear frame of :mod:`.frame`, refused below ``MIN_RADIUS_M`` (250 m).
4. ``origin_net`` is the foot of the merge lane's first shape point on the reference line (a
   ``"node"`` area: where the joining lane comes within ``NODE_BAND_LANES`` lane widths);
   ``lane_width_m`` the merge lane's measured offset (checked against the lanes' ``width``
   attributes: the model's lane width follows the network, 3.2 m with netconvert's defaults);
   ``merge_lane_length_m`` the ``y`` of its last point.
5. ``perceived_edges`` (the plugin reads vehicles there), ``ramp_edges`` (edges leading onto
   the merge lane) and the lane ids of the area (``MergeFrame.takes_over``, ``arms_on``) are what
   the plugin needs, so it never reads the network again.

Candidates that give no usable area are skipped with a warning when others are usable; without
any, ``NetworkError`` names the first ``LISTED_CANDIDATES`` candidates and why.
"""

from __future__ import annotations

import subprocess
import warnings
from pathlib import Path
from typing import Any

from .areas import (  # noqa: F401  (re-exported: the names were defined here before areas.py)
    APPROACH_M, BEYOND_END_M, CURVED_TOLERANCE_M, MAX_AREA_BEYOND_MERGE_M, MIN_MERGE_LANE_M, NetworkAreas, Skipped,
    find_areas, routes_without_area,
)
from .frame import MIN_RADIUS_M, STRAIGHT_TOLERANCE_M, MergeFrame  # noqa: F401

NETCONVERT_OPTIONS: tuple[str, ...] = (
    "--offset.disable-normalization", "true",  # keep node coordinates as written (SPEC 9)
    "--no-internal-links", "true",  # no 0.1 m internal lane with a zero-length shape
    "--no-turnarounds", "true",  # one-way road: no U-turn connections
    "--junctions.corner-detail", "0",  # no rounded junction corners
    "--default.lanewidth", "3.5",  # lane width where an edge gives none (Table I)
    "--precision", "6",  # the default 2 decimals round a rotated network's shapes to 1 cm
)
"""netconvert options used by ``build_network`` for ``*.nod.xml``/``*.edg.xml`` sources; the same
as ``networks/merge/merge.netccfg``. The merge node itself needs ``radius="0"`` in the sources.
Networks built otherwise (netconvert's defaults, internal links, ``--ramps.guess``) are read as
well: these options only reproduce the packaged networks."""

APPROACH_M = 250.0
"""How far upstream of a merge lane's start the frame's reference line and the perceived edges
reach (through road and ramp), m."""
BEYOND_END_M = 250.0
"""How far the reference line and the perceived edges reach beyond the end of an area, m."""
MAX_AREA_BEYOND_MERGE_M = 1000.0
"""An area ends at most this far beyond the end of its merge lane (on a long road), m."""
LISTED_CANDIDATES = 5
"""How many candidate edges an error message names at most."""


class NetworkError(ValueError):
    """A network file that cannot be read or has no usable merge area.

    The message is one line: ``<file>: <what is wrong>``.
    """


def _read_net(path: Path) -> Any:
    if not path.is_file():
        raise NetworkError(f"{path}: network file not found")
    import sumolib  # deferred: keep ``import cei_sumo`` cheap

    try:
        return sumolib.net.readNet(str(path), withInternal=True)
    except Exception as exc:  # sax parse errors, truncated files, wrong content
        detail = " ".join(str(exc).split())
        raise NetworkError(
            f"{path}: cannot read as a SUMO network ({type(exc).__name__}: {detail})"
        ) from None


def inspect_network(path: str | Path) -> NetworkAreas:
    """Every merge area of a SUMO ``.net.xml`` and every candidate skipped, with the reason
    (:mod:`.areas`); ``cei-sumo net inspect`` prints it. Raises ``NetworkError`` (one line naming
    the file) for a missing or unreadable file; a network without areas is not an error here."""
    path = Path(path).resolve()
    net = _read_net(path)
    found = find_areas(path, net)
    head = path.read_bytes()[:4096].decode("utf-8", "replace")
    return NetworkAreas(found.net_file, found.areas, found.skipped, 'lefthand="true"' in head)


def read_merge_areas(path: str | Path) -> tuple[MergeFrame, ...]:
    """Every merge area of a SUMO ``.net.xml`` (:mod:`.areas`: ``"lane_end"`` and ``"node"``
    areas on either side), upstream areas first.

    Candidates that give no usable area (a curve tighter than ``MIN_RADIUS_M``, lanes not
    parallel, a merge lane too short) are skipped with a ``UserWarning`` when others are usable
    (:func:`inspect_network` lists them all). Raises ``NetworkError`` (one line naming the file)
    for a missing or unreadable file or a network without a usable merge area.
    """
    path = Path(path).resolve()
    net = _read_net(path)
    found = find_areas(path, net)
    skipped = [s for s in found.skipped if not s.reason.endswith("an intersection, not a merge")]
    if not found.areas:
        if not skipped:
            raise NetworkError(f"{path}: no merge lane found (expected an edge with >= 2 lanes whose outer lane "
                               "ends while its neighbour continues onto a following edge, or two lanes joining "
                               f"one lane at a node){_no_merge_hint(net)}")
        listed = "; ".join(f"{s.where}: {s.reason}" for s in skipped[:LISTED_CANDIDATES])
        more = f" (and {len(skipped) - LISTED_CANDIDATES} more)" if len(skipped) > LISTED_CANDIDATES else ""
        raise NetworkError(f"{path}: no usable merge area among {len(skipped)} candidate(s): {listed}{more}")
    if skipped:
        listed = "; ".join(f"{s.where}: {s.reason}" for s in skipped[:LISTED_CANDIDATES])
        more = f" (and {len(skipped) - LISTED_CANDIDATES} more; cei-sumo net inspect lists them)" \
            if len(skipped) > LISTED_CANDIDATES else ""
        message = f"{path}: merge area(s) skipped: {listed}{more}"
        if message not in _WARNED:  # once per process: a traffic run and its plugin both read the net
            _WARNED.add(message)
            warnings.warn(message, stacklevel=2)
    return found.areas


_WARNED: set[str] = set()
"""The skipped-areas warnings already given in this process."""


def read_merge_network(path: str | Path) -> MergeFrame:
    """The first (most upstream) merge area of a SUMO ``.net.xml``: the frame of a pair run.

    See :func:`read_merge_areas` (the plugin uses every area) for the errors raised.
    """
    return read_merge_areas(path)[0]


def _no_merge_hint(net: Any) -> str:
    """What the network has instead of a merge lane, for the error message ('' if nothing useful)."""
    multi = sorted(e.getID() for e in net.getEdges(withInternal=False) if len(e.getLanes()) >= 2)
    if multi:
        more = f" and {len(multi) - LISTED_CANDIDATES} more" if len(multi) > LISTED_CANDIDATES else ""
        return (f"; edges with >= 2 lanes: {', '.join(multi[:LISTED_CANDIDATES])}{more}, "
                "but in none of them the rightmost lane ends")
    return ""


def netconvert_binary() -> str:
    """Path of the ``netconvert`` executable (``NETCONVERT_BINARY``, ``SUMO_HOME``, the
    ``eclipse-sumo`` wheel, then ``PATH``), via ``sumolib.checkBinary``."""
    import shutil

    import sumolib

    found = sumolib.checkBinary("netconvert")
    if Path(found).is_file():
        return found
    return shutil.which("netconvert") or found


def _one(source_dir: Path, pattern: str) -> Path | None:
    matches = sorted(source_dir.glob(pattern))
    if len(matches) > 1:
        names = ", ".join(m.name for m in matches)
        raise NetworkError(f"{source_dir}: several {pattern} files ({names}); expected one")
    return matches[0] if matches else None


def build_network(source_dir: str | Path, output: str | Path | None = None) -> Path:
    """Run netconvert on the network sources of a folder and return the ``.net.xml`` written.

    With a ``*.netccfg`` in the folder: ``netconvert -c <cfg> -o <output>``. Otherwise the folder
    needs one ``*.nod.xml`` and one ``*.edg.xml`` (optionally one ``*.con.xml`` and one
    ``*.typ.xml``), converted with ``NETCONVERT_OPTIONS``. ``output`` defaults to
    ``<folder>/<stem>.net.xml``, ``<stem>`` being the name of the config or node file without its
    suffix. Raises ``NetworkError`` (naming the folder) if sources are missing or netconvert fails.
    """
    source_dir = Path(source_dir).resolve()
    if not source_dir.is_dir():
        raise NetworkError(f"{source_dir}: network source folder not found")
    cfg = _one(source_dir, "*.netccfg")
    if cfg is not None:
        stem = cfg.name[: -len(".netccfg")]
        args = ["-c", cfg.name]
    else:
        nod, edg = _one(source_dir, "*.nod.xml"), _one(source_dir, "*.edg.xml")
        if nod is None or edg is None:
            raise NetworkError(
                f"{source_dir}: no network sources (expected a *.netccfg, or a *.nod.xml and a *.edg.xml)"
            )
        stem = nod.name[: -len(".nod.xml")]
        args = ["-n", nod.name, "-e", edg.name]
        for flag, pattern in (("-x", "*.con.xml"), ("-t", "*.typ.xml")):
            extra = _one(source_dir, pattern)
            if extra is not None:
                args += [flag, extra.name]
        args += list(NETCONVERT_OPTIONS)
    out = Path(output).resolve() if output is not None else source_dir / f"{stem}.net.xml"
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [netconvert_binary(), *args, "-o", str(out)]
    try:
        proc = subprocess.run(cmd, cwd=source_dir, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise NetworkError(f"{source_dir}: cannot run netconvert ({exc})") from None
    if proc.returncode != 0 or not out.is_file():
        lines = [ln.strip() for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
        detail = "; ".join(lines[-3:]) or "no output"
        raise NetworkError(f"{source_dir}: netconvert failed (exit code {proc.returncode}): {detail}")
    return out


def default_network() -> Path:
    """The packaged merge network ``networks/merge/merge.net.xml`` (installed package data or the
    source tree, :mod:`cei_sumo.resources`); not checked for existence here."""
    from ..resources import network_path

    return network_path("default")
