"""Runs: one pair run (``simulation``), traffic runs (``traffic``, ``traffic_study``, a user's
``sumocfg``), scenario files (``scenario``), batches (``batch``), per-run measures (``metrics``)
and replays (``replay``). May import ``control`` and the layers below it.
"""
