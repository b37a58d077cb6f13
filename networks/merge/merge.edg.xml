<?xml version="1.0" encoding="UTF-8"?>
<!--
  Merge network edges (shared/SPEC.md section 9): one 2-lane edge of 300 m (lane 0 = merge lane on
  the right, lane 1 = through lane) and a 1-lane edge of 150 m after it; the merge lane has no
  onward connection, the through lane continues onto exit_0. Lanes 3.5 m wide. The speed limit
  (33.33 m/s = 120 km/h) is above the drivers' desired speed of 27.8 m/s so that it never binds.
  A separate ramp edge does not work: vehicles on different edges cannot change lanes into each other.
-->
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="merge" from="start"    to="mergeEnd" numLanes="2" width="3.5" speed="33.33" spreadType="right"/>
    <edge id="exit"  from="mergeEnd" to="end"      numLanes="1" width="3.5" speed="33.33" spreadType="right"/>
</edges>
