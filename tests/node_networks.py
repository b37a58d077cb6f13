"""Networks built the way SUMO users build them (plain XML nodes, edges and connections, netconvert
with its defaults: internal links, 3.2 m lanes) for the merge areas that are not an acceleration
lane on the right (SPEC section 10). Helpers for the tests, not a test module.

- :func:`build_node_merge`: a 3-lane motorway ``in`` -> ``out`` and a ramp of lower priority
  (OpenStreetMap's ``motorway_link`` below ``motorway``) joining it at the zipper node ``j``:
  on the right into ``out_0``, or on the left into the leftmost lane ``out_2`` (a connections
  file keeps the ramp's zipper connection to that lane only).
- :func:`build_lefthand`: ``netconvert --lefthand --ramps.guess``: the acceleration lane on the
  left, lane 0 is the left lane.
- :func:`build_two_lane_ramp`: a 2-lane ramp onto a 4-lane edge ``acc`` whose two right lanes end
  (``down`` has 2 lanes).
- :func:`build_split_acceleration_lane`: an acceleration lane across two edges.

Each returns the ``.net.xml``; :func:`write_routes` writes random departures for it.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from cei_sumo.sumo.network import netconvert_binary


def _netconvert(folder: Path, *extra: str) -> Path:
    args = [netconvert_binary(), "-n", "m.nod.xml", "-e", "m.edg.xml"]
    if (folder / "m.con.xml").is_file():
        args += ["-x", "m.con.xml"]
    subprocess.run(args + list(extra) + ["-o", "m.net.xml"], cwd=folder, check=True, capture_output=True)
    return folder / "m.net.xml"


def _write(folder: Path, nodes: list[str], edges: list[str], cons: list[str] | None = None) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "m.nod.xml").write_text("<nodes>\n  " + "\n  ".join(nodes) + "\n</nodes>\n")
    (folder / "m.edg.xml").write_text("<edges>\n  " + "\n  ".join(edges) + "\n</edges>\n")
    if cons:
        (folder / "m.con.xml").write_text("<connections>\n  " + "\n  ".join(cons) + "\n</connections>\n")


def build_node_merge(folder: Path, side: str = "right") -> Path:
    """A ramp joining a 3-lane motorway at a zipper node, no acceleration lane (module docstring).
    The ramp's last 150 m converge on the motorway at about 3 degrees."""
    sign = -1 if side == "right" else 1
    end_y = -6.0 if side == "right" else 3.4  # edge lines: lanes are spread to their right
    nodes = ['<node id="a" x="0" y="0"/>', '<node id="j" x="600" y="0" type="zipper"/>',
             f'<node id="r" x="300" y="{60 * sign}"/>', '<node id="z" x="1500" y="0"/>']
    edges = ['<edge id="in" from="a" to="j" numLanes="3" speed="33.33" priority="13"/>',
             f'<edge id="ramp" from="r" to="j" numLanes="1" speed="22.22" priority="12" '
             f'shape="300,{60 * sign} 450,{12 * sign if side == "left" else -14} 600,{end_y}"/>',
             '<edge id="out" from="j" to="z" numLanes="3" speed="33.33" priority="13"/>']
    cons = None
    if side == "left":
        cons = ['<connection from="in" to="out" fromLane="0" toLane="0"/>',
                '<connection from="in" to="out" fromLane="1" toLane="1"/>',
                '<connection from="in" to="out" fromLane="2" toLane="2"/>',
                '<connection from="ramp" to="out" fromLane="0" toLane="2"/>']
    _write(folder, nodes, edges, cons)
    return _netconvert(folder)


def build_lefthand(folder: Path, ramp_length_m: float = 150.0) -> Path:
    """A 2-lane motorway driving east in a left-hand network, a ramp from the north (the left),
    ``netconvert --lefthand --ramps.guess``: the acceleration lane is lane 0, on the left."""
    nodes = ['<node id="a" x="0" y="0"/>', '<node id="j" x="600" y="0"/>', '<node id="r" x="350" y="60"/>',
             '<node id="z" x="1500" y="0"/>']
    edges = ['<edge id="in" from="a" to="j" numLanes="2" speed="33.33"/>',
             '<edge id="ramp" from="r" to="j" numLanes="1" speed="22.22"/>',
             '<edge id="out" from="j" to="z" numLanes="2" speed="33.33"/>']
    _write(folder, nodes, edges)
    return _netconvert(folder, "--lefthand", "--ramps.guess", "--ramps.ramp-length", str(ramp_length_m))


