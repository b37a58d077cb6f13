"""``cei-sumo report DIR [DIR ...]``: the paper's figures, regressions and numbers from batch results.

Modules: :mod:`.data` (read and group results folders), :mod:`.stats` (intervals, logistic
regressions), :mod:`.numbers` (every number, per model group), :mod:`.figures` (Figs. 3-7),
:mod:`.markdown` (``report.md``), :mod:`.common` (folder names, strict JSON), :mod:`.build` (all of it into one folder). Needs the
``[analysis]`` extra (matplotlib, statsmodels).
"""

from .data import ReportInputError, load_results

__all__ = ["ReportInputError", "load_results", "build_report"]


def build_report(*args, **kwargs):
    """See :func:`cei_sumo.analysis.report.build.build_report`."""
    from .build import build_report as _build

    return _build(*args, **kwargs)
