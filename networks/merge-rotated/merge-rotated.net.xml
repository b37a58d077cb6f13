<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-12T12:16:22.093935+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="merge-rotated.nod.xml"/>
        <edge-files value="merge-rotated.edg.xml"/>
    </input>

    <output>
        <precision value="6"/>
        <output-file value="merge-rotated.net.xml"/>
    </output>

    <processing>
        <offset.disable-normalization value="true"/>
    </processing>

    <building_defaults>
        <default.lanewidth value="3.5"/>
    </building_defaults>

    <junctions>
        <no-internal-links value="true"/>
        <no-turnarounds value="true"/>
        <junctions.corner-detail value="0"/>
    </junctions>

</netconvertConfiguration>
-->

<net version="1.20" limitTurnSpeed="5.500000" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.000000,0.000000" convBoundary="1233.446824,-677.502388,1592.832803,-406.685627" origBoundary="1233.446824,-677.502388,1592.832803,-406.685627" projParameter="!"/>

    <edge id="exit" from="mergeEnd" to="end" priority="-1">
        <lane id="exit_0" index="0" speed="33.330000" length="150.000000" width="3.500000" shape="1474.090653,-498.355493 1593.885979,-408.083239"/>
    </edge>
    <edge id="merge" from="start" to="mergeEnd" priority="-1">
        <lane id="merge_0" index="0" speed="33.330000" length="300.000000" width="3.500000" shape="1236.606353,-681.695224 1476.197006,-501.150717"/>
        <lane id="merge_1" index="1" speed="33.330000" length="300.000000" width="3.500000" shape="1234.500000,-678.900000 1474.090653,-498.355493"/>
    </edge>

    <junction id="end" type="dead_end" x="1592.832803" y="-406.685627" incLanes="exit_0" intLanes="" shape="1594.939156,-409.480851 1592.832803,-406.685627"/>
    <junction id="mergeEnd" type="priority" x="1473.037477" y="-496.957881" incLanes="merge_0 merge_1" intLanes="" shape="1473.037477,-496.957881 1477.250182,-502.548330 1473.037477,-496.957881" radius="0.000000">
        <request index="0" response="0" foes="0"/>
    </junction>
    <junction id="start" type="dead_end" x="1233.446824" y="-677.502388" incLanes="" intLanes="" shape="1233.446824,-677.502388 1237.659529,-683.092837"/>

    <connection from="merge" to="exit" fromLane="1" toLane="0" dir="s" state="M"/>

</net>
