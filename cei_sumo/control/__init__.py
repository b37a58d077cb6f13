"""Control: the one controller core and its users inside SUMO's loop.

``controller`` takes vehicles over, drives them on the model's state and hands them back;
``plugin`` attaches CEI control to a user's TraCI/libsumo loop, built from ``areas`` (the merge
areas and what SUMO shows in them), ``handover`` (selection, take-over, hand-back),
``driving`` (the per-step driver loop and its guards) and ``recording`` (what is measured per
merge); ``selection`` (which vehicles are CEI), ``perception``, ``records`` and ``baseline``
(SUMO's own lane-change models as controllers) serve them. May import ``model``, ``sumo``,
``params`` and ``resources``.
"""
