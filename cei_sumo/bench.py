"""``python -m cei_sumo.bench``: the benchmarks, :mod:`cei_sumo.analysis.bench`."""

import sys

from .analysis.bench import main

if __name__ == "__main__":
    sys.exit(main())
