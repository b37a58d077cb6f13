<?xml version="1.0" encoding="UTF-8"?>
<!--
  The merge network of networks/merge, deliberately rotated and shifted, to check that the merge
  frame is derived from the network and not from constants (shared/SPEC.md section 1).

  Formula: every node (x, y) of networks/merge/merge.nod.xml is mapped to
      x' = 1234.5 + x cos(37 deg) - y sin(37 deg)
      y' = -678.9 + x sin(37 deg) + y cos(37 deg)
  i.e. rotated by +37 degrees (counter-clockwise) about the network origin, then shifted by
  (1234.5, -678.9) m; written with 9 decimals. Driving direction: (cos 37 deg, sin 37 deg).
  Expected merge frame: origin (1234.5, -678.9) (the through-lane centre at the start of the
  merge lane), lane width 3.5 m, merge lane 300 m, through road 450 m.
  Build: netconvert -c merge-rotated.netccfg
-->
<nodes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/nodes_file.xsd">
    <node id="start" x="1233.446823709" y="-677.502387857" type="priority"/>
    <node id="mergeEnd" x="1473.037476724" y="-496.957880912" type="priority" radius="0"/>
    <node id="end" x="1592.832803231" y="-406.685627439" type="priority"/>
</nodes>
