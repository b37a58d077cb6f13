<?xml version="1.0" encoding="UTF-8"?>
<!-- The ramp feeds the acceleration lane only; the through road stays in the through lane. -->
<connections xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/connections_file.xsd">
    <connection from="up"   to="acc"  fromLane="0" toLane="1"/>
    <connection from="ramp" to="acc"  fromLane="0" toLane="0"/>
    <connection from="acc"  to="down" fromLane="1" toLane="0"/>
</connections>
