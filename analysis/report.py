"""The report of batch results, as a script: ``python analysis/report.py DIR [DIR ...] [--out OUT]``.

A thin entry point: the code is the installed package :mod:`cei_sumo.analysis.report` (so that
``cei-sumo report`` works after ``pip install -e .``); this is the same as ``cei-sumo report``.
"""

from __future__ import annotations

import sys

from cei_sumo.cli import main

if __name__ == "__main__":
    sys.exit(main(["report", *sys.argv[1:]]))
