"""Analysis: the report (``report``), the optimality and solver-independence studies and the
benchmarks (``bench``), and GIFs of recorded runs (``animate``). Reads what ``runs`` writes.
"""
