<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-12T12:16:11.242632+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="merge.nod.xml"/>
        <edge-files value="merge.edg.xml"/>
    </input>

    <output>
        <precision value="6"/>
        <output-file value="merge.net.xml"/>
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

    <location netOffset="0.000000,0.000000" convBoundary="0.000000,1.750000,450.000000,1.750000" origBoundary="0.000000,1.750000,450.000000,1.750000" projParameter="!"/>

    <edge id="exit" from="mergeEnd" to="end" priority="-1">
        <lane id="exit_0" index="0" speed="33.330000" length="150.000000" width="3.500000" shape="300.000000,0.000000 450.000000,0.000000"/>
    </edge>
    <edge id="merge" from="start" to="mergeEnd" priority="-1">
        <lane id="merge_0" index="0" speed="33.330000" length="300.000000" width="3.500000" shape="0.000000,-3.500000 300.000000,-3.500000"/>
        <lane id="merge_1" index="1" speed="33.330000" length="300.000000" width="3.500000" shape="0.000000,0.000000 300.000000,0.000000"/>
    </edge>

    <junction id="end" type="dead_end" x="450.000000" y="1.750000" incLanes="exit_0" intLanes="" shape="450.000000,-1.750000 450.000000,1.750000"/>
    <junction id="mergeEnd" type="priority" x="300.000000" y="1.750000" incLanes="merge_0 merge_1" intLanes="" shape="300.000000,1.750000 300.000000,-5.250000 300.000000,1.750000" radius="0.000000">
        <request index="0" response="0" foes="0"/>
    </junction>
    <junction id="start" type="dead_end" x="0.000000" y="1.750000" incLanes="" intLanes="" shape="0.000000,1.750000 0.000000,-5.250000"/>

    <connection from="merge" to="exit" fromLane="1" toLane="0" dir="s" state="M"/>

</net>
