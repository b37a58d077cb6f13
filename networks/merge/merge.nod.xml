<?xml version="1.0" encoding="UTF-8"?>
<!--
  Merge network of the paper (Siebinga et al., IV 2025, Table I; shared/SPEC.md sections 1, 7, 9).

  Network coordinates, m. The road runs along +x (driving east). Lanes are spread to the right of
  the node line (spreadType="right" in merge.edg.xml), 3.5 m each, so with the nodes at y = +1.75:
    through-lane centre (merge_1, then exit_0):  y =  0.0
    merge-lane centre   (merge_0):               y = -3.5   (the driver's right)
  The merge frame of SPEC section 1 is then x_merge = -y_net, y_merge = x_net.
  "mergeEnd" needs radius="0" so that the lanes end exactly at x = 300 (no junction cut-back).
  Build: netconvert -c merge.netccfg   (or cei_sumo.sumo.network.build_network("networks/merge"))
-->
<nodes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/nodes_file.xsd">
    <node id="start"    x="0.0"   y="1.75" type="priority"/>
    <node id="mergeEnd" x="300.0" y="1.75" type="priority" radius="0"/>
    <node id="end"      x="450.0" y="1.75" type="priority"/>
</nodes>
