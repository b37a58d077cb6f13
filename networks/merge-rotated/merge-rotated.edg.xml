<?xml version="1.0" encoding="UTF-8"?>
<!--
  Edges of the rotated merge network: identical to networks/merge/merge.edg.xml (only the nodes
  move, see merge-rotated.nod.xml). One 2-lane edge of 300 m (lane 0 = merge lane on the right,
  lane 1 = through lane) and a 1-lane edge of 150 m after it, lanes 3.5 m wide (SPEC section 9).
-->
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="merge" from="start"    to="mergeEnd" numLanes="2" width="3.5" speed="33.33" spreadType="right"/>
    <edge id="exit"  from="mergeEnd" to="end"      numLanes="1" width="3.5" speed="33.33" spreadType="right"/>
</edges>