def build_two_lane_ramp(folder: Path, acc_length_m: float = 250.0) -> Path:
    """A 2-lane motorway ``in`` and a 2-lane ramp onto the 4-lane ``acc`` (lanes 0 and 1 from the
    ramp, both ending), then the 2-lane ``down``."""
    x1, x2 = 600.0, 600.0 + acc_length_m
    nodes = ['<node id="a" x="0" y="0"/>', f'<node id="j1" x="{x1}" y="0"/>', f'<node id="j2" x="{x2}" y="0"/>',
             '<node id="r" x="300" y="-60"/>', f'<node id="z" x="{x2 + 900}" y="0"/>']
    edges = ['<edge id="in" from="a" to="j1" numLanes="2" speed="33.33"/>',
             '<edge id="ramp" from="r" to="j1" numLanes="2" speed="22.22" shape="300,-60 450,-20 600,-6.4"/>',
             f'<edge id="acc" from="j1" to="j2" numLanes="4" speed="33.33"/>',
             '<edge id="down" from="j2" to="z" numLanes="2" speed="33.33"/>']
    cons = ['<connection from="in" to="acc" fromLane="0" toLane="2"/>',
            '<connection from="in" to="acc" fromLane="1" toLane="3"/>',
            '<connection from="ramp" to="acc" fromLane="0" toLane="0"/>',
            '<connection from="ramp" to="acc" fromLane="1" toLane="1"/>',
            '<connection from="acc" to="down" fromLane="2" toLane="0"/>',
            '<connection from="acc" to="down" fromLane="3" toLane="1"/>']
    _write(folder, nodes, edges, cons)
    return _netconvert(folder)


VTYPES = """  <vType id="car" length="4.4" width="1.8" sigma="0"/>
  <vType id="cei" length="4.4" width="1.8" accel="1.5" decel="6" speedFactor="1" maxSpeed="27.8" color="255,140,0"/>
"""


ROUTES = {"node": ("in out", "ramp out"), "lefthand": ("in out-AddedOnRampEdge out", "ramp out-AddedOnRampEdge out"),
          "two_lane_ramp": ("in acc down", "ramp acc down"), "split": ("in acc1 acc2 out", "ramp acc1 acc2 out")}
"""The through and ramp routes (edges) of the networks above."""


def write_routes(path: Path, network: str, vehicles: list[tuple[str, str, float]], through_every_s: float = 2.5,
                 end_s: float = 40.0) -> Path:
    """Through traffic every ``through_every_s`` (lane ``best``) and ramp vehicles ``(id, type,
    depart)`` on the routes ``ROUTES[network]``."""
    main, ramp = ROUTES[network]
    rows = [f'  <route id="main" edges="{main}"/>', f'  <route id="onramp" edges="{ramp}"/>']
    deps = [(k * through_every_s, f'  <vehicle id="t{k}" type="car" route="main" depart="{k * through_every_s:g}" '
             'departLane="best" departSpeed="max"/>') for k in range(int(end_s / through_every_s))]
    deps += [(t, f'  <vehicle id="{vid}" type="{vt}" route="onramp" depart="{t:g}" departSpeed="max"/>')
             for vid, vt, t in vehicles]
    deps.sort(key=lambda d: d[0])
    path.write_text("<routes>\n" + VTYPES + "\n".join(rows + [d for _, d in deps]) + "\n</routes>\n")
    return path


def build_split_acceleration_lane(folder: Path, first_m: float = 120.0, second_m: float = 130.0) -> Path:
    """A ramp onto the 3-lane ``acc1`` whose lane 0 goes on into the 3-lane ``acc2`` and ends there
    (an acceleration lane mapped across a node, as OpenStreetMap imports split roads), then the
    2-lane ``out``."""
    x1, xm, x2 = 600.0, 600.0 + first_m, 600.0 + first_m + second_m
    nodes = ['<node id="a" x="0" y="0"/>', f'<node id="j1" x="{x1}" y="0"/>', f'<node id="m" x="{xm}" y="0"/>',
             f'<node id="j2" x="{x2}" y="0"/>', '<node id="r" x="300" y="-60"/>', f'<node id="z" x="{x2 + 900}" y="0"/>']
    edges = ['<edge id="in" from="a" to="j1" numLanes="2" speed="33.33"/>',
             '<edge id="ramp" from="r" to="j1" numLanes="1" speed="22.22"/>',
             '<edge id="acc1" from="j1" to="m" numLanes="3" speed="33.33"/>',
             '<edge id="acc2" from="m" to="j2" numLanes="3" speed="33.33"/>',
             '<edge id="out" from="j2" to="z" numLanes="2" speed="33.33"/>']
    cons = ['<connection from="in" to="acc1" fromLane="0" toLane="1"/>',
            '<connection from="in" to="acc1" fromLane="1" toLane="2"/>',
            '<connection from="ramp" to="acc1" fromLane="0" toLane="0"/>',
            *[f'<connection from="acc1" to="acc2" fromLane="{i}" toLane="{i}"/>' for i in range(3)],
            '<connection from="acc2" to="out" fromLane="1" toLane="0"/>',
            '<connection from="acc2" to="out" fromLane="2" toLane="1"/>']
    _write(folder, nodes, edges, cons)
    return _netconvert(folder)
