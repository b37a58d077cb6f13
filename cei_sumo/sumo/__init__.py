"""SUMO side of cei-sumo: the merge network and its merge frame, and the coupling to SUMO.

``network`` reads a SUMO network with sumolib and derives the merge frame of ``shared/SPEC.md``
section 1 (through-lane centre ``x = 0``, merge-lane centre ``x = +lw``, ``y = 0`` at the start
of the merge lane) from its lane shapes; it also builds networks with netconvert (SPEC section 9).
The model itself only ever sees merge-frame quantities; this subpackage owns the transform.
"""
