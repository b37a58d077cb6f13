"""SUMO side of cei-sumo: the merge areas of a network, their merge frames, and the coupling to SUMO.

``network`` reads a SUMO network with sumolib and finds its merge areas (SPEC section 10: any
edge with >= 2 lanes whose rightmost lane ends while its left neighbour continues); ``frame``
is the merge frame of one area (SPEC section 1: through-lane centre ``x = 0``, merge-lane centre
``x = +lw``, ``y = 0`` at the start of the merge lane), affine on a straight road, curvilinear
along the through lane's centre line otherwise; ``network`` also builds networks with netconvert
(SPEC section 9). The model itself only ever sees merge-frame quantities; this subpackage owns
the transform.
"""
