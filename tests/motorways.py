"""Motorways built the way SUMO users build them: plain XML, ``netconvert`` with its defaults
(internal links, 3.2 m lanes) and ``--ramps.guess`` for the acceleration lanes.

Helpers for the tests (not a test module): :func:`build_motorway` writes the sources into a folder
and runs netconvert; :func:`write_flows` writes random (``probability``) departures; :func:`run_loop`
is a user's own libsumo loop with ``CEIPlugin(vtypes=["cei"])``.
"""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

from cei_sumo.sumo.bridge import sumo_binary
from cei_sumo.sumo.network import netconvert_binary


def build_motorway(folder: Path, lanes: int = 2, ramps: int = 1, radius_m: float | None = None,
                   ramp_length_m: float = 100.0, spacing_m: float = 900.0) -> Path:
    """A ``lanes``-lane motorway driving east with ``ramps`` on-ramps ``spacing_m`` apart; with
    ``radius_m`` the road after the first ramp's node turns left on that radius (30 degrees,
    shape points every degree). Returns the ``.net.xml``; edges ``up``, ``s1`` ... (after ramp i:
    ``s<i>``), ramps ``ramp1`` ...; the routes run from ``up`` and ``ramp<i>`` to ``s<ramps>``."""
    folder.mkdir(parents=True, exist_ok=True)
    nodes = ['<node id="a" x="0" y="0"/>']
    edges = []
    x = 600.0
    prev = "a"
    for i in range(1, ramps + 1):
        nodes.append(f'<node id="j{i}" x="{x:.3f}" y="0"/>')
        nodes.append(f'<node id="r{i}" x="{x - 250:.3f}" y="-60"/>')
        name = "up" if i == 1 else f"s{i - 1}"
        edges.append(f'<edge id="{name}" from="{prev}" to="j{i}" numLanes="{lanes}" speed="33.33"/>')
        edges.append(f'<edge id="ramp{i}" from="r{i}" to="j{i}" numLanes="1" speed="22.22"/>')
        prev = f"j{i}"
        x += spacing_m
    end = f'<node id="z" x="{x:.3f}" y="0"/>'
    last = f'<edge id="s{ramps}" from="{prev}" to="z" numLanes="{lanes}" speed="33.33"/>'
    if radius_m is not None:
        x0 = x - spacing_m
        arc = [(x0 + radius_m * math.sin(math.radians(a)), radius_m * (1 - math.cos(math.radians(a))))
               for a in range(0, 31)]
        end = f'<node id="z" x="{arc[-1][0]:.3f}" y="{arc[-1][1]:.3f}"/>'
        shape = " ".join(f"{px:.3f},{py:.3f}" for px, py in arc)
        last = f'<edge id="s{ramps}" from="{prev}" to="z" numLanes="{lanes}" speed="33.33" shape="{shape}"/>'
    nodes.append(end)
    edges.append(last)
    (folder / "m.nod.xml").write_text("<nodes>\n  " + "\n  ".join(nodes) + "\n</nodes>\n")
    (folder / "m.edg.xml").write_text("<edges>\n  " + "\n  ".join(edges) + "\n</edges>\n")
    out = folder / "m.net.xml"
    subprocess.run([netconvert_binary(), "-n", "m.nod.xml", "-e", "m.edg.xml", "--ramps.guess",
                    "--ramps.ramp-length", str(ramp_length_m), "-o", out.name],
                   cwd=folder, check=True, capture_output=True)
    return out


VTYPES = """  <vType id="car" length="4.4" width="1.8" sigma="0.5"/>
  <vType id="cei" length="4.4" width="1.8" accel="1.5" decel="6" speedFactor="1" maxSpeed="27.8" color="255,140,0"/>
"""


def write_flows(path: Path, ramps: int, end_s: float, through_p: float = 0.25, ramp_p: float = 0.08) -> Path:
    """Random departures (SUMO's ``probability`` flows, one draw per second): through traffic from
    ``up``; at every ramp, cars and ``cei`` vehicles with equal probability (half of the ramp
    vehicles are CEI)."""
    last = f"s{ramps}"
    flows = [f'  <flow id="main" type="car" from="up" to="{last}" begin="0" end="{end_s}" probability="{through_p}" '
             'departLane="random" departSpeed="max"/>']
    for i in range(1, ramps + 1):
        for kind in ("car", "cei"):
            flows.append(f'  <flow id="ramp{i}_{kind}" type="{kind}" from="ramp{i}" to="{last}" begin="0" '
                         f'end="{end_s}" probability="{ramp_p / 2}" departSpeed="max"/>')
    path.write_text("<routes>\n" + VTYPES + "\n".join(flows) + "\n</routes>\n")
    return path


def run_loop(net: Path, routes: Path, end_s: float, seed: int = 1, **plugin_kw):
    """A user's own libsumo loop with the plugin as a step listener; returns ``(plugin, facts)``:
    ``facts`` has ``teleports``, ``sumo_collisions``, ``cei_departed`` (ids), ``wall_s``, ``sim_s``."""
    import time

    import libsumo as traci

    from cei_sumo.control.plugin import CEIPlugin

    traci.start([sumo_binary(), "-n", str(net), "-r", str(routes), "--step-length", "0.02", "--seed", str(seed),
                 "--collision.action", "warn", "--collision.mingap-factor", "0", "--no-step-log", "true",
                 "--no-warnings", "true"])
    facts = {"teleports": 0, "sumo_collisions": [], "cei_departed": set()}
    try:
        cei = CEIPlugin(vtypes=["cei"], **plugin_kw).attach(traci, listen=True)
        t0 = time.process_time()
        while traci.simulation.getTime() < end_s:
            traci.simulationStep()
            facts["teleports"] += traci.simulation.getStartingTeleportNumber()
            facts["sumo_collisions"] += [(c.collider, c.victim) for c in traci.simulation.getCollisions()]
            for vid in traci.simulation.getDepartedIDList():
                if traci.vehicle.getTypeID(vid) == "cei":
                    facts["cei_departed"].add(vid)
        facts["cpu_s"] = time.process_time() - t0
        facts["sim_s"] = traci.simulation.getTime()
        ramps = {e for a in cei.areas for e in a.ramp_edges} - {a.merge_edge_id for a in cei.areas}
        facts["upstream_at_end"] = {v for v in traci.vehicle.getIDList() if v in facts["cei_departed"]
                                    and traci.vehicle.getRoadID(v) in ramps and v not in cei.records}
        cei.detach()
    finally:
        traci.close()
    return cei, facts
