"""Control: the one controller core and its users inside SUMO's loop.

``controller`` takes vehicles over, drives them on the model's state and hands them back;
``plugin`` attaches CEI control to a user's TraCI/libsumo loop (merge areas, perception,
per-step loop, records); ``perception``, ``records`` and ``baseline`` (SUMO's own lane-change
models as controllers) serve them. May import ``model``, ``sumo``, ``params`` and ``resources``.
"""
