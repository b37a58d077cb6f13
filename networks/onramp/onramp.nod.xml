<?xml version="1.0" encoding="UTF-8"?>
<!--
  A realistic on-ramp (shared/SPEC.md section 9): a 1-lane through road, an angled 1-lane ramp
  that joins it at "accStart", a parallel acceleration lane of 300 m beside the through lane
  (lane 0 of the 2-lane edge "acc"), the lane drop at "accEnd", and 300 m of through road after it.

  Network coordinates, m, driving east (+x). Nodes lie on the left edge of the road; lanes spread to
  the right (spreadType="right"), 3.5 m each:
    through-lane centre (up_0, acc_1, down_0):   y =  0.0
    acceleration lane   (acc_0):                 y = -3.5   (the driver's right)
  The ramp starts 250 m upstream and 45 m to the right, runs at about 14 degrees to the road and
  bends parallel over its last 60 m. The merge frame is derived from the lane shapes
  (cei_sumo.sumo.network.read_merge_network): x_merge = -y_net, y_merge = x_net - x(accStart).
  Build: cei-sumo net build networks/onramp   (netconvert -c onramp.netccfg)
-->
<nodes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/nodes_file.xsd">
    <node id="in"        x="-400.0" y="1.75"   type="priority"/>
    <node id="rampStart" x="-250.0" y="-43.25" type="priority"/>
    <node id="accStart"  x="0.0"    y="1.75"   type="priority" radius="0"/>
    <node id="accEnd"    x="300.0"  y="1.75"   type="priority" radius="0"/>
    <node id="out"       x="600.0"  y="1.75"   type="priority"/>
</nodes>
