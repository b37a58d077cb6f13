"""A user's own TraCI script on the on-ramp network, with CEI merging added by three lines (# CEI).

    python examples/user_loop.py            # headless, libsumo
    python examples/user_loop.py --gui      # sumo-gui, through traci
    python examples/user_loop.py --traci    # sumo through traci (a socket), headless
"""

import sys
from pathlib import Path

if "--gui" in sys.argv or "--traci" in sys.argv:
    import traci
    binary = "sumo-gui" if "--gui" in sys.argv else "sumo"
else:
    import libsumo as traci
    binary = "sumo"
import sumolib

from cei_sumo.plugin import CEIPlugin  # CEI

here = Path(__file__).resolve().parent
net = here.parent / "networks" / "onramp" / "onramp.net.xml"
routes = here / "user_loop.rou.xml"  # through traffic, ramp traffic and two vehicles of vType "cei"
traci.start([sumolib.checkBinary(binary), "-n", str(net), "-r", str(routes), "--step-length", "0.02",
             "--collision.action", "warn", "--no-step-log", "true", "--end", "60"]
            + (["--start", "--quit-on-end"] if binary == "sumo-gui" else []))
cei = CEIPlugin(vtypes=["cei"]).attach(traci, listen=True)  # CEI: drives every "cei" vehicle in the merge area

while traci.simulation.getMinExpectedNumber() > 0 and traci.simulation.getTime() < 60:
    traci.simulationStep()  # the user's own loop, unchanged
cei.detach()  # CEI: hands every driven vehicle back to SUMO
for rec in cei.records.values():
    print(f"{rec.vehicle_id}: taken over at y = {rec.take_over_y_m:.1f} m, merged at y = {rec.crossing_y_m:.1f} m, "
          f"handed back at y = {rec.hand_back_y_m:.1f} m ({rec.hand_back_reason})")
traci.close()
