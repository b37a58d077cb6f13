<?xml version="1.0" encoding="UTF-8"?>
<!--
  On-ramp edges. The acceleration lane must be a lane of the same edge as the through lane
  ("acc": lane 0 = acceleration lane, lane 1 = through lane): vehicles on different edges cannot
  change lanes into each other (shared/SPEC.md section 9). The ramp edge ends at the node where
  the acceleration lane begins and connects onto it only (onramp.con.xml). Speed limits: 120 km/h
  on the motorway, 80 km/h on the ramp.
-->
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="up"   from="in"        to="accStart" numLanes="1" width="3.5" speed="33.33" spreadType="right"/>
    <edge id="ramp" from="rampStart" to="accStart" numLanes="1" width="3.5" speed="22.22" spreadType="center"
          shape="-250.0,-43.25 -100.0,-6.5 -60.0,-3.7 -20.0,-3.5 -5.0,-3.5"/>
    <edge id="acc"  from="accStart"  to="accEnd"   numLanes="2" width="3.5" speed="33.33" spreadType="right"/>
    <edge id="down" from="accEnd"    to="out"      numLanes="1" width="3.5" speed="33.33" spreadType="right"/>
</edges>
