<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-12T14:45:31.712323+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="onramp.nod.xml"/>
        <edge-files value="onramp.edg.xml"/>
        <connection-files value="onramp.con.xml"/>
    </input>

    <output>
        <precision value="6"/>
        <output-file value="/work/wt-plugin/networks/onramp/onramp.net.xml"/>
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

    <location netOffset="0.000000,0.000000" convBoundary="-400.000000,-43.250000,600.000000,1.750000" origBoundary="-400.000000,-43.250000,600.000000,1.750000" projParameter="!"/>

    <edge id="acc" from="accStart" to="accEnd" priority="-1">
        <lane id="acc_0" index="0" speed="33.330000" length="300.000000" width="3.500000" acceleration="1" shape="0.000000,-3.500000 300.000000,-3.500000"/>
        <lane id="acc_1" index="1" speed="33.330000" length="300.000000" width="3.500000" shape="0.000000,0.000000 300.000000,0.000000"/>
    </edge>
    <edge id="down" from="accEnd" to="out" priority="-1">
        <lane id="down_0" index="0" speed="33.330000" length="300.000000" width="3.500000" shape="300.000000,0.000000 600.000000,0.000000"/>
    </edge>
    <edge id="ramp" from="rampStart" to="accStart" priority="-1" spreadType="center" shape="-250.000000,-43.250000 -100.000000,-6.500000 -60.000000,-3.700000 -20.000000,-3.500000 -5.000000,-3.500000">
        <lane id="ramp_0" index="0" speed="22.220000" length="259.784654" width="3.500000" shape="-250.000000,-43.250000 -100.000000,-6.500000 -60.000000,-3.700000 -20.000000,-3.500000 -0.000000,-3.500000"/>
    </edge>
    <edge id="up" from="in" to="accStart" priority="-1">
        <lane id="up_0" index="0" speed="33.330000" length="400.000000" width="3.500000" shape="-400.000000,-0.000000 0.000000,-0.000000"/>
    </edge>

    <junction id="accEnd" type="priority" x="300.000000" y="1.750000" incLanes="acc_0 acc_1" intLanes="" shape="300.000000,1.750000 300.000000,-5.250000 300.000000,1.750000" radius="0.000000">
        <request index="0" response="0" foes="0"/>
    </junction>
    <junction id="accStart" type="priority" x="0.000000" y="1.750000" incLanes="up_0 ramp_0" intLanes="" shape="0.000000,1.750000 0.000000,-5.250000 -0.000000,1.750000" radius="0.000000">
        <request index="0" response="00" foes="00"/>
        <request index="1" response="00" foes="00"/>
    </junction>
    <junction id="in" type="dead_end" x="-400.000000" y="1.750000" incLanes="" intLanes="" shape="-400.000000,1.750000 -400.000000,-1.750000"/>
    <junction id="out" type="dead_end" x="600.000000" y="1.750000" incLanes="down_0" intLanes="" shape="600.000000,-1.750000 600.000000,1.750000"/>
    <junction id="rampStart" type="dead_end" x="-250.000000" y="-43.250000" incLanes="" intLanes="" shape="-250.416434,-41.550270 -249.583566,-44.949730"/>

    <connection from="acc" to="down" fromLane="1" toLane="0" dir="s" state="M"/>
    <connection from="ramp" to="acc" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from="up" to="acc" fromLane="0" toLane="1" dir="s" state="M"/>

</net>
